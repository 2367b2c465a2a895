"""The Jacobian network and its negative-definite form (paper eq. Jacobian_simple).

Ĵ(x) = −(J_θ(x)ᵀ J_θ(x) + ε I): every eigenvalue of Ĵ is at most −ε, whatever θ is.
Note that this bounds the *designed* Jacobian Ĵ; the field that integrates it along a
line (``ncds.py``) has Ĵ as its Jacobian only when Ĵ is integrable, which is why
``audit.py`` checks the realized field.
"""

import torch
from torch import nn

ACTIVATIONS = {"tanh": nn.Tanh, "softplus": nn.Softplus, "sigmoid": nn.Sigmoid, "relu": nn.ReLU}


def mlp(in_dim: int, hidden: tuple[int, ...], out_dim: int, activation: str) -> nn.Sequential:
    """A plain multilayer perceptron ``in_dim → hidden… → out_dim``."""
    layers: list[nn.Module] = []
    width = in_dim
    for h in hidden:
        layers += [nn.Linear(width, h), ACTIVATIONS[activation]()]
        width = h
    layers.append(nn.Linear(width, out_dim))
    return nn.Sequential(*layers)


class JacobianNetwork(nn.Module):
    """J_θ: R^{D+C} → R^{D×D}, the (approximate) square root of −Ĵ; its input is the state,
    or the state and a condition embedding ϖ (C = ``condition_dim``, paper Sec. CNCDS)."""

    def __init__(self, dim: int, hidden: tuple[int, ...], activation: str, condition_dim: int = 0):
        super().__init__()
        self.dim = dim
        self.net = mlp(dim + condition_dim, hidden, dim * dim, activation)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.net(x).reshape(-1, self.dim, self.dim)


def apply_negative_definite(J: torch.Tensor, epsilon: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
    """Ĵ v = −(JᵀJ + diag ε) v for a batch, without forming JᵀJ.

    J: (N, D, D), epsilon: (D,) or (N, D), v: (N, D) → (N, D).
    """
    Jv = torch.bmm(J, v.unsqueeze(-1))
    return -(torch.bmm(J.transpose(1, 2), Jv).squeeze(-1) + epsilon * v)


def negative_definite(J: torch.Tensor, epsilon: torch.Tensor) -> torch.Tensor:
    """Ĵ = −(JᵀJ + diag ε) as matrices, (N, D, D) (eq. Jacobian_simple / Jacobian_epsilon_vector)."""
    eye = torch.eye(J.shape[-1], dtype=J.dtype, device=J.device)
    return -(J.transpose(1, 2) @ J + epsilon.unsqueeze(-1) * eye)


class SkewNetwork(nn.Module):
    """A(x) = −A(x)ᵀ from D(D−1)/2 network outputs (paper eq. assym_jac, for any D ≥ 2).

    Adding A to Ĵ leaves its symmetric part, and so every bound on it, unchanged.
    """

    def __init__(self, dim: int, hidden: tuple[int, ...], activation: str, condition_dim: int = 0):
        super().__init__()
        self.dim = dim
        self.net = mlp(dim + condition_dim, hidden, dim * (dim - 1) // 2, activation)
        self.register_buffer("rows", torch.triu_indices(dim, dim, offset=1)[0], persistent=False)
        self.register_buffer("cols", torch.triu_indices(dim, dim, offset=1)[1], persistent=False)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        upper = self.net(x)
        A = upper.new_zeros(len(x), self.dim, self.dim)
        A[:, self.rows, self.cols] = upper
        return A - A.transpose(1, 2)
