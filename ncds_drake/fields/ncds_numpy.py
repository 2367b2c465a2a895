"""The NCDS field in numpy, for single queries (paper eq. integral).

    f(x) = ẋ0 + Σ_k w_k Ĵ([c(t_k), ϖ]) (x − x0),   c(t) = x0 + t (x − x0),
    Ĵ = −(J_θᵀJ_θ + diag ε) [+ A],

with the K Gauss–Legendre nodes of ``integrate.line_integral``: the same arithmetic as
``NCDS.forward`` with the quadrature integrator, for every Jacobian form, regulariser and
anchor, without torch's per-operation overhead, which is most of a single query's cost (a
conditional vision skill: 0.41 ms in torch, 0.17 ms here in float32; benchmarks/bench_twin.py). The weights are read
when the twin is made, in the dtype asked for: float32, the dtype they were trained in,
runs numpy's tanh and matmuls twice as fast as float64 on this machine's CPUs.
"""

from typing import Callable

import numpy as np
import torch
from torch import nn

from ncds_drake.fields.integrate import gauss_legendre_np
from ncds_drake.fields.regularisation import ConstantEpsilon, StateDependentEpsilon, StateIndependentEpsilon

ACTIVATIONS = {nn.Tanh: np.tanh, nn.Sigmoid: lambda u: 0.5 * (1.0 + np.tanh(0.5 * u)),
               nn.ReLU: lambda u: np.maximum(u, 0.0), nn.Softplus: lambda u: np.logaddexp(0.0, u)}
# Softplus as torch's default (β = 1): torch returns u above 20, where log(1 + eᵘ) − u < 3e-9.


def as_array(value: torch.Tensor, dtype) -> np.ndarray:
    return value.detach().cpu().double().numpy().astype(dtype)


def numpy_mlp(net: nn.Sequential, dtype=np.float64) -> Callable[[np.ndarray], np.ndarray] | None:
    """The ``contraction.mlp`` ``net`` as a numpy function of (N, in) arrays of ``dtype``,
    or None for a layer it does not know."""
    steps = []
    for layer in net:
        if isinstance(layer, nn.Linear):
            steps.append((as_array(layer.weight, dtype).T.copy(), as_array(layer.bias, dtype)))
        elif type(layer) in ACTIVATIONS and getattr(layer, "beta", 1.0) == 1.0:
            steps.append(ACTIVATIONS[type(layer)])
        else:
            return None

    def apply(u: np.ndarray) -> np.ndarray:
        for step in steps:
            u = u @ step[0] + step[1] if isinstance(step, tuple) else step(u)
        return u
    return apply


def numpy_ncds(field, dtype=None) -> Callable | None:
    """``f(x, condition=None, equilibrium=None)`` for (B, D) arrays (condition ϖ (C,) or
    (B, C), equilibrium x*(ϖ) (D,) or (B, D)), computed in ``dtype`` (default: the field's
    own, float64 for a float64 model, else float32) and returned in float64, equal to
    ``field(x, condition=…, target=…)`` in that precision; None where the field integrates
    with torchdiffeq (not quadrature) or has a layer this does not know."""
    c = field.config
    if c.integrator != "quadrature":
        return None
    if dtype is None:
        dtype = np.float64 if field.target.dtype == torch.float64 else np.float32
    D = c.dim
    jac = numpy_mlp(field.jacobian_net.net, dtype)
    skew = None if field.skew_net is None else numpy_mlp(field.skew_net.net, dtype)
    reg = field.regulariser
    if isinstance(reg, StateDependentEpsilon):
        eps_net, floor = numpy_mlp(reg.net, dtype), dtype(reg.floor)
        epsilon = None if eps_net is None else (lambda p: eps_net(p) ** 2 + floor)
    elif isinstance(reg, (ConstantEpsilon, StateIndependentEpsilon)):
        with torch.no_grad():
            value = as_array(reg(None), dtype)
        epsilon = lambda p: value  # noqa: E731
    else:
        return None
    if jac is None or epsilon is None or (field.skew_net is not None and skew is None):
        return None
    t, w = (a.astype(dtype) for a in gauss_legendre_np(int(c.nodes)))
    target, x0_trained, xdot0 = (as_array(v, dtype) for v in (field.target, field.x0, field.xdot0))
    rows, cols = np.triu_indices(D, 1)
    unconstrained, pinned = c.jacobian == "unconstrained", c.anchor == "pinned"

    def jacobian_times(points: np.ndarray, v: np.ndarray) -> np.ndarray:
        """Ĵ(points) v row by row, (N, D), without forming JᵀJ."""
        J = jac(points).reshape(-1, D, D)
        Jv = J @ v[:, :, None]
        if unconstrained:
            return Jv[..., 0]
        out = -((J.transpose(0, 2, 1) @ Jv)[..., 0] + epsilon(points) * v)
        if skew is not None:
            A = np.zeros((len(points), D, D), dtype)
            A[:, rows, cols] = skew(points)
            out = out + ((A - A.transpose(0, 2, 1)) @ v[:, :, None])[..., 0]
        return out

    def integral(x0: np.ndarray, x: np.ndarray, condition) -> np.ndarray:
        dx = x - x0
        B = len(x)
        points = (x0 + t[:, None, None] * dx[None]).reshape(-1, D)
        if condition is not None:
            points = np.concatenate([points, np.tile(np.broadcast_to(condition, (B, c.condition_dim)), (len(t), 1))],
                                    axis=1)
        values = jacobian_times(points, np.tile(dx, (len(t), 1))).reshape(len(t), B, D)
        return np.tensordot(w, values, 1)

    def f(x: np.ndarray, condition=None, equilibrium: np.ndarray | None = None) -> np.ndarray:
        x = np.asarray(x, dtype=dtype)
        x_star = np.broadcast_to(target if equilibrium is None else np.asarray(equilibrium, dtype), x.shape)
        condition = None if condition is None else np.asarray(condition, dtype)
        x0 = x_star if c.anchor == "target" else x_star + (x0_trained - target)
        if pinned:
            cond = None if condition is None else np.concatenate([np.broadcast_to(condition, (len(x), c.condition_dim))] * 2)
            both = integral(np.concatenate([x0, x0]), np.concatenate([x, x_star]), cond)
            return (both[:len(x)] - both[len(x):]).astype(np.float64)
        return (xdot0 + integral(x0, x, condition)).astype(np.float64)
    return f
