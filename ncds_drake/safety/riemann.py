"""Riemannian geometry of a latent skill's decoder: pullback metrics, volumes, geodesics.

The decoder is a stochastic map z ↦ μ(z) + diag(ε) σ(z). Its expected pullback metric
under an ambient metric M_X(x) is (paper eq. RiemMetricWithObstacle)

    M(z) = J_μ(z)ᵀ M_X J_μ(z) + J_σ(z)ᵀ M_X J_σ(z),      V(z) = √det M(z),

with M_X evaluated at the decoded mean x = μ(z). Obstacles enter through the ambient
metric only (eq. obstacle_metric): on the position entries

    M_P(x) = (1 + Σ_k w_k exp(−‖x_P − o_k‖² / 2 r_k²)) I,

and the identity elsewhere (orientation entries: M_R = I, eq. metric_ambient_full), so
moving an obstacle changes M(z) without retraining anything.

σ(z) here is the decoder standard deviation in ambient units, ``DecoderVariance``: a
radial-basis precision fitted after training on the encoded demonstrations, as in
Arvanitidis, Hansen & Hauberg (2018), "Latent space oddity: on the curvature of deep
generative models" (ICLR). On the data σ ≈ σ_d, the demonstrations' own reconstruction
error; away from them σ grows without bound, so J_σ, and with it V(z), grows off the
data: that is what marks the region outside the demonstrations as unsafe. (The VAE's own
softplus-MLP variance net does not grow off the data: probed on the bundled pose skill,
its σ wanders up and down without a trend from the demos out to 5 box half-widths.)

Geodesics minimise the discretised curve energy E = Σ_i Δz_iᵀ M(z̄_i) Δz_i · N over the
interior points of a polyline with fixed ends (no maintained library does this for a
torch metric; ``geodesic`` is our own, tested on a metric whose geodesics are known).
"""

import math
from dataclasses import dataclass

import numpy as np
import torch
from torch import nn

from ncds_drake.errors import NCDSError
from ncds_drake.validate import positive


@dataclass(frozen=True)
class GaussianObstacle:
    """An obstacle of the ambient metric: centre o (position units), radius r > 0, weight w > 0."""

    center: tuple
    radius: float
    weight: float = 10.0

    def __post_init__(self):
        try:
            c = np.array(self.center, dtype=np.float64).reshape(-1)
        except (TypeError, ValueError):
            raise NCDSError(f"obstacle centre must be a numeric vector, got {self.center!r}") from None
        if c.size < 1 or not np.all(np.isfinite(c)):
            raise NCDSError(f"obstacle centre must be a finite vector, got {self.center!r}")
        for name in ("radius", "weight"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float, np.floating)) and np.isfinite(v) and v > 0):
                raise NCDSError(f"obstacle {name} must be a finite number > 0, got {v!r}")
        object.__setattr__(self, "center", tuple(float(x) for x in c))
        object.__setattr__(self, "radius", float(self.radius))
        object.__setattr__(self, "weight", float(self.weight))

    def moved(self, center) -> "GaussianObstacle":
        """The same obstacle at another centre."""
        return GaussianObstacle(tuple(np.asarray(center, dtype=np.float64).reshape(-1)), self.radius, self.weight)

    def distance(self, x_position: np.ndarray) -> np.ndarray:
        """‖x_P − o‖ − r: the signed distance to the obstacle's surface (position units)."""
        return np.linalg.norm(np.asarray(x_position)[..., :len(self.center)] - np.asarray(self.center), axis=-1) \
            - self.radius


class AmbientMetric:
    """M_X(x) = diag(m(x)): the obstacle factor on the position entries, 1 elsewhere."""

    def __init__(self, dim: int, obstacles=(), position_start: int = 0):
        self.dim = int(dim)
        self.position_start = int(position_start)
        self.obstacles = tuple(obstacles)
        for o in self.obstacles:
            if not isinstance(o, GaussianObstacle):
                raise NCDSError(f"obstacles must be GaussianObstacle(center, radius, weight), got {type(o).__name__}")
        sizes = {len(o.center) for o in self.obstacles}
        if len(sizes) > 1:
            raise NCDSError(f"all obstacles need centres of one size, got sizes {sorted(sizes)}")
        self.position_dim = sizes.pop() if sizes else 0
        if self.position_start + self.position_dim > self.dim:
            raise NCDSError(f"an obstacle centre of size {self.position_dim} at entry {self.position_start} does not "
                            f"fit a {self.dim}-D state")
        self._tensors = (torch.tensor([o.center for o in self.obstacles], dtype=torch.float64),
                         torch.tensor([o.radius for o in self.obstacles], dtype=torch.float64),
                         torch.tensor([o.weight for o in self.obstacles], dtype=torch.float64))

    def with_obstacles(self, obstacles) -> "AmbientMetric":
        return AmbientMetric(self.dim, obstacles, self.position_start)

    def factor(self, x: torch.Tensor) -> torch.Tensor:
        """1 + Σ_k w_k exp(−‖x_P − o_k‖²/2r_k²) for a batch (B, D) → (B,)."""
        if not self.obstacles:
            return torch.ones(x.shape[:-1], dtype=x.dtype)
        p = x[..., self.position_start:self.position_start + self.position_dim]
        centres, radii, weights = (t.to(x.dtype) for t in self._tensors)
        sq = ((p[..., None, :] - centres) ** 2).sum(-1)
        return 1.0 + (weights * torch.exp(-sq / (2 * radii ** 2))).sum(-1)

    def diagonal(self, x: torch.Tensor) -> torch.Tensor:
        """m(x) (B, D): the diagonal of M_X(x)."""
        m = torch.ones(x.shape, dtype=x.dtype)
        if not self.obstacles:
            return m
        s, P = self.position_start, self.position_dim
        c = self.factor(x)[..., None].expand(*x.shape[:-1], P)
        return torch.cat([m[..., :s], c, m[..., s + P:]], dim=-1)


