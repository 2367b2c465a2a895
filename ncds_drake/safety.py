"""Riemannian safety regions: latent obstacle avoidance that keeps a latent skill on its data
(paper Sec. "Latent obstacle avoidance and Riemannian safety regions", appendices matrixD
and alpha).

The latent field f(z) is modulated, f̂ = G_M(z) (f(z) + β g(z)) (eq. modulation_riemannian),
with G_M = E D E⁻¹, E = [n, e_1 … e_{d−1}] orthonormal and n = ∇S/‖∇S‖ the normal of a
scaled distance field S (autograd). Since E is orthonormal, G_M = λ_n n nᵀ + λ_τ (I − n nᵀ).

**The scaled distance field.** The paper rescales a distance field by the inverse metric
volume, S = α/V̄(z), with normalised volumes V̄ and α chosen on a latent grid so that the
ρ-level of S lies on the real obstacle. With one α for the whole field this cannot work
here: on the bundled pose skill the obstacle-free volume V₀ varies 35× across the data's
latent box (the flow stretches unevenly), so one level of V is not one obstacle boundary.
We therefore normalise each unsafe cause by the volume it multiplies, and take a smooth
minimum of one field per cause (``pullback`` metrics from ``riemann.py``):

    S_k(z) = α_k / (V_k(z)/V₀(z) − 1)      obstacle k (V_k: metric with obstacle k only),
    S_D(z) = α_D / (V₀(z)/V_μ(z) − 1)      outside the data (V_μ: the J_μ term alone),
    S(z)   = −τ log(e^{−S_D/τ} + Σ_k e^{−S_k/τ}).

V_k/V₀ depends, to first order, on the decoded distance ‖μ_P(z) − o_k‖ alone, so α_k,
calibrated once along latent rays (``calibrate``: the ρ-level decodes onto the sphere of
radius r_k), stays valid when the obstacle moves. V₀/V_μ − 1 is the share of the volume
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
rises as the modulation stalls the flow (and is exactly 0 where S_O ≥ ν), and g = ‖f‖ t is tangent to the level of S (t ⊥ n). The side
t is chosen by a geodesic to the target under M(z) (``Guide``): t is the tangent-plane part
of the direction to the geodesic's next node.

Measured (``benchmarks/bench_safety.py``, reach skill, 100 starts): the tangential field
frees some stalled starts but lets others into a concave union of spheres (7 entries of 97
without a guide, 1 with per-start geodesic guides, 12–13 mm deep along the crease where two
spheres meet), and β balances the flow's own sliding at ‖f_τ‖/‖f‖ ≈ 0.18 when the guide's side
opposes it. Without it there were no entries. It is therefore opt-in
(``SafetyConfig(tangential=True)``).
"""

from dataclasses import asdict, dataclass

import numpy as np
import torch

from ncds_drake.errors import NCDSError
from ncds_drake.riemann import AmbientMetric, DecoderVariance, GaussianObstacle, PullbackMetric, geodesic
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


class Guide:
    """A geodesic polyline to the target; ``direction(z)`` points to the node after the nearest one."""

    def __init__(self, path: np.ndarray):
        self.path = torch.as_tensor(np.asarray(path), dtype=torch.float32)

    def direction(self, z: torch.Tensor) -> torch.Tensor:
        nearest = torch.cdist(z.to(self.path.dtype), self.path).argmin(dim=-1)
        ahead = self.path[(nearest + 1).clamp(max=len(self.path) - 1)]
        return (ahead.to(z.dtype) - z)


