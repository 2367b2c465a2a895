"""Riemannian safety regions: latent obstacle avoidance that keeps a latent skill on its data
(paper Sec. "Latent obstacle avoidance and Riemannian safety regions", appendices matrixD
and alpha).

The latent field f(z) is modulated, f̂ = G_M(z) (f(z) + β g(z)) (eq. modulation_riemannian),
with G_M = E D E⁻¹, E = [n, e_1 … e_{d−1}] orthonormal and n = ∇S/‖∇S‖ the normal of a
scaled distance field S (autograd). Since E is orthonormal, G_M = λ_n n nᵀ + λ_τ (I − n nᵀ).

**The scaled distance field.** The paper rescales a distance field by the inverse metric
volume, S = α/V̄(z), with normalised volumes V̄ and α chosen on a latent grid so that the
ρ-level of S lies on the real obstacle. With one α for the whole field this cannot work
here: on the bundled pose skill the obstacle-free volume V₀ varies by more than an order
of magnitude across the data's latent box (the flow stretches unevenly), so one level of V
is not one obstacle boundary.
We therefore normalise each unsafe cause by the volume it multiplies, and take a smooth
minimum of one field per cause (``pullback`` metrics from ``riemann.py``):

    S_k(z) = α_k / (V_k(z)/V₀(z) − 1)      obstacle k (V_k: metric with obstacle k only),
    S_D(z) = α_D / (V₀(z)/V_μ(z) − 1)      outside the data (V_μ: the J_μ term alone),
    S(z)   = −τ log(e^{−S_D/τ} + Σ_k e^{−S_k/τ}).

V_k/V₀ depends, to first order, on the decoded distance ‖μ_P(z) − o_k‖ alone, so α_k,
calibrated once along latent rays (``safety.calibration``: the ρ-level decodes onto the
sphere of radius r_k), stays valid when the obstacle moves. V₀/V_μ − 1 is the share of the volume
due to the decoder's uncertainty σ(z): ≈ 0 on the demonstrations, growing off them; α_D =
ρ (``data_level`` − 1) puts the region's edge where σ has raised the volume ``data_level``-fold.

**Eigenvalues** (appendix matrixD): Ξ(S) = λ_init + (λ_end − λ_init)/(1 + e^{−k(S − (ρ+ν)/2)}),
λ_n = Ξ(ρ, ν, 0, 1, k), λ_τ = Ξ(ρ, ν, 2, 1, k), paper values ρ = 1, ν = 10, k = 2. The paper's Ξ
gives λ_n(ρ) = 1.2·10⁻⁴, not 0, so the boundary is not strictly impenetrable; ``exact=True``
(default) rescales the sigmoid on [ρ, ν] so that λ_n(ρ) = 0 and λ_n(ν) = 1 exactly, and holds
the end values outside. Tail effect (as ``modulation.py``): a velocity that already points
away from the unsafe region (nᵀf ≥ 0) keeps its normal component, λ_n = 1; so a start
outside the data region may move in, never further out.

**Concave obstacles** (eq. modulation_riemannian): β = (1 − Ξ(S_O; 0, 1)) exp(−(‖G_O v‖/‖v‖)²/2w_β²)
rises as the modulation stalls the flow (and is exactly 0 where S_O ≥ ν), and g = ‖f‖ t is
tangent to the level of S (t ⊥ n). The side t is chosen by a geodesic to the target under
M(z) (``safety.guides``): t is the tangent-plane part of the direction to the geodesic's
next node.

The tangential field is opt-in (``SafetyConfig(tangential=True)``): on a concave union of
spheres it frees some stalled starts but lets others in along the crease where two spheres
meet (docs/benchmarks/safety.md).
"""

import copy
from dataclasses import asdict, dataclass

import numpy as np
import torch

from ncds_drake.errors import NCDSError
from ncds_drake.safety.riemann import AmbientMetric, DecoderVariance, GaussianObstacle, PullbackMetric
from ncds_drake.validate import as_states, positive

FAR = 1e6      # S of a cause whose volume share underflows (float64): far outside every band