class DecoderVariance(nn.Module):
    """σ(z) (ambient units) with σ(z)² = σ_d² (1 + κ / β̃(z)), β̃(z) = Σ_k exp(−‖z − c_k‖²/h²).

    β̃ is a radial-basis precision on centres c_k drawn from the encoded demonstrations
    (Arvanitidis et al. 2018): near the data β̃ ≳ 1 and σ ≈ σ_d, the per-entry RMS
    reconstruction error of the demonstrations; at latent distance δ from every centre
    σ grows like √κ σ_d e^{δ²/2h²}. Evaluated in log space (logsumexp), so it is finite
    and smooth everywhere.
    """

    def __init__(self, centres, bandwidth: float, sigma_data, kappa: float = 1e-2):
        super().__init__()
        self.register_buffer("centres", torch.as_tensor(np.asarray(centres), dtype=torch.float32))
        self.register_buffer("log_sigma_data", torch.log(torch.as_tensor(np.asarray(sigma_data), dtype=torch.float32)))
        self.bandwidth = positive(bandwidth, "variance bandwidth h")
        self.kappa = positive(kappa, "variance kappa")

    def _log_ratio_and_weights(self, z: torch.Tensor):
        sq = ((z[..., None, :] - self.centres.to(z.dtype)) ** 2).sum(-1) / self.bandwidth ** 2
        log_beta = torch.logsumexp(-sq, dim=-1, keepdim=True)
        return math.log(self.kappa) - log_beta, torch.softmax(-sq, dim=-1)

    def forward(self, z: torch.Tensor) -> torch.Tensor:
        """σ(z) (B, D)."""
        a, _ = self._log_ratio_and_weights(z)
        return torch.exp(self.log_sigma_data.to(z.dtype) + 0.5 * nn.functional.softplus(a))   # ½ log(1 + κ/β̃)

    def grad_log_sigma(self, z: torch.Tensor) -> torch.Tensor:
        """g(z) = ∇ log σ_i(z) (B, d), the same for every entry i, so J_σ = σ gᵀ (rank one):
        g = ½ sigmoid(log κ − log β̃) · (2/h²) Σ_k w_k (z − c_k), w = softmax(−‖z − c_k‖²/h²)."""
        a, w = self._log_ratio_and_weights(z)
        offset = z - (w[..., None] * self.centres.to(z.dtype)).sum(-2)
        return torch.sigmoid(a) * offset / self.bandwidth ** 2

    def to_dict(self) -> dict:
        return {"centres": self.centres.clone(), "bandwidth": self.bandwidth,
                "sigma_data": torch.exp(self.log_sigma_data), "kappa": self.kappa}

    @classmethod
    def from_dict(cls, d: dict) -> "DecoderVariance":
        return cls(d["centres"].numpy(), d["bandwidth"], d["sigma_data"].numpy(), d["kappa"])


def fit_decoder_variance(skill, centres: int = 64, bandwidth: float | None = None,
                         kappa: float = 1e-2) -> DecoderVariance:
    """Fit σ(z) to a latent skill's demonstrations (no network is retrained).

    Centres: ``centres`` demo codes, evenly spaced along the concatenated demonstrations.
    Bandwidth h: by default 0.15 × the diagonal of the codes' bounding box, so σ has
    grown e-fold (κ e^{δ²/h²} = e) about 2.3 h = a third of the box beyond the data.
    σ_d: the RMS of x − μ(m(x)) over the demos, per entry, floored at 1e-6.
    """
    centres = int(centres)
    if centres < 1:
        raise NCDSError(f"centres must be a positive integer, got {centres}")
    with torch.no_grad():
        x = np.concatenate(skill.dataset.positions)
        z = skill.encode(x)
        recon = skill.decode(z)
    sigma_data = np.maximum(np.sqrt(np.mean((x - recon) ** 2, axis=0)), 1e-6)
    idx = np.unique(np.linspace(0, len(z) - 1, min(centres, len(z))).round().astype(int))
    if bandwidth is None:
        bandwidth = 0.15 * float(np.linalg.norm(z.max(axis=0) - z.min(axis=0)))
    return DecoderVariance(z[idx], positive(bandwidth, "variance bandwidth h"), sigma_data, kappa)


