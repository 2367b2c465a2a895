"""A latent skill: NCDS learned in the VAE's latent space, decoded to the ambient space.

In the chart u = Φ⁻¹(x) = [z, z_e] (``latent.py``) the dynamics are

    ż   = s(‖z_e‖) f(z)      the latent NCDS field, gated by s,
    ż_e = −k z_e             the transition back onto the decoder's manifold,

and the ambient velocity is their push-forward ẋ = J_Φ(u) u̇ (one forward-mode JVP). On the
manifold (z_e = 0) this is the paper's decoding ẋ = J_μ(z) ż (eq. velocity_map). Off it,
the gate s(r) = 1 for r ≤ r₀ and exp(−((r − r₀)/r₀)²) beyond holds the latent field back
until ‖z_e‖ has decayed to the tolerance r₀, as in the paper's transition phase
(Sec. Generalization outside the decoder's manifold); r₀ defaults to the largest ‖z_e‖ of
the demonstrations themselves. Its length is exact: ‖z_e(t)‖ = ‖z_e(0)‖ e^{−kt}.
Nothing is projected: how far a state is from the manifold is reported
(:meth:`LatentSkill.manifold_distance`, :meth:`LatentSkill.transition`).
"""

import math

import numpy as np
import torch

from ncds_drake import __version__
from ncds_drake.data.dataset import Dataset
from ncds_drake.errors import NCDSError, SkillFileError
from ncds_drake.integrate import rollout
from ncds_drake.latent import LatentVAE, VAEConfig
from ncds_drake.skill import SKILL_FORMAT, SKILL_VERSION, Skill, _arrays, _tensors, no_condition, rollout_step
from ncds_drake.validate import as_states, positive, positive_int


