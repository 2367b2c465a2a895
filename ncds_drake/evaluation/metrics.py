"""The paper's metrics (Sec. Metrics), on numpy arrays of trajectories (T, D) or (N, T, D).

- :func:`paper_dtwd`: what the paper calls "DTWD". It is a Chamfer-style distance (mean
  nearest-point distance both ways), not dynamic time warping; :func:`dtw_distance` is real
  DTW. Both are in the trajectories' units (LASA: millimetres).
- :func:`time_inside`: time steps each integral curve spends inside the demonstration
  region (convex hull with a margin).
- :func:`contraction_rate` / :func:`contraction_spread`: λmax and λmax − λmin of the
  symmetric part of Jacobians.
- :func:`nearby_distance`: distance between neighbouring integral curves over time.
"""

from dataclasses import dataclass

import numpy as np
import shapely
from dtaidistance import dtw_ndim
from scipy.spatial.distance import cdist

from ncds_drake.errors import NCDSError


def _trajectory(a, name: str) -> np.ndarray:
    a = np.asarray(a, dtype=np.float64)
    if a.ndim != 2 or len(a) == 0:
        raise NCDSError(f"{name} must be a trajectory of shape (T, D) with T >= 1, got {a.shape}")
    return a


def paper_dtwd(a, b) -> float:
    """The paper's "DTWD": mean_i min_j ‖a_i − b_j‖ + mean_j min_i ‖a_i − b_j‖.

    Despite its name this ignores timing: it is a symmetric Chamfer distance between the
    two point sets (the issue's reading of the paper's formula, with means).
    """
    a, b = _trajectory(a, "a"), _trajectory(b, "b")
    if a.shape[1] != b.shape[1]:
        raise NCDSError(f"trajectories differ in dimension: {a.shape[1]} and {b.shape[1]}")
    d = cdist(a, b)
    return float(d.min(axis=1).mean() + d.min(axis=0).mean())


def dtw_distance(a, b) -> float:
    """Dynamic time warping: the sum of Euclidean distances along the optimal warping path
    (``dtaidistance``, C implementation)."""
    a, b = _trajectory(a, "a"), _trajectory(b, "b")
    return float(dtw_ndim.distance(np.ascontiguousarray(a), np.ascontiguousarray(b),
                                   use_c=True, inner_dist="euclidean"))


@dataclass
class DemoRegion:
    """The demonstration region H: for each coordinate pair (0,1), (2,3), … the convex hull
    of the demonstrations in that plane, grown by ``margin``. A state is inside H when every
    pair is inside its hull (for stacked LASA, every shape is inside its own region)."""

    polygons: list
    margin: float

    @classmethod
    def from_demos(cls, demos: list[np.ndarray], margin: float) -> "DemoRegion":
        x = np.concatenate([_trajectory(d, "demo") for d in demos])
        if x.shape[1] % 2:
            raise NCDSError(f"the demonstration region needs coordinate pairs; got D={x.shape[1]}")
        polys = [shapely.MultiPoint(x[:, k:k + 2]).convex_hull.buffer(margin) for k in range(0, x.shape[1], 2)]
        return cls(polys, float(margin))

    def contains(self, points) -> np.ndarray:
        """Boolean mask for points (..., D), vectorised point-in-polygon."""
        p = np.asarray(points, dtype=np.float64)
        inside = np.ones(p.shape[:-1], dtype=bool)
        for j, poly in enumerate(self.polygons):
            inside &= shapely.contains_xy(poly, p[..., 2 * j], p[..., 2 * j + 1])
        return inside


def time_inside(curves, region: DemoRegion) -> np.ndarray:
    """n_i = Σ_t 1[x_i(t) ∈ H] for integral curves (N, T, D) (paper Sec. Metrics)."""
    c = np.asarray(curves, dtype=np.float64)
    if c.ndim != 3:
        raise NCDSError(f"curves must have shape (N, T, D), got {c.shape}")
    return region.contains(c).sum(axis=1)


def _sym_eigvals(jacobians) -> np.ndarray:
    J = np.asarray(jacobians, dtype=np.float64)
    if J.ndim != 3 or J.shape[1] != J.shape[2]:
        raise NCDSError(f"jacobians must have shape (N, D, D), got {J.shape}")
    return np.linalg.eigvalsh(0.5 * (J + np.swapaxes(J, 1, 2)))


def contraction_rate(jacobians) -> np.ndarray:
    """λmax of sym(J) at each point: negative means locally contracting, at that rate."""
    return _sym_eigvals(jacobians)[:, -1]


def contraction_spread(jacobians) -> np.ndarray:
    """|λmax − λmin| of sym(J) at each point (the paper's contraction spread)."""
    ev = _sym_eigvals(jacobians)
    return ev[:, -1] - ev[:, 0]


def nearby_distance(curves_a, curves_b) -> np.ndarray:
    """Mean over curves of ‖a_i(t) − b_i(t)‖ for paired integral curves (N, T, D): (T,)."""
    a, b = np.asarray(curves_a, dtype=np.float64), np.asarray(curves_b, dtype=np.float64)
    if a.shape != b.shape or a.ndim != 3:
        raise NCDSError(f"paired curves must have equal shapes (N, T, D), got {a.shape} and {b.shape}")
    return np.linalg.norm(a - b, axis=-1).mean(axis=0)


def grid_points(lo, hi, count: int, seed: int = 0) -> np.ndarray:
    """Starts for integral curves in the box [lo, hi]: an equidistant n×n grid in 2-D
    (n = round(√count)), uniform random samples (seeded) in higher dimensions."""
    lo, hi = np.asarray(lo, dtype=np.float64), np.asarray(hi, dtype=np.float64)
    if lo.shape[0] == 2:
        n = max(2, int(round(np.sqrt(count))))
        gx, gy = np.meshgrid(np.linspace(lo[0], hi[0], n), np.linspace(lo[1], hi[1], n))
        return np.stack([gx.ravel(), gy.ravel()], axis=1)
    return np.random.default_rng(seed).uniform(lo, hi, size=(count, lo.shape[0]))


def enlarge(lo, hi, fraction: float) -> tuple[np.ndarray, np.ndarray]:
    """The box [lo, hi] grown by ``fraction`` of its size (half on each side)."""
    lo, hi = np.asarray(lo, dtype=np.float64), np.asarray(hi, dtype=np.float64)
    pad = 0.5 * fraction * (hi - lo)
    return lo - pad, hi + pad
