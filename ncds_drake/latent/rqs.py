"""The monotonic rational-quadratic spline (Durkan et al. 2019, arXiv:1906.04032) in numpy
float64, with forward-mode tangents: the same map as zuko's ``MonotonicRQSTransform``
(its parametrisation, minimum slope and identity outside [−B, B]), for queries where torch's
per-operation cost dominates (one state at a time).

Knots from unconstrained parameters p = [w (K), h (K), δ (K − 1)] of each transformed entry:
w̃ = w/(1 + |2w/ln ε|), h̃ likewise, δ̃ = δ/(1 + |δ/ln ε|) (ε the minimum slope), then
x_k = B(2 Σ_{i≤k} softmax(w̃)_i − 1), y_k likewise from h̃, and knot slopes d = exp([0, δ̃, 0]).
In bin k, with s = Δy/Δx and ξ = (x − x_k)/Δx,

    y = y_k + Δy (s ξ² + d_k ξ(1 − ξ)) / (s + (d_k + d_{k+1} − 2s) ξ(1 − ξ)).

Tangents carry a leading axis of r directions, t.shape = (r, *value.shape): they are the
exact derivative of each value along those directions, with respect to the input x *and*
the knots (which a coupling computes from its other half).
"""

import math

import numpy as np

MIN_SLOPE = 1e-3     # zuko's default minimum slope ε
LOG_SLOPE = abs(math.log(MIN_SLOPE))


def knots(p: np.ndarray, bins: int, bound: float) -> tuple[np.ndarray, tuple]:
    """The knots K = [x_0…x_K; y_0…y_K; d_0…d_K] stacked on axis −2, (…, 3, K + 1), of
    parameters p (…, 3K − 1); and what ``knot_tangent`` needs."""
    c = np.empty(p.shape[-1])
    c[:2 * bins], c[2 * bins:] = 2.0 / LOG_SLOPE, 1.0 / LOG_SLOPE
    denominator = 1.0 + np.abs(c * p)
    squash = p / denominator
    w = np.exp(squash[..., :2 * bins].reshape(*p.shape[:-1], 2, bins))
    w /= w.sum(-1, keepdims=True)                                           # softmax of widths and heights
    K = np.zeros((*p.shape[:-1], 3, bins + 1))
    K[..., :2, 1:] = np.cumsum(w, -1)
    K[..., :2, :] = bound * (2.0 * K[..., :2, :] - 1.0)
    K[..., 2, 1:-1] = squash[..., 2 * bins:]
    K[..., 2, :] = np.exp(K[..., 2, :])
    return K, (denominator, w, bins, bound)


def knot_tangent(K: np.ndarray, saved: tuple, tp: np.ndarray) -> np.ndarray:
    """The tangents (r, …, 3, K + 1) of the knots K for tangents ``tp`` (r, …, 3K − 1) of their parameters."""
    denominator, w, bins, bound = saved
    ts = tp / denominator ** 2                                             # d(p/(1 + c|p|)) = dp/(1 + c|p|)²
    tw = ts[..., :2 * bins].reshape(*tp.shape[:-1], 2, bins)
    tw = w * (tw - (w * tw).sum(-1, keepdims=True))                        # the softmax's tangent
    t = np.zeros((*tp.shape[:-1], 3, bins + 1))
    t[..., :2, 1:] = 2.0 * bound * np.cumsum(tw, -1)
    t[..., 2, 1:-1] = ts[..., 2 * bins:]
    t[..., 2, :] *= K[..., 2, :]
    return t


