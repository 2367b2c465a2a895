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
        starts = self.orientation
        if any(i < 0 or i + 3 > D for i in starts) or any(b - a < 3 for a, b in zip(starts, starts[1:])):
            raise NCDSError(f"dataset {self.name!r}: orientation holds the start of each rotation-vector triple, "
                            f"increasing, non-overlapping and within the {D} coordinates; got {list(starts)}")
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


def preprocess(dataset: Dataset, drop_first: int = 10, min_speed: float = 0.01, end_speed: float = 0.0,
               align_tolerance: float | None = None, labels: list[str] | None = None, log=None) -> Dataset:
    """The paper's preprocessing: only the target has zero velocity, all demos end at one target.

    Drops the first ``drop_first`` samples of each demonstration and then any further
    leading samples slower than ``min_speed`` × the demonstration's peak speed; with
    ``end_speed`` > 0, also the still end (trailing samples slower than ``end_speed`` × the
    peak), keeping the first of them, where the demonstration arrived. Shifts each
    demonstration so that its last sample is the common target (the mean of the end
    points) and sets the velocity there to zero. With ``align_tolerance``, a demonstration
    ending farther than that fraction of the demos' extent (their bounding box's diagonal)
    from the target is an error rather than a shift. LASA uses the defaults; user files
    (``prepare.py``) pass their options, name each demo by ``labels`` in errors and print
    one ``data: ...`` line per step to ``log``.
    """
    name = lambda i: labels[i] if labels else f"demo {i}"  # noqa: E731
    cuts = []
    for i, (p, v) in enumerate(zip(dataset.positions, dataset.velocities)):
        speed = np.linalg.norm(v, axis=1)
        start = drop_first
        while start < len(p) - 1 and speed[start] < min_speed * speed.max():
            start += 1
        if len(p) - start < 2:
            raise NCDSError(f"dataset {dataset.name!r}, {name(i)}: fewer than 2 samples remain "
                            f"after dropping the first {start}")
        stop = len(p)
        while stop - start > 2 and max(speed[stop - 1], speed[stop - 2]) < end_speed * speed.max():
            stop -= 1
        cuts.append((start, stop))
    ends = [p[stop - 1] for p, (_, stop) in zip(dataset.positions, cuts)]
    target = np.mean(ends, axis=0)
    gaps = [float(np.linalg.norm(end - target)) for end in ends]
    extent = None
    if align_tolerance is not None or log is not None:
        kept = np.concatenate([p[start:stop] for p, (start, stop) in zip(dataset.positions, cuts)])
        extent = float(np.linalg.norm(kept.max(axis=0) - kept.min(axis=0)))
    if align_tolerance is not None:
        i = int(np.argmax(gaps))
        if gaps[i] > align_tolerance * extent:
            raise NCDSError(f"dataset {dataset.name!r}, {name(i)}: ends {gaps[i]:.4g} {dataset.units} from the demos' "
                            f"mean end point, beyond the tolerance {align_tolerance * extent:.4g} "
                            f"({100 * align_tolerance:g}% of their extent {extent:.4g}); the demonstrations must "
                            "end at one target")
    positions, velocities, times = [], [], []
    for p, v, t, (start, stop) in zip(dataset.positions, dataset.velocities, dataset.times, cuts):
        p = p[start:stop] + (target - p[stop - 1])
        v = v[start:stop].copy()
        v[-1] = 0.0
        positions.append(p)
        velocities.append(v)
        times.append(t[start:stop] - t[start])
    if log is not None:
        _log_preprocess(log, dataset, drop_first, min_speed, end_speed, align_tolerance, cuts, gaps, target, extent)
    return Dataset(dataset.name, positions, velocities, times, target, dataset.units, dataset.orientation)


def _span(values, fmt: str = "d") -> str:
    """'3' or '3-12': the range of a per-demo number."""
    lo, hi = format(min(values), fmt), format(max(values), fmt)
    return lo if lo == hi else f"{lo}-{hi}"


def _log_preprocess(log, dataset, drop_first, min_speed, end_speed, align_tolerance, cuts, gaps, target,
                    extent) -> None:
    if drop_first:
        log(f"data: dropped the first {drop_first} samples of each demo")
    if min_speed > 0:
        log(f"data: trimmed still start (speed < {100 * min_speed:g}% of peak): "
            f"{_span([start - drop_first for start, _ in cuts])} samples per demo")
    if end_speed > 0:
        log(f"data: trimmed still end (speed < {100 * end_speed:g}% of peak; the arrival sample kept): "
            f"{_span([len(p) - stop for p, (_, stop) in zip(dataset.positions, cuts)])} samples per demo")
    check = "" if align_tolerance is None else \
        f", within the tolerance {align_tolerance * extent:.3g} ({100 * align_tolerance:g}% of the demos' extent)"
    log(f"data: end points aligned on their mean [{', '.join(f'{c:.4g}' for c in target)}]: each demo moved by "
        f"{_span(gaps, '.3g')} {dataset.units}{check}; velocity 0 there")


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