@dataclass(frozen=True)
class SafetyConfig:
    """Ξ's parameters (appendix matrixD) and the field's construction (module docstring)."""

    rho: float = 1.0            # S at which the unsafe region becomes impenetrable
    nu: float = 10.0            # S from which the modulation is inactive
    k: float = 2.0              # the sigmoid's steepness
    exact: bool = True          # λ_n(ρ) = 0 and λ_n(ν) = 1 exactly (see module docstring)
    smoothing: float = 0.05     # τ of the soft minimum, in units of S
    data_level: float = 2.0     # the data region's edge: V₀/V_μ = data_level
    tangential: bool = False    # add β G_O g (concave obstacles); off by default: see module docstring
    beta_width: float = 0.2     # w_β of β

    def __post_init__(self):
        for name in ("rho", "nu", "k", "smoothing", "beta_width"):
            positive(getattr(self, name), name)
        if not self.nu > self.rho:
            raise NCDSError(f"nu must exceed rho (modulation active between them), got rho={self.rho}, nu={self.nu}")
        if not self.data_level > 1:
            raise NCDSError(f"data_level must be > 1 (a volume ratio), got {self.data_level}")


def xi(S: torch.Tensor, config: SafetyConfig, start: float, end: float) -> torch.Tensor:
    """Ξ(ρ, ν, λ_init=start, λ_end=end, k) at S (eq. sigma); rescaled to hit its ends at ρ, ν if exact."""
    c = config
    sig = torch.sigmoid(c.k * (S - 0.5 * (c.rho + c.nu)))
    if not c.exact:
        return start + (end - start) * sig
    lo, hi = (torch.sigmoid(torch.tensor(c.k * (v - 0.5 * (c.rho + c.nu)), dtype=S.dtype)) for v in (c.rho, c.nu))
    frac = ((sig - lo) / (hi - lo)).clamp(0.0, 1.0)      # the definition: constant outside [ρ, ν]
    return start + (end - start) * frac


