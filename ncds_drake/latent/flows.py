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

Each flow also has a float64 numpy twin (``numpy_flow()``; the spline arithmetic in
``latent.rqs``) for single queries, where torch's per-operation cost dominates: the same
maps with exact forward-mode tangents carried beside the values, checked against zuko and
autograd in the tests.
"""

import numpy as np
import torch
import zuko
from torch import nn
from zuko.nn import MaskedLinear
from zuko.transforms import MonotonicRQSTransform

from ncds_drake.latent import rqs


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

    def numpy_flow(self) -> "NumpySplineFlow | None":
        """The float64 numpy twin of ψ and J_ψ (weights read now), or None for a zuko
        layout it does not know."""
        return NumpySplineFlow.of(self)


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

    def arrays(self) -> tuple:
        """(input, blocks, output) weights as float64 numpy (W transposed, b), for ``NumpyResidualNet``."""
        def linear(layer):
            return layer.weight.detach().cpu().double().numpy().T.copy(), layer.bias.detach().cpu().double().numpy()
        return linear(self.inp), [(*linear(b[1]), *linear(b[3])) for b in self.blocks], linear(self.out)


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

    def numpy_flow(self) -> "NumpyInjectiveFlow":
        """The float64 numpy twin of ι, ι⁻¹ and their tangents (weights read now)."""
        return NumpyInjectiveFlow(self)


# The numpy twins. Tangents carry a leading axis of r directions: t (r, B, n) beside a value (B, n).
class NumpyResidualNet:
    """A ``ResidualNet``'s value, keeping the slopes its tangent needs, and that tangent."""

    def __init__(self, net: ResidualNet):
        (self.w_in, self.b_in), self.blocks, (self.w_out, self.b_out) = net.arrays()

    def value(self, a: np.ndarray) -> tuple[np.ndarray, tuple]:
        h = a @ self.w_in + self.b_in
        slopes = []
        for w1, b1, w2, b2 in self.blocks:
            g1 = np.tanh(h)
            g2 = np.tanh(g1 @ w1 + b1)
            h = h + g2 @ w2 + b2
            slopes.append((1.0 - g1 * g1, 1.0 - g2 * g2))
        g = np.tanh(h)
        return g @ self.w_out + self.b_out, (slopes, 1.0 - g * g)

    def tangent(self, saved: tuple, ta: np.ndarray) -> np.ndarray:
        """The net's tangent (r, B, out) at the point ``value`` saved, for input tangents ta (r, B, in)."""
        slopes, last = saved
        th = ta @ self.w_in
        for (s1, s2), (w1, _, w2, _) in zip(slopes, self.blocks):
            th = th + (s2 * ((s1 * th) @ w1)) @ w2
        return (last * th) @ self.w_out


