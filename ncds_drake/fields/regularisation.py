"""Regularisation of ε in Ĵ = −(J_θᵀJ_θ + diag ε) (paper Sec. Regularization).

- ``constant``: ε fixed (vanilla NCDS, eq. Jacobian_simple);
- ``state-independent``: a learned vector, εᵢ = ε̂ᵢ² + floor (paper: 1e-10), with the spread
  loss L_ε = −β Σₙ |ε₁ − εₙ|² (eq. Jacobian_epsilon_vector, eq. loss_function);
- ``state-dependent``: ε = g_δ(x)² + floor from a network, same loss averaged over the batch;
- ``eigenvalue``: ε fixed, and the spread loss on the eigenvalues of Ĵ at the batch points,
  −β Σₙ |λ₁ − λₙ|² with λ₁ the largest (eq. loss_function_eigen_decomposition), through
  ``eigvalsh`` (about D³ work per point, back-propagated).

On its own the spread loss is unbounded below (ε can grow without end). We cap it: each
pair term is min(|·|², c²) with c = ``spread_cap``, so L_ε ≥ −β (D−1) c² and a spread
beyond c earns nothing more.

Two details decide whether the loss does anything. Its gradient vanishes where all εᵢ are
equal, so a learned ε started at the constant value never spreads (we measured: it sinks to
the floor in every direction); we start it spread, ε₁ = ε up to ε_D = ε + c/2. And the pair
terms push ε₁ *down* as the others go up, until it sits on the floor and the designed rate
−min ε is about zero; ``epsilon_floor`` (default: the paper's 1e-10) bounds it below, e.g.
at the constant ε.
"""

import torch
from torch import nn

from ncds_drake.fields.contraction import mlp

REGULARISERS = ("constant", "state-independent", "state-dependent", "eigenvalue")
PAPER_FLOOR = 1e-10


def spread_start(dim: int, epsilon: float, cap: float) -> torch.Tensor:
    """Start values εᵢ = ε + (c/2)·i/(D−1): ε₁ = ε and the rest spread up to half the cap c,
    so the spread loss has a gradient that the velocity loss does not immediately undo."""
    return epsilon + 0.5 * cap * torch.linspace(0, 1, dim) if dim > 1 else torch.full((1,), float(epsilon))


def capped_spread_loss(values: torch.Tensor, beta: float, cap: float) -> torch.Tensor:
    """−β Σₙ min(|v₁ − vₙ|², cap²), averaged over leading batch dimensions; values (..., D)."""
    gaps = (values[..., :1] - values[..., 1:]).pow(2).clamp(max=cap * cap)
    return -beta * gaps.sum(-1).mean()


class ConstantEpsilon(nn.Module):
    """ε fixed; no loss."""

    def __init__(self, dim: int, epsilon: float):
        super().__init__()
        self.register_buffer("epsilon", torch.full((dim,), float(epsilon)))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.epsilon

    def loss(self, x: torch.Tensor, jacobian_hat) -> torch.Tensor:
        return x.new_zeros(())


class EigenvalueSpread(ConstantEpsilon):
    """ε fixed; the spread loss acts on the eigenvalues of Ĵ (symmetric part) at x."""

    def __init__(self, dim: int, epsilon: float, beta: float, cap: float):
        super().__init__(dim, epsilon)
        self.beta, self.cap = beta, cap

    def loss(self, x: torch.Tensor, jacobian_hat) -> torch.Tensor:
        J = jacobian_hat(x)
        eig = torch.linalg.eigvalsh(0.5 * (J + J.transpose(1, 2))).flip(-1)  # λ₁ = largest first
        return capped_spread_loss(eig, self.beta, self.cap)


class StateIndependentEpsilon(nn.Module):
    """A learned vector εᵢ = ε̂ᵢ² + floor, started spread (see ``spread_start``)."""

    def __init__(self, dim: int, epsilon: float, beta: float, cap: float, floor: float = PAPER_FLOOR):
        super().__init__()
        self.eps_hat = nn.Parameter((spread_start(dim, epsilon, cap) - floor).clamp(min=0).sqrt())
        self.beta, self.cap, self.floor = beta, cap, floor

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.eps_hat.pow(2) + self.floor

    def loss(self, x: torch.Tensor, jacobian_hat) -> torch.Tensor:
        return capped_spread_loss(self(x), self.beta, self.cap)


class StateDependentEpsilon(nn.Module):
    """ε(x) = g_δ(x)² + floor from a small network, started near ``spread_start``; with a
    condition, g_δ takes [x, ϖ]."""

    def __init__(self, dim: int, epsilon: float, beta: float, cap: float, floor: float = PAPER_FLOOR,
                 hidden=(32, 32), activation="tanh", condition_dim: int = 0):
        super().__init__()
        self.net = mlp(dim + condition_dim, tuple(hidden), dim, activation)
        with torch.no_grad():
            self.net[-1].weight.mul_(0.01)
            self.net[-1].bias.copy_((spread_start(dim, epsilon, cap) - floor).clamp(min=0).sqrt())
        self.beta, self.cap, self.floor = beta, cap, floor

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.net(x).pow(2) + self.floor

    def loss(self, x: torch.Tensor, jacobian_hat) -> torch.Tensor:
        return capped_spread_loss(self(x), self.beta, self.cap)


def make_regulariser(name: str, dim: int, epsilon: float, beta: float, cap: float, activation: str,
                     floor: float = PAPER_FLOOR, condition_dim: int = 0) -> nn.Module:
    """The regulariser ``name``; a state-dependent ε(x, ϖ) also sees the condition (C entries)."""
    if name == "constant":
        return ConstantEpsilon(dim, epsilon)
    if name == "eigenvalue":
        return EigenvalueSpread(dim, epsilon, beta, cap)
    if name == "state-independent":
        return StateIndependentEpsilon(dim, epsilon, beta, cap, floor)
    return StateDependentEpsilon(dim, epsilon, beta, cap, floor, activation=activation, condition_dim=condition_dim)