class PullbackMetric:
    """M(z) and V(z) of a latent skill's decoder under an ``AmbientMetric`` (module docstring)."""

    def __init__(self, skill, variance: DecoderVariance, ambient: AmbientMetric):
        if variance is None:
            raise NCDSError("the pullback metric needs the decoder's variance network σ(z) for its J_σ term, and "
                            "this latent skill has none (skill files older than safety regions): add one with "
                            "`ncds-drake variance SKILL` (fits σ(z) to the demonstrations, retrains nothing)")
        if ambient.dim != skill.dim:
            raise NCDSError(f"the ambient metric is {ambient.dim}-D, the skill's state is {skill.dim}-D")
        self.skill, self.variance, self.ambient = skill, variance, ambient
        self.dim, self.latent_dim = skill.dim, skill.latent_dim

    def with_obstacles(self, obstacles) -> "PullbackMetric":
        return PullbackMetric(self.skill, self.variance, self.ambient.with_obstacles(obstacles))

    def mean_and_sigma(self, z: torch.Tensor) -> torch.Tensor:
        """[μ(z), σ(z)] (B, 2D) for latent points (B, d)."""
        return torch.cat([self.skill.vae.decode(z), self.variance(z)], dim=-1)

    def jacobian(self, z: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """([μ, σ] (B, 2D), [J_μ; J_σ] (B, 2D, d)): d forward-mode JVPs of the batch (rows
        are independent, so one tangent e_i serves every row)."""
        columns = []
        for i in range(z.shape[-1]):
            e = torch.zeros_like(z)
            e[:, i] = 1.0
            out, col = torch.func.jvp(self.mean_and_sigma, (z,), (e,))
            columns.append(col)
        return out, torch.stack(columns, dim=-1)

    def decoder_jacobian(self, z: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(μ(z) (B, D), J_μ(z) (B, D, d)): d forward-mode JVPs of the decoder."""
        columns = []
        for i in range(z.shape[-1]):
            e = torch.zeros_like(z)
            e[:, i] = 1.0
            out, col = torch.func.jvp(self.skill.vae.decode, (z,), (e,))
            columns.append(col)
        return out, torch.stack(columns, dim=-1)

    def metric(self, z: torch.Tensor) -> torch.Tensor:
        """M(z) (B, d, d) for a batch of latent points (B, d); differentiable."""
        out, J = self.jacobian(z)
        m = self.ambient.diagonal(out[:, :self.dim])
        w = torch.cat([m, m], dim=-1)
        return J.transpose(1, 2) @ (w[:, :, None] * J)

    def volume(self, z: torch.Tensor) -> torch.Tensor:
        """V(z) = √det M(z) (B,)."""
        return torch.sqrt(torch.linalg.det(self.metric(z).double()))

    def energy(self, path: torch.Tensor) -> torch.Tensor:
        """Discrete curve energy N Σ_i Δz_iᵀ M(z̄_i) Δz_i of a polyline (N+1, d) (midpoint rule)."""
        dz = path[1:] - path[:-1]
        M = self.metric(0.5 * (path[1:] + path[:-1]))
        return len(dz) * torch.einsum("ni,nij,nj->", dz, M, dz)

    def length(self, path: torch.Tensor) -> float:
        """Σ_i √(Δz_iᵀ M(z̄_i) Δz_i), the curve's Riemannian length."""
        dz = path[1:] - path[:-1]
        with torch.no_grad():
            M = self.metric(0.5 * (path[1:] + path[:-1]))
        return float(torch.sqrt(torch.einsum("ni,nij,nj->n", dz, M, dz)).sum())


def geodesic(energy, z0, z1, points: int = 24, iterations: int = 300, lr: float = 0.01,
             initial=None) -> np.ndarray:
    """The discretised geodesic from z0 to z1: minimise ``energy(path)`` over the interior
    points of a polyline (``points`` + 1 nodes, ends fixed), starting from the straight line
    (or ``initial``), with Adam (step ``lr`` × ‖z1 − z0‖). Returns the path (points + 1, d)."""
    z0, z1 = (torch.as_tensor(np.asarray(v, dtype=np.float64), dtype=torch.float32) for v in (z0, z1))
    if points < 2:
        raise NCDSError(f"a geodesic needs at least 2 segments, got points={points}")
    s = torch.linspace(0, 1, points + 1, dtype=torch.float32)[:, None]
    path = (1 - s) * z0 + s * z1 if initial is None else torch.as_tensor(initial, dtype=torch.float32).clone()
    inner = path[1:-1].clone().requires_grad_(True)
    opt = torch.optim.Adam([inner], lr=lr * float((z1 - z0).norm()))
    with torch.enable_grad():
        for _ in range(int(iterations)):
            opt.zero_grad()
            e = energy(torch.cat([z0[None], inner, z1[None]]))
            if not torch.isfinite(e):
                raise NCDSError("the curve energy became non-finite while computing a geodesic")
            e.backward()
            opt.step()
    return torch.cat([z0[None], inner.detach(), z1[None]]).double().numpy()
