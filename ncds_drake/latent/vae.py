"""The VAE of latent NCDS (paper Sec. Latent NCDS): an injective flow decoder and its
approximate inverse as the encoder.

Coordinates. A state x ∈ R^D (positions, and rotation vectors r ∈ B_π for orientation)
is first mapped, by a fixed bijection T, to flow coordinates x̃: Euclidean entries are
normalised, (x − c)/s per coordinate, and each orientation triple r becomes
h⁻¹(r)/s with h⁻¹(r) = atanh(b⁻¹(r/π)), so that the decoder's orientation head
r = π b(tanh(·)) keeps every decoded rotation in the first cover (paper Sec. NCDS on Lie
groups). The scales s make every entry's data range fill about [−SPAN, SPAN]. Then

    decoder mean  μ(z)  = T⁻¹(ι(Pad z))             (eq. inj),
    encoder mean  m(x)  = Unpad(ι⁻¹(T x))            (eq. encoding_process),

and the whole chart Φ = T⁻¹ ∘ ι is a diffeomorphism of R^D onto its image, u = [z, z_e] ↔ x.
The variances are small networks: σ_q(x) for q(z|x) and σ(z) for p(x̃|z), both in flow
coordinates. Training maximises the ELBO (eq. ELBO); the prior is N(0, I).
"""

import math
from dataclasses import asdict, dataclass, field

import numpy as np
import torch
from torch import nn

from ncds_drake.errors import NCDSError
from ncds_drake.fields.contraction import mlp
from ncds_drake.latent.flows import InjectiveFlow

STD_FLOOR = 1e-4   # smallest standard deviation of either variance network (flow units)
# T maps the data's range of each Euclidean entry onto [−SPAN, SPAN]: about half of the
# splines' (−10, 10) interval, so that the 10 bins have room to bend inside the data.
SPAN = 5.0


@dataclass
class VAEConfig:
    """Architecture of the latent model's VAE (saved inside the skill file)."""

    dim: int                         # D, the ambient dimension
    latent_dim: int                  # d < D
    couplings: int = 3               # paper: 3 coupling layers
    bins: int = 10                   # paper: 10 bins on (−bound, bound)
    bound: float = 10.0
    width: int = 30                  # paper: residual conditioners, 2 blocks of 30 tanh units
    blocks: int = 2
    variance_hidden: tuple[int, ...] = (64, 64)
    kl_weight: float = 1.0           # weight of the KL term (1: the ELBO; < 1: a β-VAE)
    orientation: tuple[int, ...] = ()   # start index of each rotation-vector triple in x
    center: list[float] = field(default_factory=list)   # T's normalisation (Euclidean entries)
    scale: list[float] = field(default_factory=list)

    def __post_init__(self):
        self.variance_hidden = tuple(int(h) for h in self.variance_hidden)
        self.orientation = tuple(int(i) for i in self.orientation)
        if self.dim < 2:
            raise NCDSError(f"a latent model needs an ambient dimension D >= 2, got {self.dim}")
        if not 1 <= self.latent_dim < self.dim:
            raise NCDSError(f"the latent dimension must satisfy 1 <= d < D = {self.dim}, got d = {self.latent_dim}")
        for name in ("couplings", "bins", "width", "blocks"):
            if int(getattr(self, name)) < 1:
                raise NCDSError(f"{name} must be a positive integer, got {getattr(self, name)!r}")
        if not self.kl_weight >= 0:
            raise NCDSError(f"kl_weight must be >= 0, got {self.kl_weight}")
        if not self.bound > 0:
            raise NCDSError(f"bound must be > 0, got {self.bound}")
        used = set()
        for i in self.orientation:
            block = set(range(i, i + 3))
            if i < 0 or i + 3 > self.dim or block & used:
                raise NCDSError(f"orientation triples must be disjoint and inside 0..{self.dim - 1}; "
                                f"got start indices {self.orientation}")
            used |= block
        for name in ("center", "scale"):
            value = list(getattr(self, name)) or ([0.0] * self.dim if name == "center" else [1.0] * self.dim)
            if len(value) != self.dim:
                raise NCDSError(f"{name} must have D = {self.dim} entries, got {len(value)}")
            setattr(self, name, [float(v) for v in value])
        if min(self.scale) <= 0:
            raise NCDSError(f"scale entries must be > 0, got {self.scale}")

    def to_dict(self) -> dict:
        return asdict(self)

    @property
    def euclidean(self) -> list[int]:
        rot = {j for i in self.orientation for j in range(i, i + 3)}
        return [j for j in range(self.dim) if j not in rot]


def fit_normalisation(x: np.ndarray, orientation: tuple[int, ...]) -> tuple[list[float], list[float]]:
    """T's centre and scale per entry: Euclidean entries map their range onto [−SPAN, SPAN];
    orientation entries are first mapped by the head's inverse h⁻¹ (atanh ∘ b⁻¹ of r/π),
    then scaled (centre 0) so that their range, too, fills about [−SPAN, SPAN]."""
    x = np.array(x, dtype=np.float64)
    if orientation:
        from ncds_drake.latent.lie import orientation_head_inverse
        for i in orientation:
            x[:, i:i + 3] = orientation_head_inverse(torch.as_tensor(x[:, i:i + 3])).numpy()
    lo, hi = x.min(axis=0), x.max(axis=0)
    center, scale = (lo + hi) / 2, np.maximum((hi - lo) / (2 * SPAN), 1e-6)
    for i in orientation:
        center[i:i + 3] = 0.0
        scale[i:i + 3] = np.maximum(np.abs(x[:, i:i + 3]).max(axis=0) / SPAN, 1e-6)
    return center.tolist(), scale.tolist()