class SafetyField:
    """S(z), n(z) and G_M(z) of a latent skill's safety region (module docstring).

    ``skill`` is a LatentSkill, ``obstacles`` a list of ``GaussianObstacle`` in the skill's
    position entries (from ``position_start``), ``variance`` the decoder's σ(z) (default: the
    skill's own). α_k starts at ``analytic_alpha``; ``safety.calibration.calibrate`` finds
    it numerically as in the paper's appendix. Every query takes the obstacle centres
    (K, P) as an optional argument (default: the field's own), so one field serves any
    number of simulations with moving obstacles; ``moved`` gives a field with other ones.
    ``guide`` (``safety.guides.Guide``, or None) picks the tangential field's side.
    """

    far = FAR

    def __init__(self, skill, obstacles=(), config: SafetyConfig = SafetyConfig(),
                 variance: DecoderVariance | None = None, position_start: int = 0, alphas=None):
        if not getattr(skill, "is_latent", False) or not hasattr(skill, "vae"):
            raise NCDSError(f"a safety region needs a latent skill (kind 'latent'), got {type(skill).__name__}")
        variance = skill.variance if variance is None else variance
        self.skill, self.config = skill, config
        self.metric = PullbackMetric(skill, variance, AmbientMetric(skill.dim, obstacles, position_start))
        self.alpha_data = config.rho * (config.data_level - 1.0)
        self.alphas = [self.analytic_alpha(o) for o in obstacles] if alphas is None \
            else [positive(a, "alpha") for a in alphas]
        if len(self.alphas) != len(self.obstacles):
            raise NCDSError(f"{len(self.alphas)} α values for {len(self.obstacles)} obstacles")
        self.check_centres(self.centres())
        self.guide = None
        self.fast = None                     # S and ∇S in float64 numpy, once compile() is called
        self.compile_error = None
        self.A_inv = torch.linalg.inv(self.mean_pullback())

    def analytic_alpha(self, o: GaussianObstacle) -> float:
        """α_k = ρ ((1 + w e^{−1/2})^{d/2} − 1): S_k = ρ exactly where ‖μ_P − o‖ = r (the
        value ``calibrate`` finds numerically, to round-off)."""
        return self.config.rho * ((1.0 + o.weight * np.exp(-0.5)) ** (0.5 * self.skill.latent_dim) - 1.0)

    # Obstacles: their centres may change (no retraining); each keeps its α.
    @property
    def obstacles(self) -> tuple:
        return self.metric.ambient.obstacles

    @property
    def position_start(self) -> int:
        return self.metric.ambient.position_start

    @property
    def position_dim(self) -> int:
        return self.metric.ambient.position_dim

    def centres(self) -> np.ndarray:
        """The field's own obstacle centres (K, P)."""
        return np.array([o.center for o in self.obstacles], dtype=np.float64).reshape(len(self.obstacles), self.position_dim)

    def check_centres(self, centres) -> np.ndarray:
        """Obstacle centres as a finite (K, P) array, (K·P,) accepted; refused when one covers the
        skill's target (it would be unreachable)."""
        P = self.position_dim
        c = self.per_obstacle(centres, "centres", "centre(s)")
        target = self.skill.target[self.position_start:self.position_start + P]
        for i, o in enumerate(self.obstacles):
            if np.linalg.norm(target - c[i]) <= o.radius:
                raise NCDSError(f"obstacle {i} (centre {c[i].tolist()}, radius {o.radius}) covers the skill's target "
                                f"{self.skill.target.tolist()}: the target would be unreachable")
        return c

    def moved(self, centres) -> "SafetyField":
        """The same field with the obstacles at other centres (K, P); α and everything else stay."""
        c = self.check_centres(centres)
        other = copy.copy(self)
        other.metric = self.metric.with_obstacles([o.moved(ci) for o, ci in zip(self.obstacles, c)])
        return other

    def check_start(self, x0, centres=None) -> None:
        """Refuse a start inside an obstacle (it could never leave it)."""
        x0, _ = as_states(x0, self.skill.dim, "start")
        c = self.centres() if centres is None else self.check_centres(centres)
        s, P = self.position_start, self.position_dim
        for i, o in enumerate(self.obstacles):
            inside = np.linalg.norm(x0[:, s:s + P] - c[i], axis=-1) <= o.radius
            if np.any(inside):
                raise NCDSError(f"start {x0[np.argmax(inside)].tolist()} is inside obstacle {i} (centre "
                                f"{c[i].tolist()}, radius {o.radius})")

    def parameters(self, centres=None) -> tuple[torch.Tensor, ...]:
        """(centres (K, P), radii (K,), weights (K,), α = [α_D, α_1 … α_K]), float64; the
        centres are the field's own unless given (checked, (K, P) or (K·P,))."""
        o = self.obstacles
        c = self.centres() if centres is None else self.check_centres(centres)
        return (torch.from_numpy(c),
                torch.tensor([ob.radius for ob in o], dtype=torch.float64),
                torch.tensor([ob.weight for ob in o], dtype=torch.float64),
                torch.tensor([self.alpha_data] + list(self.alphas), dtype=torch.float64))

    # The volume shares and the scaled distance, for a batch of latent points (B, d). The
    # obstacles enter as tensors, so moving one never recompiles.
    def volume_shares(self, z: torch.Tensor, x: torch.Tensor, centres, radii, weights) -> torch.Tensor:
        """(B, 1 + K): [V₀/V_μ − 1, c_1^{d/2} − 1, …, c_K^{d/2} − 1] at z, with x = μ(z), float64.

        Data: J_σ = σ gᵀ is rank one (``DecoderVariance.grad_log_sigma``), so
        V₀/V_μ = √(1 + ‖σ‖² gᵀ A⁻¹ g) with A = J_μᵀ J_μ; we freeze A at its mean Ā over the
        demonstrations' codes, so ∇S needs no second derivative of the flow.
        Obstacles: c_k = 1 + w_k exp(−‖x_P − o_k‖²/2r_k²). On the position block of M(z)
        obstacle k multiplies both terms by c_k, so there V_k/V₀ = c_k^{d/2} exactly (tested
        against the determinants): a function of the decoded distance alone."""
        var = self.metric.variance
        z = z.double()
        sigma, g = var(z), var.grad_log_sigma(z)
        q = (sigma ** 2).sum(-1) * torch.einsum("bi,ij,bj->b", g, self.A_inv, g)
        start = self.position_start
        p = x[:, start:start + centres.shape[-1]]
        c = 1.0 + weights * torch.exp(-((p[:, None, :] - centres) ** 2).sum(-1) / (2 * radii ** 2))
        return torch.cat([(torch.sqrt(1.0 + q) - 1.0)[:, None], c ** (0.5 * z.shape[-1]) - 1.0], dim=-1)

    @staticmethod
    def scaled_fields(shares: torch.Tensor, alphas: torch.Tensor) -> torch.Tensor:
        """[S_D, S_1 … S_K] = α / share (FAR where a share underflows)."""
        safe = shares > alphas / FAR
        return torch.where(safe, alphas / torch.where(safe, shares, 1.0), FAR)

    def guards_of(self, z: torch.Tensor, centres, radii, weights, alphas, decode=None) -> torch.Tensor:
        """(B, 2): [S_D, S_O] at z (B × d), from explicit parameters; S_O is the soft minimum
        over the obstacles. ``decode`` replaces μ (the compiled query's traceable form)."""
        x = (self.skill.vae.decode if decode is None else decode)(z).double()
        fields = self.scaled_fields(self.volume_shares(z, x, centres, radii, weights), alphas)
        if fields.shape[-1] == 1:
            return torch.cat([fields, torch.full_like(fields, FAR)], dim=-1)
        tau = self.config.smoothing
        S_O = -tau * torch.logsumexp(-fields[:, 1:] / tau, dim=-1, keepdim=True)
        return torch.cat([fields[:, :1], S_O], dim=-1)

    def guards_and_gradients(self, z, centres, radii, weights, alphas, decode=None):
        """(S (B, 2), ∇S (B, 2, d)): d forward-mode JVPs of S(z), one per latent axis (the
        rows are independent, so one tangent e_i serves the batch): exact autograd of the
        realized field, first derivatives of the flow only."""
        columns = []
        for i in range(z.shape[-1]):
            e = torch.zeros_like(z)
            e[:, i] = 1.0
            S, col = torch.func.jvp(lambda zz: self.guards_of(zz, centres, radii, weights, alphas, decode), (z,), (e,))
            columns.append(col)
        return S, torch.stack(columns, dim=-1)

    def decode(self, z: torch.Tensor) -> torch.Tensor:
        """μ(z) in float64, (B, D)."""
        return self.skill.vae.decode(z.to(self.skill.dtype)).double()

    def guards(self, z: torch.Tensor, centres=None) -> torch.Tensor:
        """(B, 2): the data field S_D and the obstacles' field S_O at latent points (B, d)."""
        return self.guards_of(z.to(self.skill.dtype), *self.parameters(centres))

    def scaled_distance(self, z: torch.Tensor, centres=None) -> torch.Tensor:
        """S(z) = min(S_D, S_O) (B,): below ρ is unsafe (for maps and counts)."""
        return self.guards(z, centres).min(dim=-1).values

    def shares(self, z: torch.Tensor, centres=None) -> torch.Tensor:
        """(B, 1 + K): each cause's volume share, before α (Fig. obstacle_definition, panel 3)."""
        z = z.to(self.skill.dtype)
        return self.volume_shares(z, self.decode(z), *self.parameters(centres)[:3])

    def fields(self, z: torch.Tensor, centres=None) -> torch.Tensor:
        """(B, 1 + K): S_D and each S_k separately (for maps and calibration)."""
        c, radii, weights, alphas = self.parameters(centres)
        z = z.to(self.skill.dtype)
        return self.scaled_fields(self.volume_shares(z, self.decode(z), c, radii, weights), alphas)

    def distance_and_gradient(self, z: torch.Tensor, centres=None) -> tuple[torch.Tensor, torch.Tensor]:
        """([S_D, S_O] (B, 2), their gradients (B, 2, d)), by forward-mode autograd."""
        z = z.to(self.skill.dtype).contiguous()
        fn = self.fast if (self.fast is not None and not torch.is_grad_enabled()) else self.guards_and_gradients
        return fn(z, *self.parameters(centres))

    def mean_pullback(self) -> torch.Tensor:
        """Ā: the mean of J_μᵀ J_μ over every 10th demonstration code (float64)."""
        x = np.concatenate([p[::10] for p in self.skill.dataset.positions])
        z = torch.as_tensor(self.skill.encode(x), dtype=self.skill.dtype)
        with torch.no_grad():
            J = self.metric.decoder_jacobian(z)[1].double()
        return (J.transpose(1, 2) @ J).mean(0)

    # The modulation: G_M = G_O G_D, the obstacles' guard acting last.
    def guard_factor(self, S: torch.Tensor, grad: torch.Tensor, v: torch.Tensor):
        """(G (B, d, d), n (B, d)) of one guard for the velocity v it receives (tail effect)."""
        norm = grad.norm(dim=-1, keepdim=True)
        n = torch.where(norm > 0, grad / torch.where(norm > 0, norm, torch.ones_like(norm)), torch.zeros_like(grad))
        lam_n = xi(S, self.config, 0.0, 1.0)
        lam_t = xi(S, self.config, 2.0, 1.0)
        lam_n = torch.where((n * v).sum(-1) >= 0, torch.ones_like(lam_n), lam_n)
        eye = torch.eye(v.shape[-1], dtype=v.dtype)
        nn_t = n[:, :, None] * n[:, None, :]
        return lam_n[:, None, None] * nn_t + lam_t[:, None, None] * (eye - nn_t), n

    def obstacle_rate(self, z: torch.Tensor, centres, velocities) -> torch.Tensor:
        """∂S_O/∂t (B,) from the obstacles' motion alone, Σ_k ∂S_O/∂o_k · ȯ_k: one forward-mode
        JVP of S_O in the centres (K, P) along their velocities ``velocities`` (K, P)."""
        c, radii, weights, alphas = self.parameters(centres)
        o_dot = torch.from_numpy(self.check_velocities(velocities))
        z = z.to(self.skill.dtype).contiguous()
        _, rate = torch.func.jvp(lambda cc: self.guards_of(z, cc, radii, weights, alphas)[:, 1], (c,), (o_dot,))
        return rate

    def check_velocities(self, velocities) -> np.ndarray:
        """Obstacle velocities as a finite (K, P) float64 array, (K·P,) accepted."""
        return self.per_obstacle(velocities, "velocities", "velocity(ies)").copy()

    def per_obstacle(self, values, what: str, each: str) -> np.ndarray:
        """``values`` as a finite (K, P) float64 array ((K·P,) accepted), or an NCDSError naming
        ``what`` (the obstacles' centres or velocities)."""
        K, P = len(self.obstacles), self.position_dim
        try:
            v = np.asarray(values, dtype=np.float64)
        except (TypeError, ValueError):
            raise NCDSError(f"obstacle {what} must be numbers, shape ({K}, {P}) or ({K * P},)") from None
        if v.size != K * P or not np.all(np.isfinite(v)):
            raise NCDSError(f"obstacle {what} must be {K} finite {each} of {P} entries, shape ({K}, {P}) or "
                            f"({K * P},); got shape {np.shape(values)}")
        return v.reshape(K, P)

    def modulate(self, z: torch.Tensor, f: torch.Tensor, centres=None,
                 velocities=None) -> tuple[torch.Tensor, torch.Tensor]:
        """(f̂ (B, d), [S_D, S_O] (B, 2)) with f̂ = G_O (G_D f + β g) (eq. modulation_riemannian).

        G_D keeps the flow inside the data region (a start outside may move in, never further
        out); G_O, applied last, keeps every obstacle impenetrable wherever the state is,
        also inside the data guard's band. g = ‖v‖ t, t ⊥ n_O (``tangent``), β from the
        obstacles' stall ‖G_O v‖/‖v‖ (module docstring). Moving obstacles (``velocities``):
        f̂ = G_O (G_D f − w) + w (``modulate_relative``)."""
        f_rel, w, S = self.modulate_relative(z, f, centres, velocities)
        return f_rel + w, S

    def modulate_relative(self, z: torch.Tensor, f: torch.Tensor, centres=None, velocities=None):
        """(f̂_rel (B, d), w (B, d), S (B, 2)) for obstacles moving at ``velocities`` (K, P), ȯ_k
        (``None``: at rest, w = 0): G_O acts on the velocity relative to
        w = −a Ṡ_o ∇S_O/‖∇S_O‖², the latent velocity that keeps pace with them (Ṡ_o =
        ``obstacle_rate``), f̂_rel = G_O (G_D f − w). a = 1 − Ξ(S_O; 0, 1) is the guard's
        activity: 1 at ρ, 0 from ν on, so the motion is felt only in the modulation band. On
        the boundary then dS_O/dt = ∇S_O·(f̂_rel + w) + Ṡ_o ≥ 0 (the relative-velocity
        modulation of Khansari-Zadeh & Billard 2012, in the latent space)."""
        S, grad = self.distance_and_gradient(z, centres)
        S, grad = S.to(f.dtype), grad.to(f.dtype)
        if velocities is None:
            w = torch.zeros_like(f)
        else:
            rate = self.obstacle_rate(z, centres, velocities).to(f.dtype) * xi(S[:, 1], self.config, 1.0, 0.0)
            sq = (grad[:, 1] ** 2).sum(-1, keepdim=True)
            w = torch.where(sq > 0, -rate[:, None] * grad[:, 1] / torch.where(sq > 0, sq, torch.ones_like(sq)),
                            torch.zeros_like(f))
        return self.modulation(z, f, S, grad, w), w, S

    def modulation(self, z: torch.Tensor, f: torch.Tensor, S: torch.Tensor, grad: torch.Tensor,
                   w: torch.Tensor | None = None) -> torch.Tensor:
        """G_O (G_D f − w) + β G_O g (B, d) from the guards S (B, 2) and their gradients
        (B, 2, d) at z and the obstacles' pace w (B, d) or None (``modulate_relative``)."""
        G_D, _ = self.guard_factor(S[:, 0], grad[:, 0], f)
        v = torch.einsum("bij,bj->bi", G_D, f)
        if w is not None:
            v = v - w
        G_O, n_O = self.guard_factor(S[:, 1], grad[:, 1], v)
        out = torch.einsum("bij,bj->bi", G_O, v)
        if self.config.tangential and self.obstacles:
            speed = v.norm(dim=-1)
            ratio = out.norm(dim=-1) / speed.clamp_min(1e-12)
            active = 1.0 - xi(S[:, 1], self.config, 0.0, 1.0)     # 1 at ρ, exactly 0 from ν on
            beta = torch.where(speed > 0, active * torch.exp(-ratio ** 2 / (2 * self.config.beta_width ** 2)),
                               torch.zeros_like(speed))
            g = speed[:, None] * self.tangent(z, n_O, v)
            out = out + beta[:, None] * torch.einsum("bij,bj->bi", G_O, g)
        return out

    def tangent(self, z: torch.Tensor, n: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
        """t ⊥ n of unit length: towards the guide's next node when a guide is set
        (``safety.guides.plan``), else along v's own tangential part (keep sliding the way
        the flow already goes); where that part vanishes (v ∥ n, the concave pocket's stall),
        along the basis axis least aligned with n."""
        a = self.guide.direction(z) if self.guide is not None else v
        t = a - (a * n).sum(-1, keepdim=True) * n
        norm = t.norm(dim=-1, keepdim=True)
        small = norm < 1e-6 * a.norm(dim=-1, keepdim=True).clamp_min(1e-30)
        if torch.any(small):
            basis = torch.eye(n.shape[-1], dtype=n.dtype)[n.abs().argmin(dim=-1)]
            alt = basis - (basis * n).sum(-1, keepdim=True) * n
            t = torch.where(small, alt, t)
            norm = t.norm(dim=-1, keepdim=True)
        return t / norm

    # Speed and files.
    def compile(self, tolerance: float = 1e-6) -> "SafetyField":
        """Give S and ∇S a fast path: the float64 numpy twin with the JVPs in closed form
        (``query.safety``; the obstacle centres stay inputs, so moving them costs nothing),
        used for queries without grad. It is checked against this field in float64 on the
        demonstrations' codes and refused (NCDSError) if ∇S differs by more than
        ``tolerance`` (relative)."""
        from ncds_drake.query.latent import LatentQuery
        from ncds_drake.query.safety import SafetyQuery
        reference = SafetyField(self.skill.to(torch.float64), self.obstacles, self.config, self.metric.variance,
                                self.position_start, self.alphas)
        z = torch.as_tensor(reference.skill.encode(np.concatenate([p[::40] for p in self.skill.dataset.positions])))
        params = self.parameters()
        with torch.no_grad():
            S0, g0 = reference.guards_and_gradients(z, *params)
        query = SafetyQuery(self, LatentQuery(self.skill))
        S1, g1 = query.guards(z.numpy(), params[0].numpy())
        scale = g0.norm(dim=-1).clamp_min(1e-6 * float(g0.norm(dim=-1).max()))
        err = float(((torch.from_numpy(g1) - g0).norm(dim=-1) / scale).max())
        if not err <= tolerance:
            raise NCDSError(f"the fast safety gradient differs from eager float64 by {err:.2e} (tolerance "
                            f"{tolerance:g}); run without compiling")

        def fast(z, centres, radii, weights, alphas):     # radii, weights and α are the field's own
            S, grad = query.guards(z.double().numpy(), centres.numpy())
            return torch.from_numpy(S), torch.from_numpy(grad)
        self.fast, self.compile_error = fast, err
        return self

    def to_dict(self) -> dict:
        return {"config": asdict(self.config), "alphas": [float(a) for a in self.alphas],
                "obstacles": [asdict(o) for o in self.obstacles], "position_start": self.position_start}

    @classmethod
    def from_dict(cls, skill, d: dict) -> "SafetyField":
        obstacles = [GaussianObstacle(tuple(o["center"]), o["radius"], o["weight"]) for o in d["obstacles"]]
        return cls(skill, obstacles, SafetyConfig(**d["config"]), position_start=d["position_start"],
                   alphas=d["alphas"])
