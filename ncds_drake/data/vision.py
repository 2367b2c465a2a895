"""The vision grasp-and-drop set: camera snapshots of a soft object and pose demonstrations.

The stand-in for the paper's vision-conditioned skill ("a soft object at three table
positions, a camera captures an image of the scene; 50 snapshots per position; grasp
and drop demonstrations"), rendered and solved in Drake by
``python -m ncds_drake.systems.generators.vision_set`` and shipped as ``models/demos/vision_grasp.npz``.
This loader needs numpy only.

* ``images`` (N, H, W, 3) uint8 RGB, ``labels`` (N,) the object's position 0..K−1;
* grasp demos of position k end at its grasp pose, drop demos start there and end at one
  common drop pose. States are the ``full_pose`` state x = [p_WE − c_W (m); r (rad)],
  r = Log(R_WE R_homeᵀ), c_W = (0.45, 0, 0.35) m, R_home hand-down (``ncds_drake.systems.pose``).
"""

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ncds_drake.data.dataset import Dataset
from ncds_drake.errors import NCDSError
from ncds_drake.files import read_npz

FORMAT = "ncds-drake-vision-grasp"
VERSION = 1
REGENERATE = "python -m ncds_drake.systems.generators.vision_set"
UNITS = "m, rad"
TASKS = ("grasp", "drop")
_DEMO_KEYS = ("x", "xdot", "t", "lengths", "labels", "q")


def default_path() -> Path:
    """``models/demos/vision_grasp.npz`` in the repository (beside ``models/package.xml``)."""
    return Path(__file__).resolve().parents[2] / "models" / "demos" / "vision_grasp.npz"


def _error(path, reason: str) -> NCDSError:
    return NCDSError(f"{path}: {reason}; regenerate it with `{REGENERATE}`")


def _check_demos(path, d: dict, task: str, n_tasks: int) -> None:
    x, xdot, t, q = (d[f"{task}_{key}"] for key in ("x", "xdot", "t", "q"))
    lengths, labels = d[f"{task}_lengths"], d[f"{task}_labels"]
    n = len(t)
    if (x.shape != (n, 6) or xdot.shape != (n, 6) or t.shape != (n,) or q.shape != (n, 7)
            or lengths.ndim != 1 or labels.shape != lengths.shape):
        raise _error(path, f"{task} demos of inconsistent shapes (expected {task}_x, {task}_xdot (N, 6), "
                           f"{task}_q (N, 7), {task}_t (N,), {task}_lengths and {task}_labels (M,))")
    if np.any(lengths < 2) or lengths.sum() != n:
        raise _error(path, f"{task}_lengths must be >= 2 each and sum to the {n} samples")
    if np.any(labels < 0) or np.any(labels >= n_tasks) or len(np.unique(labels)) != n_tasks:
        raise _error(path, f"{task}_labels must cover every position 0..{n_tasks - 1} and nothing else")


def read_vision_set(path=None) -> dict:
    """The npz's arrays, checked for format, version, shapes and finiteness (NCDSError naming the file)."""
    path = Path(default_path() if path is None else path)
    d = read_npz(path, FORMAT, VERSION, "vision grasp set", _error, "vision set")
    required = ["images", "labels", "object_xy", "object_yaw", "colours", "positions_W", "grasp_targets",
                "drop_target", "camera_X_WC", "camera_fov_y"] + [f"{task}_{key}" for task in TASKS
                                                                 for key in _DEMO_KEYS]
    missing = [key for key in required if key not in d]
    if missing:
        raise _error(path, f"arrays missing: {', '.join(missing)}")
    images, labels = d["images"], d["labels"]
    if images.ndim != 4 or images.shape[3] != 3 or images.dtype != np.uint8:
        raise _error(path, f"images must be (N, H, W, 3) uint8, got {images.shape} {images.dtype}")
    n = len(images)
    k = len(d["positions_W"])
    if (labels.shape != (n,) or d["object_xy"].shape != (n, 2) or d["object_yaw"].shape != (n,)
            or d["colours"].shape != (n, 4) or d["positions_W"].shape != (k, 3) or k < 1
            or d["grasp_targets"].shape != (k, 6) or d["drop_target"].shape != (6,)
            or d["camera_X_WC"].shape != (4, 4) or d["camera_fov_y"].shape != ()):
        raise _error(path, "arrays of inconsistent shapes (expected labels (N,), object_xy (N, 2), object_yaw "
                           "(N,), colours (N, 4), positions_W (K, 3), grasp_targets (K, 6), drop_target (6,), "
                           "camera_X_WC (4, 4), camera_fov_y ())")
    d["labels"] = labels = labels.astype(np.int64)
    if np.any(labels < 0) or np.any(labels >= k) or len(np.unique(labels)) != k:
        raise _error(path, f"labels must cover every position 0..{k - 1} and nothing else")
    for task in TASKS:
        d[f"{task}_lengths"] = d[f"{task}_lengths"].astype(np.int64)
        d[f"{task}_labels"] = d[f"{task}_labels"].astype(np.int64)
        _check_demos(path, d, task, k)
    floats = [key for key in required if key not in ("images", "labels") and not key.endswith(("_lengths", "_labels"))]
    if not all(np.all(np.isfinite(d[key])) for key in floats):
        raise _error(path, "contains NaN or inf")
    return d


def _split(d: dict, task: str, key: str) -> list[np.ndarray]:
    return np.split(d[f"{task}_{key}"], np.cumsum(d[f"{task}_lengths"])[:-1])


def _datasets(d: dict, task: str, n_tasks: int) -> list[Dataset]:
    x, xdot, t = (_split(d, task, key) for key in ("x", "xdot", "t"))
    labels = d[f"{task}_labels"]
    out = []
    for k in range(n_tasks):
        pick = np.flatnonzero(labels == k)
        target = d["grasp_targets"][k] if task == "grasp" else d["drop_target"]
        out.append(Dataset(f"vision-{task}:{k}", [x[i] for i in pick], [xdot[i] for i in pick],
                           [t[i] for i in pick], target.copy(), units=UNITS, orientation=(3,)))
    return out


@dataclass
class VisionSet:
    """Snapshots with their object positions and, per position k, the grasp and drop demos."""

    images: np.ndarray        # (N, H, W, 3) uint8 RGB
    labels: np.ndarray        # (N,) int64 in 0..K-1
    object_xy: np.ndarray     # (N, 2) actual object centres, world [m]
    positions_W: np.ndarray   # (K, 3) nominal grasp TCP positions, world [m]
    grasp: list               # K Datasets "vision-grasp:k": start poses → grasp pose k (target)
    drop: list                # K Datasets "vision-drop:k": grasp pose k → the common drop pose (target)
    camera: dict              # {"X_WC": (4, 4), "fov_y": float [rad], "size": (W, H)}

    @property
    def n_tasks(self) -> int:
        """K, the number of object positions."""
        return len(self.positions_W)


def load_vision_set(path=None) -> VisionSet:
    """The bundled (or given) vision set as images, labels and per-position pose :class:`Dataset` s."""
    d = read_vision_set(path)
    k = len(d["positions_W"])
    height, width = d["images"].shape[1:3]
    camera = {"X_WC": d["camera_X_WC"].copy(), "fov_y": float(d["camera_fov_y"]), "size": (int(width), int(height))}
    return VisionSet(d["images"], d["labels"], d["object_xy"], d["positions_W"], _datasets(d, "grasp", k),
                     _datasets(d, "drop", k), camera)