class LatentSkill:
    """ẋ = J_Φ(u) u̇ of a latent NCDS, in the ambient dataset's units (see module docstring)."""

    def __init__(self, vae: LatentVAE, latent: Skill, dataset: Dataset, metadata: dict, transition: dict):
        self.vae = vae.eval()
        self.latent = latent
        self.dataset = dataset
        self.metadata = dict(metadata)
        self.transition_rate = positive(transition["rate"], "transition rate k")
        self.manifold_tolerance = positive(transition["tolerance"], "manifold tolerance r0")
        self._compiled = None
        self._latent_fast = None      # the metric model's latent field for queries (MetricField.inference)
        self.compile_error = None     # the compiled query's largest relative deviation, once compiled
        self.variance = None          # riemann.DecoderVariance: σ(z) for the pullback metric (safety regions)
        if latent.dim != vae.latent_dim:
            raise NCDSError(f"the latent skill has D={latent.dim}, the VAE's latent dimension is {vae.latent_dim}")

    @property
    def dim(self) -> int:
        return self.vae.config.dim

    @property
    def latent_dim(self) -> int:
        return self.vae.latent_dim

    @property
    def target(self) -> np.ndarray:
        return self.dataset.target.copy()

    @property
    def dtype(self) -> torch.dtype:
        return self.vae.center.dtype

    # The dynamics in the chart and their push-forward.
    def gate(self, r: torch.Tensor) -> torch.Tensor:
        """s(r): 1 on the manifold's tolerance band r ≤ r₀, then a C¹ fall to 0."""
        r0 = self.manifold_tolerance
        return torch.where(r <= r0, torch.ones_like(r), torch.exp(-((r - r0) / r0) ** 2))

    def chart_velocity(self, u: torch.Tensor) -> torch.Tensor:
        """u̇ = [s(‖z_e‖) f(z), −k z_e] for a batch of chart coordinates (B, D)."""
        d = self.latent_dim
        z, z_e = u[:, :d], u[:, d:]
        s = self.gate(z_e.norm(dim=-1, keepdim=True))
        return torch.cat([s * self.latent_field(z), -self.transition_rate * z_e], dim=-1)

    def latent_field(self, z: torch.Tensor) -> torch.Tensor:
        """f(z) (B, d); once ``compile()`` ran and grad is off, a metric model's field goes
        through ``MetricField.inference`` (ψ(x*) cached, one batched reverse pass)."""
        if self._latent_fast is not None and not torch.is_grad_enabled():
            return self._latent_fast(z.contiguous())
        return self.latent.field(z)

    def _push_forward(self, u: torch.Tensor, u_dot: torch.Tensor) -> torch.Tensor:
        return torch.func.jvp(self.vae.chart, (u,), (u_dot,))[1]

    def query(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(ẋ, u): the ambient velocity J_Φ(u) u̇ (one forward-mode JVP, no finite
        differences) and the chart coordinates u = Φ⁻¹(x) = [z, z_e], for a batch (B, D)."""
        if self._compiled is not None and not torch.is_grad_enabled():
            inverse, push_forward = self._compiled
        else:
            inverse, push_forward = self.vae.chart_inverse, self._push_forward
        u = inverse(x)
        return push_forward(u, self.chart_velocity(u)), u

    def field(self, x: torch.Tensor) -> torch.Tensor:
        """ẋ for a torch batch (B, D); differentiable."""
        return self.query(x)[0]

    def compile(self, tolerance: float = 1e-3) -> "LatentSkill":
        """Compile the chart's two passes, u = Φ⁻¹(x) and the JVP of Φ, with ``torch.compile``
        (tens of seconds once, cached on disk by torch); the latent field stays eager (for
        the certified ``metric`` model through ``MetricField.inference``: compiling its
        autograd passes was 7–45% off, and its forward mode is slower). The compiled query
        is checked against the eager one on the demonstrations and refused if any velocity
        differs by more than ``tolerance`` (relative; float32 round-off alone puts eager
        queries of the bundled skills up to 1.7e-4 from float64). Used by the Drake
        scenarios and the timing benchmark; without a C++ compiler it fails clearly."""
        from ncds_drake.metric import MetricField
        x = torch.as_tensor(np.concatenate([p[::25] for p in self.dataset.positions]), dtype=self.dtype)
        self._compiled, self._latent_fast = None, None
        with torch.no_grad():
            reference = self._push_forward(self.vae.chart_inverse(x), self.chart_velocity(self.vae.chart_inverse(x)))
        try:
            self._compiled = (torch.compile(self.vae.chart_inverse, dynamic=False),
                              torch.compile(self._push_forward, dynamic=False))
            model = self.latent.model
            if isinstance(model, MetricField):
                with torch.no_grad():
                    y_star = model.flow(model.target[None])
                centre, scale = self.latent._center, self.latent._scale
                self._latent_fast = lambda z: scale * model.inference((z - centre) / scale, y_star)
            with torch.no_grad():
                fast = torch.cat([self.query(row[None])[0] for row in x])
        except Exception as exc:  # noqa: BLE001 - no compiler, or an unsupported op: say so
            self._compiled, self._latent_fast = None, None
            raise NCDSError(f"torch.compile failed for this latent skill ({type(exc).__name__}: {exc}); "
                            "run without compiling") from None
        error = float(((fast - reference).norm(dim=-1) / reference.norm(dim=-1).clamp_min(1e-12)).max())
        if not error <= tolerance:
            self._compiled, self._latent_fast = None, None
            raise NCDSError(f"the compiled query differs from the eager one by {error:.2e} (relative, "
                            f"tolerance {tolerance:g}); run without compiling")
        self.compile_error = error
        return self

    def _batch(self, x, name="state") -> tuple[torch.Tensor, bool]:
        arr, single = as_states(x, self.dim, name)
        return torch.from_numpy(arr).to(self.dtype), single

    def velocity(self, x, condition=None) -> np.ndarray:
        """ẋ for one state (D,) or a batch (B, D), in the dataset's units."""
        no_condition(condition)
        xt, single = self._batch(x)
        with torch.no_grad():
            v = self.field(xt).numpy().astype(np.float64)
        if not np.all(np.isfinite(v)):
            raise NCDSError("the decoded velocity is not finite (is the state far outside the data?)")
        return v[0] if single else v

    # Encoding, decoding, and the distance to the decoder's manifold.
    def encode(self, x) -> np.ndarray:
        """The latent code z = Unpad(Φ⁻¹(x)): (d,) or (B, d)."""
        xt, single = self._batch(x)
        with torch.no_grad():
            z = self.vae.encode(xt)[0].numpy().astype(np.float64)
        return z[0] if single else z

    def decode(self, z) -> np.ndarray:
        """μ(z) in the dataset's units: (D,) or (B, D)."""
        arr, single = as_states(z, self.latent_dim, "latent state")
        with torch.no_grad():
            x = self.vae.decode(torch.from_numpy(arr).to(self.dtype)).numpy().astype(np.float64)
        return x[0] if single else x

    def manifold_distance(self, x) -> np.ndarray:
        """‖z_e‖ of Φ⁻¹(x): 0 on the decoder's manifold (flow units)."""
        xt, single = self._batch(x)
        with torch.no_grad():
            r = self.vae.encode(xt)[1].norm(dim=-1).numpy().astype(np.float64)
        return r[0] if single else r

    def transition(self, x0) -> dict:
        """The transition phase from x0: how far off the manifold it starts, and how long
        the latent field is held back (until ‖z_e‖ = r₀; exact, since ż_e = −k z_e)."""
        r = float(np.max(np.atleast_1d(self.manifold_distance(x0))))
        seconds = max(0.0, math.log(r / self.manifold_tolerance) / self.transition_rate) if r > 0 else 0.0
        return {"manifold_distance": r, "tolerance": self.manifold_tolerance,
                "rate": self.transition_rate, "seconds": seconds, "off_manifold": r > self.manifold_tolerance}

    def rollout(self, x0, steps: int, dt=None, method: str = "rk4", chart_velocity=None,
                condition=None) -> np.ndarray:
        """Integral curves from x0: integrated in the chart (exactly the ambient ODE mapped by
        the diffeomorphism Φ) and decoded; (steps + 1, D) or (B, steps + 1, D).
        ``chart_velocity`` replaces u̇ (e.g. the safety field's modulated one)."""
        no_condition(condition)
        xt, single = self._batch(x0, "x0")
        steps = positive_int(steps, "steps")
        dt = rollout_step(dt, len(xt), method, self.dataset.dt, self.dtype)
        with torch.no_grad():
            u = rollout(chart_velocity or self.chart_velocity, self.vae.chart_inverse(xt), steps, dt, method)
            path = self.vae.chart(u.reshape(-1, self.dim)).reshape(u.shape).numpy().astype(np.float64)
        if not np.all(np.isfinite(path)):
            raise NCDSError(f"the rollout left the finite range (dt={dt} may be too large for {method})")
        return path[0] if single else path

    # Files: the same container as a Skill, with kind "latent".
    def to_dict(self) -> dict:
        return {"format": SKILL_FORMAT, "version": SKILL_VERSION, "kind": "latent",
                "ncds_drake_version": __version__, "vae_config": self.vae.config.to_dict(),
                "vae_state": {k: v.detach().cpu().float() for k, v in self.vae.state_dict().items()},
                "latent": self.latent.to_dict(), "dataset": _tensors(self.dataset.to_arrays()),
                "metadata": self.metadata,
                "transition": {"rate": self.transition_rate, "tolerance": self.manifold_tolerance},
                **({"variance": self.variance.to_dict()} if self.variance is not None else {})}

    def save(self, path):
        from ncds_drake.files import atomic_write
        return atomic_write(path, lambda f: torch.save(self.to_dict(), f), binary=True)

    @classmethod
    def from_dict(cls, d: dict, path) -> "LatentSkill":
        try:
            vae = LatentVAE(VAEConfig(**d["vae_config"]))
            vae.load_state_dict(d["vae_state"])
            latent = Skill.from_dict(d["latent"], path)
            skill = cls(vae, latent, Dataset.from_arrays(_arrays(d["dataset"])), d["metadata"], d["transition"])
            if "variance" in d:
                from ncds_drake.riemann import DecoderVariance
                skill.variance = DecoderVariance.from_dict(d["variance"])
            return skill
        except (KeyError, TypeError, ValueError, RuntimeError) as exc:
            raise SkillFileError(path, f"latent skill file is incomplete or inconsistent: {exc}") from None


def latent_dataset(vae: LatentVAE, dataset: Dataset) -> Dataset:
    """Encoded demonstrations z_t = m(x_t) with velocities by finite differences
    (paper Algorithm Training; second-order central differences, zero at the target)."""
    positions, velocities = [], []
    with torch.no_grad():
        for p, t in zip(dataset.positions, dataset.times):
            z = vae.encode(torch.as_tensor(p, dtype=vae.center.dtype))[0].double().numpy()
            zdot = np.gradient(z, t, axis=0)
            zdot[-1] = 0.0
            positions.append(z)
            velocities.append(zdot)
        target = vae.encode(torch.as_tensor(dataset.target[None], dtype=vae.center.dtype))[0][0].double().numpy()
    for z in positions:   # every demonstration ends at the common target, so at one code
        z[-1] = target
    return Dataset(f"latent:{dataset.name}", positions, velocities, [t.copy() for t in dataset.times],
                   target, units="latent")


def default_transition_rate(dataset: Dataset) -> float:
    """k = 10 / (mean demonstration duration): the transition takes a tenth of a demo per e-fold."""
    return 10.0 / float(np.mean([t[-1] - t[0] for t in dataset.times]))
