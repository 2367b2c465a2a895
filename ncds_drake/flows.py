"""Bijective flows ψ: R^D → R^D from rational-quadratic spline couplings (``zuko``).

A coupling layer transforms half of the coordinates with a monotonic rational-quadratic
spline whose knots a network computes from the other half; layers alternate which half.
The splines act on [−bound, bound] and are the identity outside, so ψ is a C¹
diffeomorphism of all of R^D (model coordinates live in about [−1, 1]).

The knot networks use a smooth activation (SiLU). zuko's default, ReLU, makes ψ only
piecewise C¹ in the conditioning coordinates: J_ψ then jumps across hyperplanes, the
field J_ψ⁻¹ g jumps with it, and we measured curves sliding along such a surface while
their chart distance grew by 11% per step. With SiLU, ψ is C¹ everywhere.
"""

import torch
from torch import nn
import zuko


class SplineFlow(nn.Module):
    """ψ(x) and its Jacobian J_ψ(x) (exact, autograd) for batches (B, D)."""

    def __init__(self, dim: int, transforms: int = 4, hidden: tuple[int, ...] = (64, 64), bins: int = 8):
        super().__init__()
        self.dim = dim
        self.flow = zuko.flows.NSF(dim, transforms=transforms, passes=2 if dim > 1 else 1, bins=bins,
                                   hidden_features=tuple(hidden), activation=nn.SiLU)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.flow.transform()(x)

    def inverse(self, y: torch.Tensor) -> torch.Tensor:
        return self.flow.transform().inv(y)

    def with_jacobian(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(ψ(x), J_ψ(x)): (B, D) and (B, D, D), exact, by D reverse-mode passes.

        (Measured here: 6× faster than vmapped forward mode for small batches, 2.4× for a
        training step.) Differentiable when grad mode is on, detached otherwise.
        """
        keep_graph = torch.is_grad_enabled()
        with torch.enable_grad():
            xi = x if x.requires_grad else x.detach().requires_grad_(True)
            y = self(xi)
            rows = [torch.autograd.grad(y[:, i].sum(), xi, create_graph=keep_graph, retain_graph=True)[0]
                    for i in range(self.dim)]
        J = torch.stack(rows, dim=1)
        return (y, J) if keep_graph else (y.detach(), J.detach())