class SafetyField:
    """S(z), n(z), G_M(z) and the modulated latent skill (module docstring).

    ``skill`` is a LatentSkill, ``obstacles`` a list of ``GaussianObstacle`` in the skill's
    position entries (from ``position_start``), ``variance`` the decoder's σ(z) (default: the
    skill's own, ``skill.variance``). α_k starts at ``analytic_alpha``; ``calibrate()`` finds
    it numerically as in the paper's appendix and reports the boundary's decoded radius.
    """

    def __init__(self, skill, obstacles=(), config: SafetyConfig = SafetyConfig(),
                 variance: DecoderVariance | None = None, position_start: int = 0, alphas=None):
        from ncds_drake.latent_skill import LatentSkill
        if not isinstance(skill, LatentSkill):
            raise NCDSError(f"a safety region needs a latent skill (kind 'latent'), got {type(skill).__name__}")
        variance = skill.variance if variance is None else variance
        self.skill, self.config = skill, config
        self.metric = PullbackMetric(skill, variance, AmbientMetric(skill.dim, obstacles, position_start))
        self.alpha_data = config.rho * (config.data_level - 1.0)
        self.alphas = [self.analytic_alpha(o) for o in obstacles] if alphas is None \
            else [positive(a, "alpha") for a in alphas]
        self._check_obstacles(self.obstacles)
        self.guide = None
        self._fast = None                    # the torch.compile'd S and ∇S, once compile() is called
        self.compile_error = None
        self._A_inv = torch.linalg.inv(self._mean_pullback())

    def analytic_alpha(self, o: GaussianObstacle) -> float:
        """α_k = ρ ((1 + w e^{−1/2})^{d/2} − 1): S_k = ρ exactly where ‖μ_P − o‖ = r (the
        value ``calibrate`` finds numerically, to round-off)."""
        return self.config.rho * ((1.0 + o.weight * np.exp(-0.5)) ** (0.5 * self.skill.latent_dim) - 1.0)

    # Obstacles: they may move (no retraining); each keeps its calibrated α.
    @property
    def obstacles(self) -> tuple:
        return self.metric.ambient.obstacles

    def _check_obstacles(self, obstacles):
        target = self.skill.target
        for i, o in enumerate(obstacles):
            gap = float(o.distance(target[self.metric.ambient.position_start:]))
            if gap <= 0:
                raise NCDSError(f"obstacle {i} (centre {list(o.center)}, radius {o.radius}) covers the skill's target "
                                f"{target.tolist()}: the target would be unreachable")

    def check_start(self, x0) -> None:
        """Refuse a start inside an obstacle (it could never leave it)."""
        x0, _ = as_states(x0, self.skill.dim, "start")
        s = self.metric.ambient.position_start
        for i, o in enumerate(self.obstacles):
            inside = o.distance(x0[:, s:]) <= 0
            if np.any(inside):
                raise NCDSError(f"start {x0[np.argmax(inside)].tolist()} is inside obstacle {i} (centre "
                                f"{list(o.center)}, radius {o.radius})")

    def move(self, centres) -> None:
        """Move the obstacles to new centres (K, P); α and everything else stay."""
        centres = np.asarray(centres, dtype=np.float64).reshape(len(self.obstacles), -1)
        moved = [o.moved(c) for o, c in zip(self.obstacles, centres)]
        self._check_obstacles(moved)
        self.metric = self.metric.with_obstacles(moved)

    # The volume shares and the scaled distance, for a batch of latent points (B, d). The
    # obstacles enter as tensors (``_parameters``), so moving one never recompiles.
    def _parameters(self) -> tuple[torch.Tensor, ...]:
        """(centres (K, P), radii (K,), weights (K,), α = [α_D, α_1 … α_K]), float64."""
        if len(self.alphas) != len(self.obstacles):
            raise NCDSError(f"{len(self.alphas)} α values for {len(self.obstacles)} obstacles")
        o = self.obstacles
        return (torch.tensor([ob.center for ob in o], dtype=torch.float64).reshape(len(o), -1),
                torch.tensor([ob.radius for ob in o], dtype=torch.float64),
                torch.tensor([ob.weight for ob in o], dtype=torch.float64),
                torch.tensor([self.alpha_data] + list(self.alphas), dtype=torch.float64))

    def _shares(self, z: torch.Tensor, x: torch.Tensor, centres, radii, weights) -> torch.Tensor:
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
        q = (sigma ** 2).sum(-1) * torch.einsum("bi,ij,bj->b", g, self._A_inv, g)
        start = self.metric.ambient.position_start
        p = x[:, start:start + centres.shape[-1]]
        c = 1.0 + weights * torch.exp(-((p[:, None, :] - centres) ** 2).sum(-1) / (2 * radii ** 2))
        return torch.cat([(torch.sqrt(1.0 + q) - 1.0)[:, None], c ** (0.5 * z.shape[-1]) - 1.0], dim=-1)

    @staticmethod
    def _fields(shares: torch.Tensor, alphas: torch.Tensor) -> torch.Tensor:
        """[S_D, S_1 … S_K] = α / share (FAR where a share underflows)."""
        safe = shares > alphas / FAR
        return torch.where(safe, alphas / torch.where(safe, shares, torch.ones_like(shares)),
                           torch.full_like(shares, FAR))

    def _guards(self, z: torch.Tensor, centres, radii, weights, alphas) -> torch.Tensor:
        """(B, 2): [S_D, S_O] at z (float32, B × d); S_O is the soft minimum over the obstacles."""
        x = self.skill.vae.decode(z).double()
        fields = self._fields(self._shares(z, x, centres, radii, weights), alphas)
        if fields.shape[-1] == 1:
            return torch.cat([fields, torch.full_like(fields, FAR)], dim=-1)
        tau = self.config.smoothing
        S_O = -tau * torch.logsumexp(-fields[:, 1:] / tau, dim=-1, keepdim=True)
        return torch.cat([fields[:, :1], S_O], dim=-1)

    def _distance_and_gradient(self, z, centres, radii, weights, alphas):
        """(S (B, 2), ∇S (B, 2, d)): d forward-mode JVPs of S(z), one per latent axis (the
        rows are independent, so one tangent e_i serves the batch): exact autograd of the
        realized field, first derivatives of the flow only."""
        columns = []
        for i in range(z.shape[-1]):
            e = torch.zeros_like(z)
            e[:, i] = 1.0
            S, col = torch.func.jvp(lambda zz: self._guards(zz, centres, radii, weights, alphas), (z,), (e,))
            columns.append(col)
        return S, torch.stack(columns, dim=-1)

    def guards(self, z: torch.Tensor) -> torch.Tensor:
        """(B, 2): the data field S_D and the obstacles' field S_O at latent points (B, d)."""
        return self._guards(z.to(self.skill.dtype), *self._parameters())

    def scaled_distance(self, z: torch.Tensor) -> torch.Tensor:
        """S(z) = min(S_D, S_O) (B,): below ρ is unsafe (for maps and counts)."""
        return self.guards(z).min(dim=-1).values

    def shares(self, z: torch.Tensor) -> torch.Tensor:
        """(B, 1 + K): each cause's volume share, before α (Fig. obstacle_definition, panel 3)."""
        z = z.to(self.skill.dtype)
        return self._shares(z, self._decode(z), *self._parameters()[:3])

    def fields(self, z: torch.Tensor) -> torch.Tensor:
        """(B, 1 + K): S_D and each S_k separately (for maps and calibration)."""
        centres, radii, weights, alphas = self._parameters()
        z = z.to(self.skill.dtype)
        return self._fields(self._shares(z, self._decode(z), centres, radii, weights), alphas)

    def distance_and_gradient(self, z: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """([S_D, S_O] (B, 2), their gradients (B, 2, d)), by forward-mode autograd."""
        z = z.to(self.skill.dtype).contiguous()
        fn = self._fast if (self._fast is not None and not torch.is_grad_enabled()) else self._distance_and_gradient
        return fn(z, *self._parameters())

    def _mean_pullback(self) -> torch.Tensor:
        """Ā: the mean of J_μᵀ J_μ over every 10th demonstration code (float64)."""
        x = np.concatenate([p[::10] for p in self.skill.dataset.positions])
        z = torch.as_tensor(self.skill.encode(x), dtype=self.skill.dtype)
        with torch.no_grad():
            J = self.metric.decoder_jacobian(z)[1].double()
        return (J.transpose(1, 2) @ J).mean(0)

    def _decode(self, z: torch.Tensor) -> torch.Tensor:
        return self.skill.vae.decode(z.to(self.skill.dtype)).double()

    # The modulation: G_M = G_O G_D, the obstacles' guard acting last.
    def _factor(self, S: torch.Tensor, grad: torch.Tensor, v: torch.Tensor):
        """(G (B, d, d), n (B, d)) of one guard for the velocity v it receives (tail effect)."""
        norm = grad.norm(dim=-1, keepdim=True)
        n = torch.where(norm > 0, grad / torch.where(norm > 0, norm, torch.ones_like(norm)), torch.zeros_like(grad))
        lam_n = xi(S, self.config, 0.0, 1.0)
        lam_t = xi(S, self.config, 2.0, 1.0)
        lam_n = torch.where((n * v).sum(-1) >= 0, torch.ones_like(lam_n), lam_n)
        eye = torch.eye(v.shape[-1], dtype=v.dtype)
        nn_t = n[:, :, None] * n[:, None, :]
        return lam_n[:, None, None] * nn_t + lam_t[:, None, None] * (eye - nn_t), n

    def modulate(self, z: torch.Tensor, f: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(f̂ (B, d), [S_D, S_O] (B, 2)) with f̂ = G_O (G_D f + β g) (eq. modulation_riemannian).

        G_D keeps the flow inside the data region (a start outside may move in, never further
        out); G_O, applied last, keeps every obstacle impenetrable wherever the state is,
        also inside the data guard's band. g = ‖v‖ t, t ⊥ n_O (``_tangent``), β from the
        obstacles' stall ‖G_O v‖/‖v‖ (module docstring)."""
        S, grad = self.distance_and_gradient(z)
        S, grad = S.to(f.dtype), grad.to(f.dtype)
        G_D, _ = self._factor(S[:, 0], grad[:, 0], f)
        v = torch.einsum("bij,bj->bi", G_D, f)
        G_O, n_O = self._factor(S[:, 1], grad[:, 1], v)
        out = torch.einsum("bij,bj->bi", G_O, v)
        if self.config.tangential and self.obstacles:
            speed = v.norm(dim=-1)
            ratio = out.norm(dim=-1) / speed.clamp_min(1e-12)
            active = 1.0 - xi(S[:, 1], self.config, 0.0, 1.0)     # 1 at ρ, exactly 0 from ν on
            beta = torch.where(speed > 0, active * torch.exp(-ratio ** 2 / (2 * self.config.beta_width ** 2)),
                               torch.zeros_like(speed))
            g = speed[:, None] * self._tangent(z, n_O, v)
            out = out + beta[:, None] * torch.einsum("bij,bj->bi", G_O, g)
        return out, S

    def _tangent(self, z: torch.Tensor, n: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
        """t ⊥ n of unit length: towards the guide's next node when a guide is set (``plan``),
        else along v's own tangential part (keep sliding the way the flow already goes);
        where that part vanishes (v ∥ n, the concave pocket's stall), along the basis axis
        least aligned with n."""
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

    def plan(self, x0, points: int = 24, iterations: int = 300) -> Guide:
        """Choose the tangential side from x0: the discretised geodesic from m(x0) to m(x*)
        under the pullback metric M(z) with the obstacles (``riemann.geodesic``), kept as
        ``self.guide`` and returned."""
        x0, _ = as_states(x0, self.skill.dim, "start")
        self.check_start(x0)
        z0, z1 = self.skill.encode(x0[0]), self.skill.encode(self.skill.target)
        path = geodesic(self.metric.energy, z0, z1, points=points, iterations=iterations)
        self.guide = Guide(path)
        return self.guide

    # The modulated latent skill, in the chart u = [z, z_e] (latent_skill.py).
    def chart_velocity(self, u: torch.Tensor) -> torch.Tensor:
        sk = self.skill
        d = sk.latent_dim
        z, z_e = u[:, :d], u[:, d:]
        gate = sk.gate(z_e.norm(dim=-1, keepdim=True))
        f_hat, _ = self.modulate(z, sk.latent_field(z))
        return torch.cat([gate * f_hat, -sk.transition_rate * z_e], dim=-1)

    def query(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """(ẋ (B, D), u (B, D), S (B,)) of the modulated skill at ambient states x (B, D)."""
        sk = self.skill
        inverse, push = sk._compiled if (sk._compiled is not None and not torch.is_grad_enabled()) \
            else (sk.vae.chart_inverse, sk._push_forward)
        u = inverse(x)
        d = sk.latent_dim
        z, z_e = u[:, :d].contiguous(), u[:, d:]
        gate = sk.gate(z_e.norm(dim=-1, keepdim=True))
        f_hat, S = self.modulate(z, sk.latent_field(z))
        u_dot = torch.cat([gate * f_hat, -sk.transition_rate * z_e], dim=-1)
        return push(u, u_dot), u, S

    def rollout(self, x0, steps: int, dt=None, method: str = "rk4") -> np.ndarray:
        """Modulated integral curves from x0 (integrated in the chart, decoded): (steps + 1, D)
        or (B, steps + 1, D); a start inside an obstacle is refused."""
        self.check_start(x0)
        return self.skill.rollout(x0, steps, dt, method, chart_velocity=self.chart_velocity)

    # Calibration of α_k (appendix alpha).
    def calibrate(self, rays: int = 16, reach: float = 3.0) -> dict:
        """α_k for each obstacle: along ``rays`` latent rays from the code of o_k, find where the
        decoded position crosses the sphere ‖μ_P − o_k‖ = r_k (bisection), and take α_k = ρ ×
        the median volume share V_k/V₀ − 1 there, so that S_k = ρ on the real boundary.
        Returns the decoded radius of the calibrated ρ-level along each ray, relative to r_k."""
        report = []
        alphas = []
        for k, o in enumerate(self.obstacles):
            zc, zb = self._boundary_points(o, rays, reach)
            with torch.no_grad():
                zt = torch.as_tensor(zb, dtype=torch.float32)
                share = self._shares(zt, self._decode(zt), *self._parameters()[:3])[:, 1 + k].numpy()
            if not np.any(np.isfinite(share)):
                raise NCDSError(f"obstacle {k}: no latent ray from its code crosses its boundary within {reach} "
                                "latent units; is it much larger than the demonstrated region?")
            alphas.append(self.config.rho * float(np.nanmedian(share)))
        self.alphas = alphas
        for k, o in enumerate(self.obstacles):
            report.append(self.boundary_error(k, rays, reach))
        return {"alphas": alphas, "boundary_relative_radius": report}

    def _ray_points(self, zc, rays):
        d = len(zc)
        if d == 2:
            ang = np.linspace(0, 2 * np.pi, rays, endpoint=False)
            return np.stack([np.cos(ang), np.sin(ang)], axis=1)
        gen = np.random.default_rng(0)
        v = gen.standard_normal((rays, d))
        return v / np.linalg.norm(v, axis=1, keepdims=True)

    def _decoded_distance(self, o, z):
        s = self.metric.ambient.position_start
        return o.distance(self.skill.decode(z)[..., s:]) + o.radius

    def _bisect(self, fn, zc, dirs, lo, hi, iters=40):
        """Along zc + t·dir, the t in [lo, hi] where fn changes sign; NaN on a ray where
        fn(lo) < 0 < fn(hi) does not hold (no crossing to find)."""
        lo, hi = np.full(len(dirs), lo), np.full(len(dirs), hi)
        valid = (fn(zc + lo[:, None] * dirs) < 0) & (fn(zc + hi[:, None] * dirs) > 0)
        for _ in range(iters):
            mid = 0.5 * (lo + hi)
            neg = fn(zc + mid[:, None] * dirs) < 0
            lo, hi = np.where(neg, mid, lo), np.where(neg, hi, mid)
        return np.where(valid, 0.5 * (lo + hi), np.nan)

    def _obstacle_code(self, o) -> np.ndarray:
        """The latent point whose decoding is nearest to o: from the nearest demo sample's
        code, 200 Adam steps on ‖μ_P(z) − o‖² (o itself need not lie on the manifold)."""
        s, P = self.metric.ambient.position_start, len(o.center)
        demos = np.concatenate(self.skill.dataset.positions)
        z = torch.as_tensor(self.skill.encode(demos[np.argmin(o.distance(demos[:, s:]))]), dtype=torch.float32)
        z = z.clone().requires_grad_(True)
        centre = torch.tensor(o.center, dtype=torch.float32)
        opt = torch.optim.Adam([z], lr=0.02)
        with torch.enable_grad():
            for _ in range(200):
                opt.zero_grad()
                loss = ((self.skill.vae.decode(z[None])[0, s:s + P] - centre) ** 2).sum()
                loss.backward()
                opt.step()
        return z.detach().double().numpy()

    def _boundary_points(self, o, rays, reach):
        zc = self._obstacle_code(o)
        dirs = self._ray_points(zc, rays)
        if self._decoded_distance(o, zc[None])[0] >= o.radius:
            raise NCDSError(f"obstacle {list(o.center)} with radius {o.radius} does not meet the skill's decoded "
                            "manifold: no latent point decodes inside it")
        t = self._bisect(lambda z: self._decoded_distance(o, z) - o.radius, zc, dirs, 0.0, reach)
        ok = np.isfinite(t)
        return zc, zc + t[ok, None] * dirs[ok]

    def boundary_error(self, k: int, rays: int = 16, reach: float = 3.0) -> np.ndarray:
        """Decoded radius ‖μ_P − o_k‖ / r_k where S_k = ρ, along latent rays from o_k's code."""
        o = self.obstacles[k]
        zc = self._obstacle_code(o)
        dirs = self._ray_points(zc, rays)

        def excess(z):
            with torch.no_grad():
                return self.config.rho - self.fields(torch.as_tensor(z, dtype=torch.float32))[:, 1 + k].numpy()
        t = self._bisect(lambda z: -excess(z), zc, dirs, 0.0, reach)
        ok = np.isfinite(t)
        out = np.full(len(dirs), np.nan)
        out[ok] = self._decoded_distance(o, zc + t[ok, None] * dirs[ok]) / o.radius
        return out

    # Speed and files.
    def compile(self, tolerance: float = 1e-3) -> "SafetyField":
        """Compile S and ∇S (decoder JVPs included) with torch.compile, once per number of
        obstacles (their positions are inputs: moving them never recompiles), and check the
        compiled ∇S against eager on the demonstrations (relative ``tolerance``)."""
        z = torch.as_tensor(self.skill.encode(np.concatenate([p[::40] for p in self.skill.dataset.positions])),
                            dtype=self.skill.dtype)
        params = self._parameters()
        with torch.no_grad():
            S0, g0 = self._distance_and_gradient(z, *params)
            try:
                fast = torch.compile(self._distance_and_gradient, dynamic=False)
                S1, g1 = (torch.cat(t) for t in zip(*[fast(row[None].contiguous(), *params) for row in z]))
            except Exception as exc:  # noqa: BLE001 - no compiler, or an unsupported op: say so
                raise NCDSError(f"torch.compile failed for the safety field ({type(exc).__name__}: {exc}); "
                                "run without compiling") from None
        scale = g0.norm(dim=-1).clamp_min(1e-6 * float(g0.norm(dim=-1).max()))
        err = float(((g1 - g0).norm(dim=-1) / scale).max())
        if not err <= tolerance:
            raise NCDSError(f"the compiled safety gradient differs from eager by {err:.2e} (tolerance "
                            f"{tolerance:g}); run without compiling")
        self._fast, self.compile_error = fast, err
        return self

    def to_dict(self) -> dict:
        return {"config": asdict(self.config), "alphas": self.alphas,
                "obstacles": [asdict(o) for o in self.obstacles],
                "position_start": self.metric.ambient.position_start}