def check_first_cover(x: np.ndarray, orientation: tuple[int, ...]) -> None:
    """Every rotation vector of the data must lie in the first cover, ‖r‖ < π."""
    for i in orientation:
        norms = np.linalg.norm(x[:, i:i + 3], axis=1)
        if np.any(norms >= np.pi):
            raise NCDSError(f"rotation vectors at entries {i}..{i + 2} must satisfy ‖r‖ < π (the first cover); "
                            f"the largest is {norms.max():.6f}")


class LatentVAE(nn.Module):
    """q(z|x) = N(m(x), σ_q(x)²), p(x̃|z) = N(ι(Pad z), σ(z)²), prior N(0, I)."""

    def __init__(self, config: VAEConfig):
        super().__init__()
        self.config = config
        D, d = config.dim, config.latent_dim
        self.flow = InjectiveFlow(d, D, config.couplings, config.bins, config.bound, config.width, config.blocks)
        self.encoder_std = mlp(D, config.variance_hidden, d, "tanh")
        self.decoder_std = mlp(d, config.variance_hidden, D, "tanh")
        self.register_buffer("center", torch.tensor(config.center))
        self.register_buffer("scale", torch.tensor(config.scale))
        self._euclidean = config.euclidean

    @property
    def latent_dim(self) -> int:
        return self.config.latent_dim

    # The fixed bijection T and its inverse.
    def to_flow(self, x: torch.Tensor) -> torch.Tensor:
        """x̃ = T(x): (x − c)/s for Euclidean entries, h⁻¹(r)/s for each rotation vector r
        (h⁻¹ raises outside the first cover)."""
        if self.config.orientation:
            from ncds_drake.latent.lie import orientation_head_inverse
            parts = list(x.unbind(-1))
            for i in self.config.orientation:
                parts[i:i + 3] = orientation_head_inverse(x[..., i:i + 3]).unbind(-1)
            x = torch.stack(parts, dim=-1)
        return (x - self.center) / self.scale

    def from_flow(self, xt: torch.Tensor) -> torch.Tensor:
        """x = T⁻¹(x̃): each rotation vector through the head r = π b(tanh(s x̃)), inside the first cover."""
        x = xt * self.scale + self.center
        if not self.config.orientation:
            return x
        from ncds_drake.latent.lie import orientation_head
        parts = list(x.unbind(-1))
        for i in self.config.orientation:
            parts[i:i + 3] = orientation_head(x[..., i:i + 3]).unbind(-1)
        return torch.stack(parts, dim=-1)

    # The chart Φ = T⁻¹ ∘ ι and the VAE's means.
    def chart(self, u: torch.Tensor) -> torch.Tensor:
        """Φ(u) = T⁻¹(ι(u)); on u = Pad(z) this is the decoder mean μ(z)."""
        return self.from_flow(self.flow(u))

    def chart_inverse(self, x: torch.Tensor) -> torch.Tensor:
        """u = Φ⁻¹(x) = ι⁻¹(T x) = [z, z_e]."""
        return self.flow.inverse(self.to_flow(x))

    def encode(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(z, z_e): the encoder mean Unpad(ι⁻¹(T x)) and the discarded coordinates."""
        u = self.chart_inverse(x)
        return u[..., :self.latent_dim], u[..., self.latent_dim:]

    def decode(self, z: torch.Tensor) -> torch.Tensor:
        """μ(z) = T⁻¹(ι(Pad z)) (eq. inj)."""
        return self.chart(self.flow.pad(z))

    def decoder_sigma(self, z: torch.Tensor) -> torch.Tensor:
        """σ(z) of p(x̃|z), flow units, > 0 and differentiable (the pullback metric uses J_σ)."""
        return nn.functional.softplus(self.decoder_std(z)) + STD_FLOOR

    def encoder_sigma(self, xt: torch.Tensor) -> torch.Tensor:
        """σ_q of q(z|x), from the flow coordinates x̃ = T(x)."""
        return nn.functional.softplus(self.encoder_std(xt)) + STD_FLOOR

    def elbo(self, x: torch.Tensor, generator: torch.Generator | None = None) -> torch.Tensor:
        """Mean ELBO per sample: E_q[log p(x̃|z)] − KL(q(z|x) ‖ N(0, I)), one reparameterised draw."""
        xt = self.to_flow(x)
        u = self.flow.inverse(xt)
        mean, std = u[..., :self.latent_dim], self.encoder_sigma(xt)
        noise = torch.randn(mean.shape, generator=generator, dtype=mean.dtype, device=mean.device)
        z = mean + std * noise
        recon, sigma = self.flow(self.flow.pad(z)), self.decoder_sigma(z)
        log_lik = -0.5 * (((xt - recon) / sigma) ** 2 + 2 * torch.log(sigma) + math.log(2 * math.pi)).sum(-1)
        kl = 0.5 * (mean ** 2 + std ** 2 - 1 - 2 * torch.log(std)).sum(-1)
        return (log_lik - self.config.kl_weight * kl).mean()
