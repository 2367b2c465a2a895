"""The target sheet: the decoder's manifold bent to pass through the target.

The chart dynamics of a latent skill (``skills.latent``) attract every state to a sheet
z_e = e(z) of the chart u = [z, z_e] = Φ⁻¹(x). With e ≡ 0 that sheet is the decoder's
manifold {μ(z)} (paper eq. inj), and its equilibrium μ(z*) misses the target x* by the VAE's
reconstruction error at x* (6.6 mm and 1.4° for the bundled pose skill). Here

    e(z) = g(z) e*,   g(z) = exp(−‖z − z*‖² / 2h²),   [z*, e*] = Φ⁻¹(x*),

so the sheet passes through the target, Φ(z*, e(z*)) = x*, and it is the decoder's manifold
wherever ‖z − z*‖ ≫ h. With w = z_e − e(z) the chart dynamics are

    ż = s(‖w‖) f(z),   ẇ = −k w,   that is   ż_e = ∂e/∂z ż − k w,   ∂e/∂z ż = −g (z − z*)·ż e* / h².

Why the certificate survives: (z, z_e) ↦ (z, w) is a diffeomorphism of R^D (its Jacobian is
unit lower triangular), and in (z, w) the dynamics are the paper's transition exactly, so the
contraction of the chart dynamics, and of the decoded field in the pulled-back metric, hold
as before; the equilibrium is u* = [z*, e*], which decodes to x* exactly.
"""

import copy
import math

import numpy as np
import torch

from ncds_drake.errors import NCDSError

WIDTH_SHARE = 0.1   # h as a share of the diagonal of the encoded demonstrations' box


