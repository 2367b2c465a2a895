"""A latent skill: NCDS learned in the VAE's latent space, decoded to the ambient space.

In the chart u = Φ⁻¹(x) = [z, z_e] (``latent.vae``) the dynamics are

    ż = s(‖w‖) f(z)      the latent NCDS field, gated by s,
    ẇ = −k w             the transition back onto the sheet w = z_e − e(z) = 0,

and the ambient velocity is their push-forward ẋ = J_Φ(u) u̇ (one forward-mode JVP). The
sheet is the decoder's manifold (e ≡ 0) bent near the target so that it passes through x*
(``latent.sheet``: skills trained since format 2; older files have e ≡ 0). On the decoder's
manifold this is the paper's decoding ẋ = J_μ(z) ż (eq. velocity_map). Off the sheet, the
gate s(r) = 1 for r ≤ r₀ and exp(−((r − r₀)/r₀)²) beyond holds the latent field back until
‖w‖ has decayed to the tolerance r₀, as in the paper's transition phase (Sec.
Generalization outside the decoder's manifold); r₀ defaults to the largest ‖w‖ of the
demonstrations themselves. Its length is exact: ‖w(t)‖ = ‖w(0)‖ e^{−kt}.
Nothing is projected: how far a state is from the manifold is reported
(:meth:`LatentSkill.manifold_distance`, :meth:`LatentSkill.transition`).

Queries. ``velocity`` and ``fast_query`` (what the Drake system calls) answer in float64
numpy (``query.latent``: the encoder and the decoder's JVP in one pass, the spline
derivatives in closed form), checked against the eager torch query in float64 when first
used; after ``compile()`` they run the AOTInductor package of the query, cached on disk
(``compiled``). The torch methods (``query``, ``field``, ``rollout``) stay eager and
differentiable.
"""

import copy
import math

import numpy as np
import torch

from ncds_drake.data.dataset import Dataset
from ncds_drake.errors import NCDSError
from ncds_drake.export.parity import relative_error
from ncds_drake.fields.contraction_metric import MetricField
from ncds_drake.fields.integrate import rollout
from ncds_drake.latent.sheet import TargetSheet, gated_chart_velocity
from ncds_drake.latent.vae import LatentVAE, VAEConfig
from ncds_drake.query.latent import LatentQuery
from ncds_drake.safety.riemann import DecoderVariance
from ncds_drake.skills.base import Field, SkillBase, arrays_of, finite, tensors_of
from ncds_drake.skills.plain import Skill
from ncds_drake.validate import as_states, positive

FAST_TOLERANCE = 1e-6     # largest relative error of the numpy query against the eager float64 one


def fast_query_error(fast, reference, x: np.ndarray) -> float:
    """The largest relative error (``export.parity.relative_error``) of each part of ``fast(x)``
    against ``reference(x)``, both lists of (B, ·) arrays."""
    return max(relative_error(a, b) for a, b in zip(fast(x), reference(x)))


def checked_fast_error(fast, reference, dataset, kind: str) -> float:
    """``fast_query_error`` on every 25th demonstration sample; above FAST_TOLERANCE an NCDSError
    (a bug in the fast path of a ``kind`` skill)."""
    x = np.concatenate([p[::25] for p in dataset.positions])
    error = fast_query_error(fast, reference, x)
    if not error <= FAST_TOLERANCE:
        raise NCDSError(f"the numpy query of this {kind} skill differs from the eager one in float64 by "
                        f"{error:.3g} (tolerance {FAST_TOLERANCE:g}); please report it")
    return error


