"""The ``Dataset`` type every skill is learned from, and its preprocessing.

A dataset is a list of demonstrations, each a trajectory of states (T_i, D) with its
velocities and sample times, ending at one common target. Later datasets (robot poses,
joint trajectories, conditions) extend this type.
"""

from dataclasses import dataclass

import numpy as np

from ncds_drake.errors import NCDSError


@dataclass
class Dataset:
    """Demonstrations: ``positions[i]`` and ``velocities[i]`` are (T_i, D), ``times[i]`` (T_i,)."""

    name: str
    positions: list[np.ndarray]
    velocities: list[np.ndarray]
    times: list[np.ndarray]
    target: np.ndarray
    units: str = "unitless"
    orientation: tuple[int, ...] = ()   # start index of each rotation-vector triple (rad, first cover)

    def __post_init__(self):
        self.orientation = tuple(int(i) for i in np.asarray(self.orientation).reshape(-1))
        if not self.positions:
            raise NCDSError(f"dataset {self.name!r} has no demonstrations")
        self.positions = [np.asarray(p, dtype=np.float64) for p in self.positions]
        self.velocities = [np.asarray(v, dtype=np.float64) for v in self.velocities]
        self.times = [np.asarray(t, dtype=np.float64).reshape(-1) for t in self.times]
        self.target = np.asarray(self.target, dtype=np.float64).reshape(-1)
        D = self.target.shape[0]
        if not (len(self.positions) == len(self.velocities) == len(self.times)):
            raise NCDSError(f"dataset {self.name!r}: positions, velocities and times differ in count")
        for i, (p, v, t) in enumerate(zip(self.positions, self.velocities, self.times)):
            if p.ndim != 2 or p.shape[1] != D or v.shape != p.shape or t.shape != (p.shape[0],):
                raise NCDSError(f"dataset {self.name!r}, demo {i}: expected positions and velocities "
                                f"of shape (T, {D}) and times (T,), got {p.shape}, {v.shape}, {t.shape}")
            if p.shape[0] < 2:
                raise NCDSError(f"dataset {self.name!r}, demo {i} has {p.shape[0]} sample(s); "
                                "a demonstration needs at least 2")
            if not (np.all(np.isfinite(p)) and np.all(np.isfinite(v)) and np.all(np.isfinite(t))):
                raise NCDSError(f"dataset {self.name!r}, demo {i} contains NaN or inf")
            if np.any(np.diff(t) <= 0):
                raise NCDSError(f"dataset {self.name!r}, demo {i}: times must increase strictly")

    @property
    def dim(self) -> int:
        return int(self.target.shape[0])

    @property
    def n_demos(self) -> int:
        return len(self.positions)

    @property
    def dt(self) -> float:
        """The mean sampling interval over all demonstrations."""
        return float(np.mean(np.concatenate([np.diff(t) for t in self.times])))

    def stacked(self) -> tuple[np.ndarray, np.ndarray]:
        """All samples as (N, D) positions and (N, D) velocities."""
        return np.concatenate(self.positions), np.concatenate(self.velocities)

    def duration(self) -> float:
        """The demonstrations' mean duration [s]."""
        return float(np.mean([t[-1] - t[0] for t in self.times]))

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Lower and upper corners of the demonstrations' bounding box."""
        x = np.concatenate(self.positions)
        return x.min(axis=0), x.max(axis=0)

    def to_arrays(self) -> dict:
        """Flat arrays for the skill file (loadable with ``weights_only=True``)."""
        return {"name": self.name, "units": self.units, "target": self.target,
                "lengths": np.array([len(p) for p in self.positions]),
                "positions": np.concatenate(self.positions),
                "velocities": np.concatenate(self.velocities),
                "times": np.concatenate(self.times), "orientation": np.array(self.orientation, dtype=np.int64)}

    @classmethod
    def from_arrays(cls, d: dict) -> "Dataset":
        cuts = np.cumsum(np.asarray(d["lengths"]))[:-1]
        split = lambda a: np.split(np.asarray(a), cuts)  # noqa: E731
        return cls(name=str(d["name"]), units=str(d["units"]), target=np.asarray(d["target"]),
                   positions=split(d["positions"]), velocities=split(d["velocities"]),
                   times=split(d["times"]), orientation=tuple(np.asarray(d.get("orientation", ())).tolist()))


def preprocess(dataset: Dataset, drop_first: int = 10, min_speed: float = 0.01) -> Dataset:
    """The paper's preprocessing: only the target has zero velocity, all demos end at one target.

    Drops the first ``drop_first`` samples of each demonstration and then any further
    leading samples slower than ``min_speed`` × the demonstration's peak speed; shifts each
    demonstration so that its last sample is the common target (the mean of the end
    points) and sets the velocity there to zero.
    """
    target = np.mean([p[-1] for p in dataset.positions], axis=0)
    positions, velocities, times = [], [], []
    for i, (p, v, t) in enumerate(zip(dataset.positions, dataset.velocities, dataset.times)):
        speed = np.linalg.norm(v, axis=1)
        start = drop_first
        while start < len(p) - 1 and speed[start] < min_speed * speed.max():
            start += 1
        if len(p) - start < 2:
            raise NCDSError(f"dataset {dataset.name!r}, demo {i}: fewer than 2 samples remain "
                            f"after dropping the first {start}")
        p = p[start:] + (target - p[-1])
        v = v[start:].copy()
        v[-1] = 0.0
        positions.append(p)
        velocities.append(v)
        times.append(t[start:] - t[start])
    return Dataset(dataset.name, positions, velocities, times, target, dataset.units, dataset.orientation)


@dataclass
class Scaling:
    """Model coordinates y = (x − center) / scale; velocities ẏ = ẋ / scale.

    A shift and one scalar scale leave the Jacobian unchanged (∂ẏ/∂y = ∂ẋ/∂x), so the
    contraction of the field is the same in both coordinates.
    """

    center: np.ndarray
    scale: float

    @classmethod
    def fit(cls, dataset: Dataset) -> "Scaling":
        x, _ = dataset.stacked()
        return cls(dataset.target.copy(), float(np.abs(x - dataset.target).max()) or 1.0)

    @classmethod
    def identity(cls, dim: int) -> "Scaling":
        return cls(np.zeros(dim), 1.0)

    def to_model(self, x: np.ndarray) -> np.ndarray:
        return (x - self.center) / self.scale

    def from_model(self, y: np.ndarray) -> np.ndarray:
        return y * self.scale + self.center
