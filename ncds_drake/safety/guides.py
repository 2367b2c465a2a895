"""Geodesic guides: which side of an obstacle the tangential field takes (paper eq.
modulation_riemannian, "the side is chosen by a geodesic to the target").

A guide is a discretised geodesic of the pullback metric M(z) with the obstacles, from a
start's code to the target's (``safety.riemann.geodesic``); the tangential field's t is the
tangent-plane part of the direction to the node after the nearest one
(``SafetyField.tangent``). :func:`plan` makes one for a start; :func:`start_geodesics`
makes one per start of a batch, on both sides of an obstacle set, and keeps the shorter
that clears every sphere, for a :class:`RowGuide`.
"""

import numpy as np
import torch

from ncds_drake.safety.riemann import GaussianObstacle, geodesic
from ncds_drake.validate import as_states


class Guide:
    """A geodesic polyline to the target; ``direction(z)`` points to the node after the nearest one."""

    def __init__(self, path: np.ndarray):
        self.path = torch.as_tensor(np.asarray(path), dtype=torch.float32)

    def direction(self, z: torch.Tensor) -> torch.Tensor:
        nearest = torch.cdist(z.to(self.path.dtype), self.path).argmin(dim=-1)
        ahead = self.path[(nearest + 1).clamp(max=len(self.path) - 1)]
        return ahead.to(z.dtype) - z


class RowGuide:
    """One geodesic per batch row, with :class:`Guide`'s ``direction``: row i of every
    evaluation (a rollout keeps its batch's row order) points to the node after the one of
    path i nearest to it. paths: (B, N + 1, d)."""

    def __init__(self, paths: np.ndarray):
        self.paths = torch.as_tensor(np.asarray(paths), dtype=torch.float32)

    def direction(self, z: torch.Tensor) -> torch.Tensor:
        nearest = ((z.to(self.paths.dtype)[:, None, :] - self.paths) ** 2).sum(-1).argmin(dim=-1)
        ahead = self.paths[torch.arange(len(z)), (nearest + 1).clamp(max=self.paths.shape[1] - 1)]
        return ahead.to(z.dtype) - z


def plan(field, x0, points: int = 24, iterations: int = 300) -> Guide:
    """The guide from x0: the discretised geodesic from m(x0) to m(x*) under the pullback
    metric M(z) with the field's obstacles; set as ``field.guide`` and returned."""
    x0, _ = as_states(x0, field.skill.dim, "start")
    field.check_start(x0)
    z0, z1 = field.skill.encode(x0[0]), field.skill.encode(field.skill.target)
    field.guide = Guide(geodesic(field.metric.energy, z0, z1, points=points, iterations=iterations))
    return field.guide


def resample(polyline: np.ndarray, nodes: int) -> np.ndarray:
    """``nodes`` points evenly spaced by arc length along a polyline."""
    s = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(polyline, axis=0), axis=1))]
    t = np.linspace(0.0, s[-1], nodes)
    return np.stack([np.interp(t, s, polyline[:, i]) for i in range(polyline.shape[1])], axis=1)


def weighted_metric(field, weight: float):
    """The field's pullback metric with every obstacle's weight set to ``weight``: the fields
    keep w = 10, whose metric only triples a length inside, so a short cut through the
    obstacle beats going around; guides use a heavier one."""
    return field.metric.with_obstacles([GaussianObstacle(o.center, o.radius, weight) for o in field.obstacles])


def side_geodesic(field, z0, side: float, frame, weight: float, points: int = 24, iterations: int = 120):
    """A geodesic of the pullback metric (obstacle weight ``weight``) from z0 to the target's
    code, forced to one side of the obstacles (side = +1: left of the flow, −1: right) by its
    initial path z0 → z + 1.8R·side·w → z + R(1.5v + 1.8·side·w) → target, where
    ``frame`` = (z, v, w, R): a latent point at the obstacles, the unit flow direction there,
    its left normal and the obstacles' latent size. Returns (path, Riemannian length under
    the field's own metric, clearance: the smallest decoded distance to a sphere's surface
    along the path, negative if it cuts through one)."""
    z, v, w, R = frame
    zt = field.skill.encode(field.skill.target)
    via = [z + 1.8 * R * side * w, z + R * (1.5 * v + 1.8 * side * w)]
    init = resample(np.stack([z0, *via, zt]), points + 1)
    path = geodesic(weighted_metric(field, weight).energy, z0, zt, points=points, iterations=iterations, initial=init)
    x = field.skill.decode(resample(path, 8 * points))[:, :3]
    clearance = min(float(o.distance(x).min()) for o in field.obstacles)
    return path, field.metric.length(torch.as_tensor(path, dtype=torch.float32)), clearance


def start_geodesics(field, z0: np.ndarray, frame, weight: float, points: int = 12, iterations: int = 80):
    """Per start code (B, d), the geodesic to the target's code on each side of the obstacle
    set (initial paths as :func:`side_geodesic`, ``frame`` = (z, v, w, R)), all starts at once:
    ``riemann.geodesic`` on the summed energy of the batch of polylines (each start's own
    energy; Adam acts per coordinate). The side kept per start: the shorter under the field's
    own metric among those that clear every sphere (the shorter of both if neither does).
    Returns (paths (B, points + 1, d), sides (B,) of ±1, clears (B,) bool)."""
    z, v, w, R = frame
    zt = field.skill.encode(field.skill.target)
    heavy = weighted_metric(field, weight)
    B, d = z0.shape

    def energy(path):                              # (points + 1, B, d) → Σ_b E_b
        dz = path[1:] - path[:-1]
        M = heavy.metric((0.5 * (path[1:] + path[:-1])).reshape(-1, d)).reshape(*dz.shape, d)
        return len(dz) * torch.einsum("nbi,nbij,nbj->", dz, M, dz)

    out = {}
    for side in (1.0, -1.0):
        via = [z + 1.8 * R * side * w, z + R * (1.5 * v + 1.8 * side * w)]
        init = np.stack([resample(np.stack([a, *via, zt]), points + 1) for a in z0], axis=1)
        path = geodesic(energy, z0, np.tile(zt, (B, 1)), points=points, iterations=iterations, initial=init)
        pt = torch.as_tensor(path, dtype=torch.float32)
        dz = pt[1:] - pt[:-1]
        with torch.no_grad():
            M = field.metric.metric((0.5 * (pt[1:] + pt[:-1])).reshape(-1, d)).reshape(*dz.shape, d)
        length = torch.sqrt(torch.einsum("nbi,nbij,nbj->nb", dz, M, dz).clamp_min(0)).sum(0).numpy()
        fine = np.stack([resample(path[:, b], 4 * points) for b in range(B)])
        x = field.skill.decode(fine.reshape(-1, d))[:, :3]
        clear = (np.min([o.distance(x) for o in field.obstacles], axis=0).reshape(B, -1).min(axis=1) > 0)
        out[side] = (np.transpose(path, (1, 0, 2)), length, clear)
    (pl, ll, cl), (pr, lr, cr) = out[1.0], out[-1.0]
    left = np.where(cl == cr, ll <= lr, cl)
    return np.where(left[:, None, None], pl, pr), np.where(left, 1.0, -1.0), np.where(left, cl, cr)
