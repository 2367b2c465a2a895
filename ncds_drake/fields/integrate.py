"""Numerical integration: the NCDS line integral (eq. integral) and rollouts of a field.

Two entry points, in the spirit of torchdiffeq's ``odeint``:
- :func:`line_integral` computes ∫₀¹ Ĵ(x0 + t(x−x0)) (x−x0) dt, by Gauss–Legendre
  quadrature (all K nodes in one batched call) or by torchdiffeq ``odeint``;
- :func:`rollout` integrates ẋ = f(x) from a batch of starts with a fixed step.
"""

from functools import lru_cache
from typing import Callable

import numpy as np
import torch
from torchdiffeq import odeint

from ncds_drake.errors import NCDSError

# Ĵ(points) v for batches of points and vectors, both (N, D).
JacobianApply = Callable[[torch.Tensor, torch.Tensor], torch.Tensor]
Field = Callable[[torch.Tensor], torch.Tensor]

FIXED_STEP = ("euler", "midpoint", "rk4")
ODEINT_METHODS = ("dopri5", "dopri8", "bosh3", "fehlberg2", "adaptive_heun",
                  "euler", "midpoint", "rk4", "explicit_adams", "implicit_adams")


@lru_cache(maxsize=32)
def gauss_legendre_np(nodes: int) -> tuple[np.ndarray, np.ndarray]:
    """Gauss–Legendre nodes and weights on [0, 1] in float64 numpy (cached: do not modify)."""
    t, w = np.polynomial.legendre.leggauss(nodes)
    return (t + 1.0) / 2.0, w / 2.0


def gauss_legendre(nodes: int, dtype=torch.float32, device="cpu") -> tuple[torch.Tensor, torch.Tensor]:
    """Gauss–Legendre nodes and weights on [0, 1]; exact for polynomials of degree 2K−1."""
    t, w = gauss_legendre_np(int(nodes))
    return (torch.as_tensor(t, dtype=dtype, device=device),
            torch.as_tensor(w, dtype=dtype, device=device))


def line_integral(jac_apply: JacobianApply, x0: torch.Tensor, x: torch.Tensor, nodes: int = 16,
                  method: str = "quadrature", rtol: float = 1e-7, atol: float = 1e-9) -> torch.Tensor:
    """∫₀¹ Ĵ(c(t)) ċ dt with c(t) = x0 + t(x − x0), ċ = x − x0 (paper eq. integral).

    x0: (D,) or (B, D); x: (B, D). ``method="quadrature"`` evaluates the K nodes of all B
    states in one call of ``jac_apply`` with K·B rows; any torchdiffeq method name (e.g.
    ``"dopri5"``, ``"rk4"``) solves dy/dt = Ĵ(c(t)) ċ, y(0) = 0, to t = 1 instead.
    """
    dx = x - x0
    if method == "quadrature":
        t, w = gauss_legendre(nodes, x.dtype, x.device)
        B, D = x.shape
        points = (x0 + t.view(-1, 1, 1) * dx.unsqueeze(0)).reshape(-1, D)
        values = jac_apply(points, dx.repeat(len(t), 1)).reshape(len(t), B, D)
        return torch.einsum("k,kbd->bd", w, values)
    if method not in ODEINT_METHODS:
        raise NCDSError(f"unknown integrator {method!r}; expected 'quadrature' or one of {ODEINT_METHODS}")
    options = {"step_size": 1.0 / nodes} if method in FIXED_STEP else None
    span = torch.tensor([0.0, 1.0], dtype=x.dtype, device=x.device)
    path = odeint(lambda s, _y: jac_apply(x0 + s * dx, dx), torch.zeros_like(x), span,
                  method=method, rtol=rtol, atol=atol, options=options)
    return path[-1]


def _step(field: Field, x: torch.Tensor, dt, method: str) -> torch.Tensor:
    if method == "euler":
        return x + dt * field(x)
    if method == "midpoint":
        return x + dt * field(x + 0.5 * dt * field(x))
    k1 = field(x)
    k2 = field(x + 0.5 * dt * k1)
    k3 = field(x + 0.5 * dt * k2)
    k4 = field(x + dt * k3)
    return x + dt / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)


def rollout(field: Field, x0: torch.Tensor, steps: int, dt, method: str = "rk4") -> torch.Tensor:
    """Integral curves of ẋ = f(x) from the batch ``x0`` (B, D): returns (B, steps + 1, D).

    ``euler``/``midpoint``/``rk4`` take fixed steps here (``dt`` a float, or a (B, 1)
    tensor giving each curve its own step); any other torchdiffeq method (``dopri5``, …)
    is solved by ``odeint`` and sampled at the same times.
    """
    if method in FIXED_STEP:
        out = [x0]
        x = x0
        for _ in range(steps):
            x = _step(field, x, dt, method)
            out.append(x)
        return torch.stack(out, dim=1)
    if method not in ODEINT_METHODS:
        raise NCDSError(f"unknown rollout method {method!r}; expected one of {ODEINT_METHODS}")
    times = torch.arange(steps + 1, dtype=x0.dtype, device=x0.device) * dt
    return odeint(lambda _t, x: field(x), x0, times, method=method).transpose(0, 1)
