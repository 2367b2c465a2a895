"""Meshcat: demonstrations on the table, the field's arrows, the target, the TCP trace,
and a standalone replay file (``Meshcat.StaticHtml``).

A Meshcat recording keeps transforms and properties only, so every object is created up
front and the trace appears in the replay by switching the visibility of its segments.
"""

from pathlib import Path

import numpy as np
from pydrake.geometry import Rgba, Sphere
from pydrake.math import RigidTransform

from ncds_drake.evaluation.metrics import enlarge
from ncds_drake.files import atomic_write
from ncds_drake.systems.table_map import TableMap

ROOT = "/ncds"
LIFT = 0.001  # draw lines just above the table so they are not hidden in it


def _on_table(table_map: TableMap, x) -> np.ndarray:
    p = table_map.to_world(x)
    p[..., 2] = table_map.table_z + LIFT
    return p


def draw_demos(meshcat, skill, table_map: TableMap) -> None:
    for i, demo in enumerate(skill.dataset.positions):
        meshcat.SetLine(f"{ROOT}/demos/{i}", _on_table(table_map, demo).T, 2.0, Rgba(0.05, 0.05, 0.05, 1))
    meshcat.SetObject(f"{ROOT}/target", Sphere(0.006), Rgba(0.85, 0.1, 0.1, 1))
    meshcat.SetTransform(f"{ROOT}/target", RigidTransform(_on_table(table_map, skill.target)))


def draw_field(meshcat, skill, table_map: TableMap, n: int = 18, box_enlarge: float = 0.5) -> None:
    """Arrows of the field's direction on an n×n grid; length grows with the speed."""
    lo, hi = enlarge(*skill.dataset.bounds(), box_enlarge)
    gx, gy = np.meshgrid(np.linspace(lo[0], hi[0], n), np.linspace(lo[1], hi[1], n))
    x = np.stack([gx.ravel(), gy.ravel()], axis=1)
    v = skill.velocity(x)
    speed = np.linalg.norm(v, axis=1, keepdims=True)
    cell = float(np.max(hi - lo)) / n
    tip = x + 0.8 * cell * v / np.maximum(speed, 1e-12) * np.sqrt(speed / speed.max())
    meshcat.SetLineSegments(f"{ROOT}/field", _on_table(table_map, x).T, _on_table(table_map, tip).T,
                            1.0, Rgba(0.55, 0.55, 0.55, 1))


def draw_planar(meshcat, skill, table_map: TableMap) -> None:
    """A planar skill on the table: its demonstrations, target and field arrows, the camera
    framed on the drawing."""
    meshcat.Delete(ROOT)
    lo, hi = (table_map.to_world(c) for c in enlarge(*skill.dataset.bounds(), 0.5))
    centre = 0.5 * (lo + hi)
    span = float(np.max(np.abs(hi - lo)))
    meshcat.SetCameraPose(centre + np.array([-0.3, 1.4, 1.3]) * span, centre)   # from the side, the hand beside the drawing
    draw_demos(meshcat, skill, table_map)
    draw_field(meshcat, skill, table_map)


def draw_paths(meshcat, demos_W: list, target_W, camera_at=None) -> None:
    """Demonstrations as world paths (T, 3) and the target as a red dot (pose and joint skills)."""
    meshcat.Delete(ROOT)
    for i, path in enumerate(demos_W):
        meshcat.SetLine(f"{ROOT}/demos/{i}", np.ascontiguousarray(np.asarray(path).T), 2.0, Rgba(0.05, 0.05, 0.05, 1))
    meshcat.SetObject(f"{ROOT}/target", Sphere(0.006), Rgba(0.85, 0.1, 0.1, 1))
    meshcat.SetTransform(f"{ROOT}/target", RigidTransform(np.asarray(target_W, dtype=float)))
    centre = np.mean(np.concatenate(demos_W), axis=0) if camera_at is None else np.asarray(camera_at)
    meshcat.SetCameraPose(centre + np.array([0.6, -0.8, 0.45]), centre)


def draw_trace(meshcat, times: np.ndarray, positions: np.ndarray, segments: int = 100) -> None:
    """The TCP trace, revealed over time in a recording (call while recording)."""
    chunks = np.array_split(np.arange(len(times)), segments)
    for k, idx in enumerate(chunks):
        if len(idx) == 0:
            continue
        idx = np.r_[max(idx[0] - 1, 0), idx]
        path = f"{ROOT}/trace/{k}"
        meshcat.SetLine(path, np.ascontiguousarray(positions[idx].T), 3.0, Rgba(0.1, 0.35, 0.9, 1))
        meshcat.SetProperty(path, "visible", False, time_in_recording=0.0)
        meshcat.SetProperty(path, "visible", True, time_in_recording=float(times[idx[-1]]))


def save_replay(meshcat, path) -> Path:
    """Write the standalone replay HTML atomically (opens without a server)."""
    html = meshcat.StaticHtml()
    return atomic_write(path, lambda f: f.write(html))