class Bin:
    """Where each entry of an input falls: its bin k (flat indices into the knots), whether it
    is inside (x_0, x_K] (zuko's test; outside, S is the identity), the knots [x, y, d] at k
    and k + 1, ξ, and the rational function's numerator n and denominator q."""

    __slots__ = ("index", "inside", "k0", "k1", "xi", "s", "n", "q")

    def __init__(self, K: np.ndarray, values: np.ndarray, axis: int):
        bins = K.shape[-1] - 1
        k = (K[..., axis, :] < values[..., None]).sum(-1) - 1
        self.inside = (k >= 0) & (k < bins)
        rows = np.arange(values.size * 3).reshape(*values.shape, 3) * (bins + 1)
        self.index = rows + (k * self.inside)[..., None]       # outside: bin 0, a finite stand-in
        flat = K.reshape(-1)
        self.k0, self.k1 = flat.take(self.index), flat.take(self.index + 1)

    def rational(self, xi: np.ndarray) -> None:
        """Set ξ and the parts s, n, q of the rational function there."""
        x0, y0, d0 = self.k0[..., 0], self.k0[..., 1], self.k0[..., 2]
        x1, y1, d1 = self.k1[..., 0], self.k1[..., 1], self.k1[..., 2]
        self.xi, self.s = xi, (y1 - y0) / (x1 - x0)
        w = xi * (1.0 - xi)
        self.n = self.s * xi * xi + d0 * w
        self.q = self.s + (d0 + d1 - 2.0 * self.s) * w

    def tangent(self, K_t: np.ndarray, x_t: np.ndarray) -> np.ndarray:
        """dy for tangents of the knots K_t (r, …, 3, K + 1) and of the input x_t (r, …)
        (the quotient rule on y = y_k + Δy n/q, ξ = (x − x_k)/Δx, s = Δy/Δx)."""
        xi, s, n, q = self.xi, self.s, self.n, self.q
        x0, y0, d0 = (self.k0[..., i] for i in range(3))
        x1, y1, d1 = (self.k1[..., i] for i in range(3))
        flat = K_t.reshape(len(K_t), -1)
        t0, t1 = flat.take(self.index, axis=1), flat.take(self.index + 1, axis=1)
        tdx, tdy = t1[..., 0] - t0[..., 0], t1[..., 1] - t0[..., 1]
        dx, dy = x1 - x0, y1 - y0
        dxi = (x_t - t0[..., 0] - xi * tdx) / dx
        ds = (tdy - s * tdx) / dx
        w = xi * (1.0 - xi)
        dw = (1.0 - 2.0 * xi) * dxi
        dn = ds * xi * xi + 2.0 * s * xi * dxi + t0[..., 2] * w + d0 * dw
        dq = ds + (t0[..., 2] + t1[..., 2] - 2.0 * ds) * w + (d0 + d1 - 2.0 * s) * dw
        return np.where(self.inside, t0[..., 1] + tdy * n / q + dy * (dn * q - n * dq) / (q * q), x_t)


def forward(K: np.ndarray, x: np.ndarray) -> tuple[np.ndarray, Bin]:
    """y = S(x) for knots K (…, 3, K + 1) and inputs x (…), the identity outside [−B, B];
    and the point's Bin (for its tangent)."""
    b = Bin(K, x, 0)
    x0, x1, y0, y1 = b.k0[..., 0], b.k1[..., 0], b.k0[..., 1], b.k1[..., 1]
    b.rational(np.where(b.inside, (x - x0) / (x1 - x0), 0.0))
    return np.where(b.inside, y0 + (y1 - y0) * b.n / b.q, x), b


def inverse(K: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, Bin]:
    """x = S⁻¹(y) (the root of the rational quadratic in ξ, as zuko's), and the point's Bin."""
    b = Bin(K, y, 1)
    x0, x1, y0, y1 = b.k0[..., 0], b.k1[..., 0], b.k0[..., 1], b.k1[..., 1]
    d0, d1 = b.k0[..., 2], b.k1[..., 2]
    dy = y1 - y0
    s = dy / (x1 - x0)
    rel = np.where(b.inside, y - y0, 0.0)
    bend = d0 + d1 - 2.0 * s
    a2 = dy * (s - d0) + rel * bend
    a1 = dy * d0 - rel * bend
    a0 = -s * rel
    xi = 2.0 * a0 / (-a1 - np.sqrt(a1 * a1 - 4.0 * a2 * a0))
    b.rational(xi)
    return np.where(b.inside, x0 + xi * (x1 - x0), y), b


def tangent(b: Bin, K_t: np.ndarray, x_t: np.ndarray) -> np.ndarray:
    """dy (r, …) at a point of ``forward`` or ``inverse`` (its Bin b), for knot tangents K_t
    (r, …, 3, K + 1) and input tangents x_t (r, …)."""
    return b.tangent(K_t, x_t)