class NumpySplineCoupling:
    """A ``SplineCoupling`` in numpy: forward (with tangents), inverse, and the forward tangent
    at a point the inverse passed (the conditioner's value and the knots reused)."""

    def __init__(self, layer: SplineCoupling):
        self.flip, self.kept, self.bins, self.bound = layer.flip, layer.kept, layer.bins, layer.bound
        self.net = NumpyResidualNet(layer.conditioner)

    def halves(self, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        u = u[..., ::-1] if self.flip else u
        return u[..., :self.kept], u[..., self.kept:]

    def join(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        u = np.concatenate([a, b], -1)
        return u[..., ::-1] if self.flip else u

    def spline(self, a: np.ndarray) -> tuple:
        p, saved = self.net.value(a)
        K, knot_saved = rqs.knots(p.reshape(*p.shape[:-1], -1, 3 * self.bins - 1), self.bins, self.bound)
        return K, saved, knot_saved

    def forward(self, u: np.ndarray, t: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray | None]:
        a, b = self.halves(u)
        spline = self.spline(a)
        y, point = rqs.forward(spline[0], b)
        return self.join(a, y), (None if t is None else self.tangent((*spline, point), t))

    def inverse(self, y: np.ndarray) -> tuple[np.ndarray, tuple]:
        a, b = self.halves(y)
        spline = self.spline(a)
        x, point = rqs.inverse(spline[0], b)
        return self.join(a, x), (*spline, point)

    def tangent(self, saved: tuple, t: np.ndarray) -> np.ndarray:
        """The layer's output tangent at the point ``saved`` (from ``inverse``), input tangents t (r, B, D)."""
        K, net_saved, knot_saved, point = saved
        ta, tb = self.halves(t)
        tp = self.net.tangent(net_saved, ta)
        K_t = rqs.knot_tangent(K, knot_saved, tp.reshape(*tp.shape[:-1], -1, 3 * self.bins - 1))
        return self.join(ta, rqs.tangent(point, K_t, tb))


class NumpyInjectiveFlow:
    """ι and ι⁻¹ of an ``InjectiveFlow`` in float64 numpy, with tangents of ι.

    ``inverse`` keeps each layer's conditioner and knots, so the push-forward J_ι(u) u̇ at
    the code it found costs the tangents alone (``push_forward``): the encoder and the
    decoder's JVP are one pass through the weights."""

    def __init__(self, flow: InjectiveFlow):
        self.latent_dim, self.dim = flow.latent_dim, flow.dim
        self.layers = [NumpySplineCoupling(layer) for layer in flow.layers]

    def forward(self, u: np.ndarray, t: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray | None]:
        """(ι(u), J_ι(u) t) for u (B, D) and tangents t (r, B, D) (None: the value alone)."""
        for layer in self.layers:
            u, t = layer.forward(u, t)
        return u, t

    def inverse(self, x: np.ndarray) -> tuple[np.ndarray, list]:
        """(ι⁻¹(x), what ``push_forward`` needs)."""
        saved = []
        for layer in reversed(self.layers):
            x, s = layer.inverse(x)
            saved.append(s)
        return x, saved[::-1]

    def push_forward(self, saved: list, t: np.ndarray) -> np.ndarray:
        """J_ι(u) t (r, B, D) at the code u that ``inverse`` returned with ``saved``."""
        for layer, s in zip(self.layers, saved):
            t = layer.tangent(s, t)
        return t


def silu_and_slope(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(x σ(x), σ(x)(1 + x(1 − σ(x)))): SiLU and its derivative."""
    sig = 1.0 / (1.0 + np.exp(-x))
    return x * sig, sig * (1.0 + x * (1.0 - sig))


class NumpySplineFlow:
    """ψ(x) and J_ψ(x) of a ``SplineFlow`` (zuko's NSF: masked autoregressive transforms of
    SiLU masked MLPs and monotonic RQS) in float64 numpy, J_ψ by D forward tangents."""

    def __init__(self, transforms: list, dim: int):
        self.transforms, self.dim = transforms, dim

    @classmethod
    def of(cls, flow: SplineFlow) -> "NumpySplineFlow | None":
        transforms = []
        for t in flow.flow.transform.transforms:
            univariate = getattr(t, "univariate", None)
            shapes = [tuple(s) for s in getattr(t, "shapes", ())]
            if getattr(univariate, "func", None) is not MonotonicRQSTransform or len(shapes) != 3 or \
                    univariate.keywords.get("slope") != rqs.MIN_SLOPE:
                return None
            bins = shapes[0][0]
            bound = float(univariate(*[torch.zeros(s) for s in shapes]).horizontal[-1])
            layers = []
            for m in t.hyper:
                if isinstance(m, MaskedLinear):
                    layers.append(((m.mask * m.weight).detach().double().numpy().T.copy(),
                                   m.bias.detach().double().numpy()))
                elif not isinstance(m, nn.SiLU):
                    return None
            transforms.append((layers, bins, bound))
        return cls(transforms, flow.dim)

    def with_jacobian(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(ψ(x), J_ψ(x)): (B, D) and (B, D, D), for x (B, D)."""
        x = np.asarray(x, dtype=np.float64)
        t = np.broadcast_to(np.eye(self.dim)[:, None, :], (self.dim, *x.shape))
        for layers, bins, bound in self.transforms:
            h, th = x, t
            for i, (w, b) in enumerate(layers):
                h, th = h @ w + b, th @ w
                if i < len(layers) - 1:
                    h, slope = silu_and_slope(h)
                    th = slope * th
            p = h.reshape(*h.shape[:-1], self.dim, -1)
            K, saved = rqs.knots(p, bins, bound)
            K_t = rqs.knot_tangent(K, saved, th.reshape(*th.shape[:-1], self.dim, -1))
            x, point = rqs.forward(K, x)
            t = rqs.tangent(point, K_t, t)
        return x, np.moveaxis(t, 0, -1)