class TargetSheet:
    """e(z) = g(z) e* (module docstring): ``z_star`` (d,), ``e_star`` (D − d,), width h > 0."""

    def __init__(self, z_star, e_star, width: float):
        self.z_star = np.asarray(z_star, dtype=np.float64).reshape(-1)
        self.e_star = np.asarray(e_star, dtype=np.float64).reshape(-1)
        self.width = float(width)
        if not (np.isfinite(self.z_star).all() and np.isfinite(self.e_star).all()):
            raise NCDSError("the target sheet's z* and e* must be finite")
        if not (math.isfinite(self.width) and self.width > 0):
            raise NCDSError(f"the target sheet's width h must be a finite number > 0, got {width!r}")

    @classmethod
    def through_target(cls, vae, target: np.ndarray, codes: np.ndarray) -> "TargetSheet":
        """The sheet through ``target`` (D,) for ``vae`` (u* in float64); h = WIDTH_SHARE × the diagonal of the
        box of the demonstrations' latent ``codes`` (N, d)."""
        with torch.no_grad():
            u = copy.deepcopy(vae).double().chart_inverse(torch.as_tensor(np.asarray(target, dtype=np.float64)[None]))
        u = u[0].numpy()
        d = vae.latent_dim
        diagonal = float(np.linalg.norm(codes.max(axis=0) - codes.min(axis=0)))
        return cls(u[:d], u[d:], WIDTH_SHARE * max(diagonal, 1e-6))

    # torch (differentiable; the eager skill, the audit and the exported graph)
    def _weight(self, z: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        delta = z - torch.as_tensor(self.z_star, dtype=z.dtype)
        return torch.exp(-(delta * delta).sum(-1, keepdim=True) / (2 * self.width ** 2)), delta

    def offset(self, z: torch.Tensor) -> torch.Tensor:
        """e(z) (B, D − d)."""
        return self._weight(z)[0] * torch.as_tensor(self.e_star, dtype=z.dtype)

    def rate(self, z: torch.Tensor, z_dot: torch.Tensor) -> torch.Tensor:
        """∂e/∂z ż (B, D − d)."""
        g, delta = self._weight(z)
        return -(g * (delta * z_dot).sum(-1, keepdim=True) / self.width ** 2) * torch.as_tensor(self.e_star,
                                                                                                 dtype=z.dtype)

    def jacobian(self, z: torch.Tensor) -> torch.Tensor:
        """∂e/∂z (B, D − d, d) = −e* g (z − z*)ᵀ / h²."""
        g, delta = self._weight(z)
        e_star = torch.as_tensor(self.e_star, dtype=z.dtype)
        return -(g[:, :, None] * e_star[None, :, None] * delta[:, None, :]) / self.width ** 2

    # numpy float64 (the fast query)
    def _weight_np(self, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        delta = z - self.z_star
        return np.exp(-(delta * delta).sum(-1, keepdims=True) / (2 * self.width ** 2)), delta

    def offset_np(self, z: np.ndarray) -> np.ndarray:
        return self._weight_np(z)[0] * self.e_star

    def rate_np(self, z: np.ndarray, z_dot: np.ndarray) -> np.ndarray:
        g, delta = self._weight_np(z)
        return -(g * (delta * z_dot).sum(-1, keepdims=True) / self.width ** 2) * self.e_star

    # files
    def to_dict(self) -> dict:
        return {"z_star": self.z_star.tolist(), "e_star": self.e_star.tolist(), "width": self.width}

    @classmethod
    def from_dict(cls, d, dim: int, latent_dim: int) -> "TargetSheet":
        """Read back ``to_dict``; wrong keys or lengths are an NCDSError naming what was expected."""
        if not isinstance(d, dict) or set(d) != {"z_star", "e_star", "width"}:
            raise NCDSError("transition/sheet: expected a dict with keys z_star, e_star, width")
        try:
            z_star = np.asarray(d["z_star"], dtype=np.float64)
            e_star = np.asarray(d["e_star"], dtype=np.float64)
            width = float(d["width"])
        except (TypeError, ValueError) as err:
            raise NCDSError(f"transition/sheet: numbers expected ({err})") from None
        if z_star.shape != (latent_dim,) or e_star.shape != (dim - latent_dim,):
            raise NCDSError(f"transition/sheet: z_star needs {latent_dim} entries and e_star {dim - latent_dim}, "
                            f"got shapes {z_star.shape} and {e_star.shape}")
        return cls(z_star, e_star, width)


def gated_chart_velocity(u: torch.Tensor, z_dot: torch.Tensor, latent_dim: int, rate: float, tolerance: float,
                         sheet: TargetSheet | None) -> torch.Tensor:
    """u̇ = [s(‖w‖) ż, ∂e/∂z s ż − k w], w = z_e − e(z) (module docstring; e ≡ 0 without a
    sheet), for chart coordinates u (B, D) and the latent velocity ż (B, d); s is the gate
    of ``skills.latent``: 1 for ‖w‖ ≤ r₀ = ``tolerance``, then exp(−((‖w‖ − r₀)/r₀)²)."""
    z, w = u[:, :latent_dim], u[:, latent_dim:]
    if sheet is not None:
        w = w - sheet.offset(z)
    r = w.norm(dim=-1, keepdim=True)
    gate = torch.where(r <= tolerance, torch.ones_like(r), torch.exp(-((r - tolerance) / tolerance) ** 2))
    z_dot = gate * z_dot
    w_dot = -rate * w
    return torch.cat([z_dot, w_dot if sheet is None else w_dot + sheet.rate(z, z_dot)], dim=-1)


def gated_chart_velocity_np(u: np.ndarray, z_dot: np.ndarray, latent_dim: int, rate: float, tolerance: float,
                            sheet: TargetSheet | None) -> np.ndarray:
    """``gated_chart_velocity`` in float64 numpy."""
    z, w = u[:, :latent_dim], u[:, latent_dim:]
    if sheet is not None:
        w = w - sheet.offset_np(z)
    r = np.sqrt((w * w).sum(-1, keepdims=True))
    gate = np.where(r <= tolerance, 1.0, np.exp(-((r - tolerance) / tolerance) ** 2))
    z_dot = gate * z_dot
    w_dot = -rate * w
    return np.concatenate([z_dot, w_dot if sheet is None else w_dot + sheet.rate_np(z, z_dot)], -1)