class LatentSkill(SkillBase, kind="latent"):
    """ẋ = J_Φ(u) u̇ of a latent NCDS, in the ambient dataset's units (see module docstring).

    ``latent`` is the latent field's skill (any kind ``train_skill`` makes, in latent
    units); ``transition`` holds k (``rate``), r₀ (``tolerance``) and, optionally, the target
    sheet (``sheet``: ``latent.sheet.TargetSheet.to_dict``); ``variance`` the decoder's σ(z)
    (``safety.riemann.DecoderVariance``), for the pullback metric of safety regions.
    """

    is_latent = True

    def __init__(self, vae: LatentVAE, latent: Skill, dataset: Dataset, metadata: dict, transition: dict,
                 variance=None):
        self.vae = vae.eval()
        self.latent = latent
        self.dataset = dataset
        self.metadata = dict(metadata)
        self.transition_rate = positive(transition["rate"], "transition rate k")
        self.manifold_tolerance = positive(transition["tolerance"], "manifold tolerance r0")
        self.sheet = None if transition.get("sheet") is None else \
            TargetSheet.from_dict(transition["sheet"], vae.config.dim, vae.latent_dim)
        self.variance = variance
        self.compiled = None          # the AOTInductor query x ↦ [ẋ, u] (``compiled.CompiledQuery``), after ``compile()``
        self.compile_error = None     # the compiled query's largest relative deviation from eager float64
        self.fast = None              # the float64 numpy query (``query.latent.LatentQuery``), built at first use
        self.fast_error = None        # its largest relative deviation from eager float64 on the demonstrations
        if latent.dim != vae.latent_dim:
            raise NCDSError(f"the latent skill has D={latent.dim}, the VAE's latent dimension is {vae.latent_dim}")
        self.fast_latent = self.inference_field()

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

    def to(self, dtype: torch.dtype) -> "LatentSkill":
        return LatentSkill(copy.deepcopy(self.vae).to(dtype), self.latent.to(dtype), self.dataset, self.metadata,
                           self.transition_parameters(), self.variance)

    def transition_parameters(self) -> dict:
        """k, r₀ and the target sheet, as the constructor takes them."""
        return {"rate": self.transition_rate, "tolerance": self.manifold_tolerance,
                **({"sheet": self.sheet.to_dict()} if self.sheet is not None else {})}

    # The dynamics in the chart and their push-forward.
    def chart_velocity(self, u: torch.Tensor, z_dot: torch.Tensor | None = None) -> torch.Tensor:
        """u̇ = [s(‖w‖) ż, ∂e/∂z s ż − k w] for chart coordinates (B, D)
        (``latent.sheet.gated_chart_velocity``), with ż = f(z) unless given (B, d) (e.g. the
        modulated f̂ of a safety region)."""
        if z_dot is None:
            z_dot = self.latent_field(u[:, :self.latent_dim].contiguous())
        return gated_chart_velocity(u, z_dot, self.latent_dim, self.transition_rate, self.manifold_tolerance,
                                    self.sheet)

    def sheet_offset(self, z: torch.Tensor) -> torch.Tensor:
        """e(z) (B, D − d): zero without a target sheet."""
        if self.sheet is None:
            return torch.zeros(len(z), self.dim - self.latent_dim, dtype=z.dtype)
        return self.sheet.offset(z)

    def inference_field(self):
        """z ↦ f(z) without a graph for a metric model (``MetricField.inference``: ψ(x*) cached,
        for the spline chart one batched reverse pass), else None."""
        model = self.latent.model
        if not isinstance(model, MetricField):
            return None
        with torch.no_grad():
            y_star = model.flow(model.target[None].to(self.dtype))
        centre, scale = self.latent.center, self.latent.scale
        return lambda z: scale * model.inference((z - centre) / scale, y_star)

    def latent_field(self, z: torch.Tensor) -> torch.Tensor:
        """f(z) (B, d); with grad off, a metric model's field goes through ``MetricField.inference``."""
        if self.fast_latent is not None and not torch.is_grad_enabled():
            return self.fast_latent(z.contiguous())
        return self.latent.field(z)

    def chart_coordinates(self, x: torch.Tensor) -> torch.Tensor:
        """u = Φ⁻¹(x) = [z, z_e] for ambient states (B, D)."""
        return self.vae.chart_inverse(x)

    def push_forward(self, u: torch.Tensor, u_dot: torch.Tensor) -> torch.Tensor:
        """ẋ = J_Φ(u) u̇, one forward-mode JVP."""
        return torch.func.jvp(self.vae.chart, (u,), (u_dot,))[1]

    def query(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(ẋ, u): the ambient velocity J_Φ(u) u̇ (one forward-mode JVP, no finite
        differences) and the chart coordinates u = Φ⁻¹(x) = [z, z_e], for a batch (B, D)."""
        u = self.chart_coordinates(x)
        return self.push_forward(u, self.chart_velocity(u)), u

    def field(self, x: torch.Tensor) -> torch.Tensor:
        """ẋ for a torch batch (B, D); differentiable."""
        return self.query(x)[0]

    def field_at(self, condition, batch: int) -> Field:
        self.check_no_condition(condition)
        return self.field

    def chart_rollout(self, x, steps, dt, method, condition, latent_velocity=None) -> torch.Tensor:
        """Integrated in the chart (exactly the ambient ODE mapped by the diffeomorphism Φ),
        then decoded; ``latent_velocity`` (z ↦ ż) replaces f (the modulated skill's f̂)."""
        self.check_no_condition(condition)
        d = self.latent_dim

        def velocity(u):
            return self.chart_velocity(u, None if latent_velocity is None else latent_velocity(u[:, :d].contiguous()))
        u = rollout(velocity, self.vae.chart_inverse(x), steps, dt, method)
        return self.vae.chart(u.reshape(-1, self.dim)).reshape(u.shape)

    # The fast queries: numpy by default, the compiled package after ``compile()``.
    def fast_query(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(ẋ, u) (B, D) each, float64, for states x (B, D) float64: what ``velocity`` and the
        Drake system answer with (module docstring); not differentiable."""
        if self.compiled is not None:
            out = self.compiled(np.ascontiguousarray(x, dtype=np.float64))
            return out[:, :self.dim], out[:, self.dim:]
        if self.fast is None:
            self.fast = self.checked_fast_query()
        return self.fast(x)

    def checked_fast_query(self) -> LatentQuery:
        """The numpy query, checked against the eager query in float64 on every 25th
        demonstration sample; a deviation above FAST_TOLERANCE is an NCDSError (a bug)."""
        fast, reference = LatentQuery(self), self.to(torch.float64)

        def eager(x):
            with torch.no_grad():
                return [t.numpy() for t in reference.query(torch.from_numpy(x))]
        self.fast_error = checked_fast_error(lambda x: list(fast(x)), eager, self.dataset, "latent")
        return fast

    def velocity(self, x, *, condition=None) -> np.ndarray:
        """As :meth:`SkillBase.velocity`, through ``fast_query`` (float64)."""
        self.check_no_condition(condition)
        arr, single = as_states(x, self.dim, "state")
        v = finite(self.fast_query(arr)[0], "the velocity")
        return v[0] if single else v

    def compile(self, tolerance: float = 1e-5, *, cache=None, progress: bool = False) -> "LatentSkill":
        """Compile the query x ↦ (ẋ, u) with AOTInductor, or load it from the compile cache
        (``compiled.compile_query``: minutes the first time on a machine, about a second after),
        checked against the eager query in float64 (relative ``tolerance``, refused above it);
        ``fast_query`` and ``velocity`` then run it. Without a C++ compiler it fails clearly."""
        from ncds_drake.compiled import compile_query

        self.compiled = compile_query(self, tolerance=tolerance, cache=cache, progress=progress)
        self.compile_error = self.compiled.info["parity"]
        return self

    # Encoding, decoding, and the distance to the sheet.
    def encode(self, x) -> np.ndarray:
        """The latent code z = Unpad(Φ⁻¹(x)): (d,) or (B, d)."""
        xt, single = self.states(x)
        with torch.no_grad():
            z = self.vae.encode(xt)[0].numpy().astype(np.float64)
        return z[0] if single else z

    def decode(self, z) -> np.ndarray:
        """Φ(z, e(z)), the point of the sheet at z, in the dataset's units: (D,) or (B, D); the
        decoder's mean μ(z) without a target sheet, and wherever ‖z − z*‖ ≫ h."""
        arr, single = as_states(z, self.latent_dim, "latent state")
        with torch.no_grad():
            zt = torch.from_numpy(arr).to(self.dtype)
            x = self.vae.chart(torch.cat([zt, self.sheet_offset(zt)], -1)).numpy().astype(np.float64)
        return x[0] if single else x

    def sheet_distance(self, u: np.ndarray) -> np.ndarray:
        """‖w‖ = ‖z_e − e(z)‖ (B,) of chart coordinates u (B, D) in float64 numpy (what
        ``fast_query`` returns): 0 on the sheet, in flow units."""
        d = self.latent_dim
        w = u[:, d:] if self.sheet is None else u[:, d:] - self.sheet.offset_np(u[:, :d])
        return np.sqrt((w * w).sum(-1))

    def manifold_distance(self, x) -> np.ndarray:
        """‖w‖ = ‖z_e − e(z)‖ of Φ⁻¹(x): 0 on the sheet (flow units; ‖z_e‖, the distance to
        the decoder's manifold, without a target sheet)."""
        xt, single = self.states(x)
        with torch.no_grad():
            z, z_e = self.vae.encode(xt)
            r = (z_e - self.sheet_offset(z)).norm(dim=-1).numpy().astype(np.float64)
        return r[0] if single else r

    def transition(self, x0) -> dict:
        """The transition phase from x0: how far off the sheet it starts, and how long the
        latent field is held back (until ‖w‖ = r₀; exact, since ẇ = −k w)."""
        r = float(np.max(np.atleast_1d(self.manifold_distance(x0))))
        seconds = max(0.0, math.log(r / self.manifold_tolerance) / self.transition_rate) if r > 0 else 0.0
        return {"manifold_distance": r, "tolerance": self.manifold_tolerance,
                "rate": self.transition_rate, "seconds": seconds, "off_manifold": r > self.manifold_tolerance}

    # Files: the latent field's skill nested, with the VAE and the transition.
    def payload(self) -> dict:
        return {"vae_config": self.vae.config.to_dict(),
                "vae_state": {k: v.detach().cpu().float() for k, v in self.vae.state_dict().items()},
                "latent": self.latent.to_dict(), "dataset": tensors_of(self.dataset.to_arrays()),
                "metadata": self.metadata,
                "transition": self.transition_parameters(),
                **({"variance": self.variance.to_dict()} if self.variance is not None else {})}

    @classmethod
    def from_payload(cls, d: dict, path) -> "LatentSkill":
        vae = LatentVAE(VAEConfig(**d["vae_config"]))
        vae.load_state_dict(d["vae_state"])
        variance = DecoderVariance.from_dict(d["variance"]) if "variance" in d else None
        latent_dim = int(d["latent"]["model_config"]["dim"])
        if variance is not None and (variance.centres.ndim != 2 or variance.centres.shape[1] != latent_dim
                                     or len(variance.centres) == 0):
            raise NCDSError(f"variance/centres: shape {tuple(variance.centres.shape)}, expected (K ≥ 1, {latent_dim}) "
                            "latent codes")
        return cls(vae, Skill.from_payload(d["latent"], path), Dataset.from_arrays(arrays_of(d["dataset"])),
                   d["metadata"], d["transition"], variance)
