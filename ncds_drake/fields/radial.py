"""The radial term of the metric model's chart field (``FieldConfig.chart_radial``).

In the chart coordinates y = ψ(x), with e = y − ψ(x*) and r = ‖e‖,

    g(y) = −A e − β φ(r)/r · e,   φ(r) = ρ (1 − e^{−r/ρ}),   β, ρ > 0 learned.

The added term is −∇U(e) of the radial potential U(e) = β ∫₀^r φ(s) ds, convex because φ ≥ 0
and φ′ = e^{−r/ρ} > 0; its Jacobian

    −β [φ′(r) êêᵀ + φ(r)/r (I − êêᵀ)],   ê = e/r,

is symmetric negative semidefinite, so sym ∂g/∂y ≼ −(LLᵀ + μI) ≼ −μI still holds and the
certificate of ``contraction_metric`` is unchanged. Its speed β φ(r) is about β r near the
target and β ρ far from it: curves come in faster over the last stretch, closer to the
finite-time arrival of a demonstration than the exponential approach of −A e alone
(docs/benchmarks/accuracy.md measures what it buys).

Torch and numpy twins of the same arithmetic; r is computed as √(‖e‖² + TINY) so that the
value and its derivatives are finite at e = 0 (where φ(r)/r → 1).
"""

import math

import numpy as np
import torch

RHO = 0.1        # the start value of ρ (model units; training takes it to about 0.03 on LASA)
TINY = 1e-24     # r = √(‖e‖² + TINY)


def inverse_softplus(value: float) -> float:
    return math.log(math.expm1(value))


def gains(raw: torch.Tensor) -> torch.Tensor:
    """(β, ρ) = softplus of the two raw parameters, both > 0."""
    return torch.nn.functional.softplus(raw)


def radial_velocity(e: torch.Tensor, beta: torch.Tensor, rho: torch.Tensor) -> torch.Tensor:
    """−β φ(r)/r · e for e (B, D)."""
    r = torch.sqrt(e.pow(2).sum(-1, keepdim=True) + TINY)
    return beta * torch.expm1(-r / rho) * rho / r * e


def radial_jacobian(e: torch.Tensor, beta: torch.Tensor, rho: torch.Tensor) -> torch.Tensor:
    """−β [φ′ êêᵀ + φ/r (I − êêᵀ)] (B, D, D), the Jacobian of :func:`radial_velocity`."""
    r = torch.sqrt(e.pow(2).sum(-1, keepdim=True) + TINY)
    unit = e / r
    outer = unit.unsqueeze(-1) * unit.unsqueeze(-2)
    eye = torch.eye(e.shape[-1], dtype=e.dtype, device=e.device)
    slope = torch.exp(-r / rho).unsqueeze(-1)
    ratio = (-torch.expm1(-r / rho) * rho / r).unsqueeze(-1)
    return -beta * (slope * outer + ratio * (eye - outer))


def radial_velocity_np(e: np.ndarray, beta: float, rho: float) -> np.ndarray:
    """:func:`radial_velocity` in numpy."""
    r = np.sqrt((e * e).sum(-1, keepdims=True) + TINY)
    return beta * np.expm1(-r / rho) * rho / r * e
