"""A fast chart ψ: affine couplings on random Fourier features, with J_ψ computed in the same pass.

One coupling keeps half of the coordinates, a, and maps the other half,

    b' = b ⊙ exp(s(a)) + t(a),   s = s_max · tanh(ŝ / s_max),

with [ŝ, t] = W₂ tanh(W₁ φ(a) + c₁) + c₂ and φ(a) = sin(Ω a + ω), Ω and ω fixed random
(Rana et al. 2020 use such features in their couplings). Each layer is a bijection of R^D
whose Jacobian is block triangular with diagonal blocks I and diag(exp s), so ψ, their
composition, is a diffeomorphism of R^D with det J_ψ = exp(Σ s) > 0 everywhere. The
tangent of the conditioner (∂[ŝ, t]/∂a) is carried forward analytically beside its value,
so (ψ(x), J_ψ(x)) costs one pass and no autograd: a single 2-D query is a few dozen small
tensor operations.
"""

import math

import numpy as np
import torch
from torch import nn

S_MAX = 2.0  # bound of each layer's log-scale s: every layer scales b by a factor in [e^-2, e^2]


class Coupling(nn.Module):
    """b' = b ⊙ exp(s(a)) + t(a) on the coordinates ``keep`` → a, ``move`` → b."""

    def __init__(self, keep: list[int], move: list[int], features: int, hidden: int, bandwidth: float,
                 generator: torch.Generator):
        super().__init__()
        self.register_buffer("keep", torch.tensor(keep, dtype=torch.long))
        self.register_buffer("move", torch.tensor(move, dtype=torch.long))
        self.register_buffer("omega", torch.randn(len(keep), features, generator=generator) / bandwidth)
        self.register_buffer("phase", torch.rand(features, generator=generator) * 2 * math.pi)
        self.inner = nn.Linear(features, hidden)
        self.outer = nn.Linear(hidden, 2 * len(move))
        nn.init.zeros_(self.outer.weight)  # every coupling starts as the identity
        nn.init.zeros_(self.outer.bias)

    def forward(self, x: torch.Tensor, J: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(x', ∂x'/∂x₀) from (x, ∂x/∂x₀): the layer's value and the chain rule, (B, D), (B, D, D).

        The conditioner's value and its k tangents ∂/∂a_i travel as rows 0 and 1…k of one
        (B, 1 + k, ·) stack, so each weight matrix is applied once.
        """
        a, b = x[:, self.keep], x[:, self.move]
        m = len(self.move)
        u = a @ self.omega + self.phase                                              # (B, F)
        rows = torch.cat([torch.sin(u).unsqueeze(1), torch.cos(u).unsqueeze(1) * self.omega], dim=1)
        pre = rows @ self.inner.weight.T                                             # (B, 1 + k, H)
        h = torch.tanh(pre[:, :1] + self.inner.bias)
        out = torch.cat([h, pre[:, 1:] * (1 - h * h)], dim=1) @ self.outer.weight.T  # (B, 1 + k, 2m)
        squash = torch.tanh((out[:, 0, :m] + self.outer.bias[:m]) / S_MAX)
        scale = torch.exp(S_MAX * squash)
        t = out[:, 0, m:] + self.outer.bias[m:]
        # ∂b'/∂a = diag(b e^s) ∂s/∂a + ∂t/∂a (rows i = ∂/∂a_i), ∂b'/∂b = diag(e^s).
        db_da = (b * scale * (1 - squash * squash)).unsqueeze(1) * out[:, 1:, :m] + out[:, 1:, m:]
        y = x.clone()
        y[:, self.move] = b * scale + t
        J_new = J.clone()
        J_new[:, self.move] = db_da.transpose(1, 2) @ J[:, self.keep] + scale.unsqueeze(-1) * J[:, self.move]
        return y, J_new

    def arrays(self) -> tuple:
        """The layer as float64 numpy arrays, for ``CouplingChart.numpy_chart``."""
        weights = (self.omega, self.phase, self.inner.weight.T, self.inner.bias, self.outer.weight.T,
                   self.outer.bias)
        return (self.keep.cpu().numpy(), self.move.cpu().numpy(),
                *(t.detach().cpu().double().numpy() for t in weights))

    def value(self, x: torch.Tensor) -> torch.Tensor:
        """x' alone (no Jacobian)."""
        a, b = x[:, self.keep], x[:, self.move]
        m = len(self.move)
        out = self.outer(torch.tanh(self.inner(torch.sin(a @ self.omega + self.phase))))
        y = x.clone()
        y[:, self.move] = b * torch.exp(S_MAX * torch.tanh(out[:, :m] / S_MAX)) + out[:, m:]
        return y


class CouplingChart(nn.Module):
    """ψ = ι_L ∘ … ∘ ι_1, couplings alternating which half moves; D = 1 gives an affine ψ
    (nothing is kept, so each layer's s and t are constants)."""

    def __init__(self, dim: int, layers: int = 8, features: int = 64, hidden: int = 64, bandwidth: float = 0.5,
                 seed: int = 0):
        super().__init__()
        self.dim = dim
        generator = torch.Generator().manual_seed(seed)
        half = dim // 2
        couplings = []
        for i in range(layers):     # even layers keep the first ⌊D/2⌋ coordinates, odd ones the last
            keep = list(range(half)) if i % 2 == 0 else list(range(dim - half, dim))
            move = [j for j in range(dim) if j not in keep]
            couplings.append(Coupling(keep, move, features, hidden, bandwidth, generator))
        self.couplings = nn.ModuleList(couplings)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        for layer in self.couplings:
            x = layer.value(x)
        return x

    def with_jacobian(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(ψ(x), J_ψ(x)), (B, D) and (B, D, D), in one forward pass (differentiable)."""
        J = torch.eye(self.dim, dtype=x.dtype, device=x.device).expand(len(x), -1, -1)
        for layer in self.couplings:
            x, J = layer(x, J)
        return x, J

    def numpy_chart(self):
        """x ↦ (ψ(x), J_ψ(x)) in float64 numpy, for (B, D) arrays: the same arithmetic as
        ``with_jacobian`` (checked against it in the tests) without torch's per-operation
        overhead, which dominates a single query."""
        layers = []
        for layer in self.couplings:
            keep, move, *weights = layer.arrays()
            layers.append((as_slice(keep), as_slice(move), len(move), *weights))
        eye = np.eye(self.dim)

        def chart(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            x = np.array(x, dtype=np.float64)
            J = np.repeat(eye[None], len(x), axis=0)
            for keep, move, m, omega, phase, w1, b1, w2, b2 in layers:
                a, b = x[:, keep], x[:, move]
                u = a @ omega + phase
                h = np.tanh(np.sin(u) @ w1 + b1)                                    # (B, H)
                dh = ((np.cos(u)[:, None] * omega) @ w1) * (1 - h * h)[:, None]      # (B, k, H)
                out, dout = h @ w2 + b2, dh @ w2
                squash = np.tanh(out[:, :m] / S_MAX)
                scale = np.exp(S_MAX * squash)
                db_da = (b * scale * (1 - squash * squash))[:, None] * dout[..., :m] + dout[..., m:]
                x[:, move] = b * scale + out[:, m:]
                J[:, move] = np.swapaxes(db_da, 1, 2) @ J[:, keep] + scale[..., None] * J[:, move]
            return x, J
        return chart


def as_slice(index: np.ndarray):
    """A run of consecutive indices as a slice (a view, quicker than fancy indexing), else the array."""
    if len(index) and np.all(np.diff(index) == 1):
        return slice(int(index[0]), int(index[-1]) + 1)
    return index
