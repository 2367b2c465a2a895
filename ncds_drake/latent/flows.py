"""Flows from rational-quadratic spline couplings (``zuko``): the bijection ψ of the metric
model, and the injective flow decoder μ of the latent model.

A coupling layer transforms half of the coordinates with a monotonic rational-quadratic
spline whose knots a network computes from the other half; layers alternate which half.
The splines act on [−bound, bound] and are the identity outside, so ψ is a C¹
diffeomorphism of all of R^D (model coordinates live in about [−1, 1]).

The knot networks use a smooth activation (SiLU). zuko's default, ReLU, makes ψ only
piecewise C¹ in the conditioning coordinates: J_ψ then jumps across hyperplanes, the
field J_ψ⁻¹ g jumps with it, and curves slid along such a surface while their chart
distance grew step after step. With SiLU, ψ is C¹ everywhere.
"""

import torch
import zuko
from torch import nn
from zuko.transforms import MonotonicRQSTransform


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

        (Faster here than vmapped forward mode, for small batches and for a training step.)
        Differentiable when grad mode is on, detached otherwise.
        """
        keep_graph = torch.is_grad_enabled()
        with torch.enable_grad():
            xi = x if x.requires_grad else x.detach().requires_grad_(True)
            y = self(xi)
            rows = [torch.autograd.grad(y[:, i].sum(), xi, create_graph=keep_graph, retain_graph=True)[0]
                    for i in range(self.dim)]
        J = torch.stack(rows, dim=1)
        return (y, J) if keep_graph else (y.detach(), J.detach())


class ResidualNet(nn.Module):
    """A conditioner: input layer, ``blocks`` residual tanh blocks of ``width`` units, output layer."""

    def __init__(self, in_dim: int, out_dim: int, width: int = 30, blocks: int = 2):
        super().__init__()
        self.inp = nn.Linear(in_dim, width)
        self.blocks = nn.ModuleList(nn.Sequential(nn.Tanh(), nn.Linear(width, width), nn.Tanh(),
                                                  nn.Linear(width, width)) for _ in range(blocks))
        self.out = nn.Linear(width, out_dim)
        nn.init.zeros_(self.out.weight)   # every coupling starts as the identity
        nn.init.zeros_(self.out.bias)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        h = self.inp(x)
        for block in self.blocks:
            h = h + block(h)
        return self.out(torch.tanh(h))


class SplineCoupling(nn.Module):
    """One coupling ι_k: the kept half a passes through; the other half b is mapped by
    monotonic rational-quadratic splines (zuko's ``MonotonicRQSTransform`` on
    [−bound, bound], identity outside) whose knots the conditioner computes from a.
    ``flip`` reverses the coordinates first, so consecutive layers alternate halves."""

    def __init__(self, dim: int, flip: bool, bins: int = 10, bound: float = 10.0, width: int = 30,
                 blocks: int = 2):
        super().__init__()
        self.flip, self.bins, self.bound = flip, bins, bound
        self.kept = dim // 2 if not flip else dim - dim // 2
        self.conditioner = ResidualNet(self.kept, (dim - self.kept) * (3 * bins - 1), width, blocks)

    def _halves(self, u):
        u = u.flip(-1) if self.flip else u
        return u[..., :self.kept], u[..., self.kept:]

    def _join(self, a, b):
        u = torch.cat([a, b], dim=-1)
        return u.flip(-1) if self.flip else u

    def _spline(self, a) -> MonotonicRQSTransform:
        K = self.bins
        p = self.conditioner(a).unflatten(-1, (-1, 3 * K - 1))
        return MonotonicRQSTransform(p[..., :K], p[..., K:2 * K], p[..., 2 * K:], bound=self.bound)

    def forward(self, u: torch.Tensor) -> torch.Tensor:
        a, b = self._halves(u)
        return self._join(a, self._spline(a)(b))

    def inverse(self, y: torch.Tensor) -> torch.Tensor:
        a, b = self._halves(y)
        return self._join(a, self._spline(a).inv(b))


class InjectiveFlow(nn.Module):
    """μ = ι_K ∘ … ∘ ι_1 ∘ Pad: R^d → R^D (paper eq. inj) and its approximate inverse
    μ^∼1 = Unpad ∘ ι_1⁻¹ ∘ … ∘ ι_K⁻¹ (eq. encoding_process).

    ``forward``/``inverse`` are the bijection ι of R^D itself, u = [z, z_e] ↔ x; the
    discarded coordinates z_e = 0 exactly on the decoder's manifold μ(R^d). The paper's
    defaults: 3 couplings, 10 bins on (−10, 10), residual conditioners of 2 blocks × 30
    tanh units (smooth, so ι is C¹).
    """

    def __init__(self, latent_dim: int, dim: int, couplings: int = 3, bins: int = 10, bound: float = 10.0,
                 width: int = 30, blocks: int = 2):
        super().__init__()
        self.latent_dim, self.dim = latent_dim, dim
        self.layers = nn.ModuleList(SplineCoupling(dim, k % 2 == 1, bins, bound, width, blocks)
                                    for k in range(couplings))

    def forward(self, u: torch.Tensor) -> torch.Tensor:
        for layer in self.layers:
            u = layer(u)
        return u

    def inverse(self, x: torch.Tensor) -> torch.Tensor:
        for layer in reversed(self.layers):
            x = layer.inverse(x)
        return x

    def pad(self, z: torch.Tensor) -> torch.Tensor:
        return torch.cat([z, z.new_zeros(*z.shape[:-1], self.dim - self.latent_dim)], dim=-1)

    def decode(self, z: torch.Tensor) -> torch.Tensor:
        """μ(z) = ι(Pad(z))."""
        return self(self.pad(z))

    def encode(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(z, z_e) = split(ι⁻¹(x)): the latent code and the discarded coordinates."""
        u = self.inverse(x)
        return u[..., :self.latent_dim], u[..., self.latent_dim:]
