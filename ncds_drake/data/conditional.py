"""Conditional datasets: one set of demonstrations per task, and the condition naming it.

A :class:`ConditionalDataset` holds K tasks (each a :class:`Dataset` with its own target)
and what conditions them: a vector per task (``vector``), the task index itself
(``label``), or camera images with their task labels (``image``). The LASA sets of the
paper's Fig. conditional_toy_example:

- ``shape``: Angle and Line with the condition 0.0 and 1.0 (panels a–b); LASA shapes all
  end at the origin, so the equilibrium is common;
- ``target``: one shape's demonstrations translated so they end at each target of a grid,
  the condition being the target [x*, y*] itself (panels c–d), so x*(ϖ) = ϖ;
- ``shape-target``: both in one network, ϖ = [s, x*, y*].
"""

from dataclasses import dataclass, field

import numpy as np

from ncds_drake.data.dataset import Dataset, preprocess
from ncds_drake.data.lasa import load_lasa
from ncds_drake.errors import NCDSError

# The trained targets of the ``target`` set, LASA mm: a 3 × 3 grid.
TARGET_GRID = tuple((float(x), float(y)) for y in (-10.0, 0.0, 10.0) for x in (-10.0, 0.0, 10.0))
LASA_SETS = ("shape", "target", "shape-target")
VISION_MIN_SPEED = 0.05   # vision demos: leading samples slower than this share of the peak speed are dropped


@dataclass
class ConditionalDataset:
    """K tasks and their conditions (see the module docstring)."""

    name: str
    tasks: list[Dataset]
    kind: str                                  # "vector", "label" or "image"
    conditions: np.ndarray | None = None       # (K, R) for "vector"
    task_names: list[str] = field(default_factory=list)
    images: np.ndarray | None = None           # (N, H, W, 3) uint8 for "image"
    image_labels: np.ndarray | None = None     # (N,) task of each image

    def __post_init__(self):
        K = len(self.tasks)
        if K < 1:
            raise NCDSError(f"conditional dataset {self.name!r} has no tasks")
        dims = {t.dim for t in self.tasks}
        units = {t.units for t in self.tasks}
        if len(dims) != 1 or len(units) != 1:
            raise NCDSError(f"conditional dataset {self.name!r}: every task needs the same dimension and "
                            f"units, got {sorted(dims)} and {sorted(units)}")
        self.task_names = list(self.task_names) or [t.name for t in self.tasks]
        if self.kind == "vector":
            c = np.asarray(self.conditions, dtype=np.float64)
            if c.ndim != 2 or len(c) != K or not np.all(np.isfinite(c)):
                raise NCDSError(f"conditional dataset {self.name!r}: expected one finite condition vector "
                                f"per task, shape ({K}, R); got {np.shape(self.conditions)}")
            self.conditions = c
        elif self.kind == "image":
            imgs, labels = np.asarray(self.images), np.asarray(self.image_labels)
            if imgs.dtype != np.uint8 or imgs.ndim != 4 or imgs.shape[-1] != 3 or labels.shape != (len(imgs),):
                raise NCDSError(f"conditional dataset {self.name!r}: images must be uint8 (N, H, W, 3) "
                                "with one task label each")
            if set(np.unique(labels).tolist()) != set(range(K)):
                raise NCDSError(f"conditional dataset {self.name!r}: every task needs images (labels 0..{K - 1})")
            self.images, self.image_labels = imgs, labels.astype(np.int64)
        elif self.kind != "label":
            raise NCDSError(f"unknown condition kind {self.kind!r}; expected vector, label or image")

    @property
    def dim(self) -> int:
        return self.tasks[0].dim

    @property
    def n_tasks(self) -> int:
        return len(self.tasks)

    @property
    def units(self) -> str:
        return self.tasks[0].units

    @property
    def targets(self) -> np.ndarray:
        """(K, D) each task's target."""
        return np.stack([t.target for t in self.tasks])

    def combined(self) -> Dataset:
        """All tasks' demonstrations as one Dataset (for scaling and bounds); its target is
        the mean of the task targets."""
        pos = [p for t in self.tasks for p in t.positions]
        vel = [v for t in self.tasks for v in t.velocities]
        times = [s for t in self.tasks for s in t.times]
        return Dataset(self.name, pos, vel, times, self.targets.mean(axis=0), self.units, self.tasks[0].orientation)

    def task_condition(self, k: int):
        """The raw condition of task k: its vector, or its label (images: label k)."""
        return self.conditions[k] if self.kind == "vector" else int(k)


def translated(dataset: Dataset, target, name: str) -> Dataset:
    """``dataset`` shifted so that every demonstration ends at ``target``."""
    shift = np.asarray(target, dtype=np.float64) - dataset.target
    return Dataset(name, [p + shift for p in dataset.positions], [v.copy() for v in dataset.velocities],
                   [t.copy() for t in dataset.times], dataset.target + shift, dataset.units)


def lasa_shape_conditioning(names=("Angle", "Line")) -> ConditionalDataset:
    """Shape conditioning: shape i has the condition i (0.0 Angle, 1.0 Line)."""
    tasks = [load_lasa(n) for n in names]
    return ConditionalDataset("lasa-shape:" + ",".join(names), tasks, "vector",
                              np.arange(len(tasks), dtype=np.float64)[:, None], list(names))


def lasa_target_conditioning(name: str = "Angle", targets=TARGET_GRID) -> ConditionalDataset:
    """Target conditioning: the shape translated to each target, ϖ = [x*, y*] (LASA mm)."""
    base = load_lasa(name)
    targets = np.asarray(targets, dtype=np.float64)
    tasks = [translated(base, t, f"{name}@({t[0]:g},{t[1]:g})") for t in targets]
    return ConditionalDataset(f"lasa-target:{name}", tasks, "vector", targets)


def lasa_shape_target_conditioning(names=("Angle", "Line"), targets=((-10.0, -10.0), (10.0, 10.0), (10.0, -10.0))):
    """Both at once: shape s at target (x*, y*), ϖ = [s, x*, y*]."""
    tasks, conds = [], []
    for s, n in enumerate(names):
        base = load_lasa(n)
        for t in targets:
            tasks.append(translated(base, t, f"{n}@({t[0]:g},{t[1]:g})"))
            conds.append([float(s), *t])
    return ConditionalDataset("lasa-shape-target:" + ",".join(names), tasks, "vector", np.array(conds))


def load_conditional(spec: str) -> ConditionalDataset:
    """``lasa-cond:shape``, ``lasa-cond:target`` or ``lasa-cond:shape-target``."""
    kind, _, rest = spec.partition(":")
    if kind == "lasa-cond" and rest in LASA_SETS:
        return {"shape": lasa_shape_conditioning, "target": lasa_target_conditioning,
                "shape-target": lasa_shape_target_conditioning}[rest]()
    if kind == "vision-grasp" and rest in ("grasp", "drop"):
        from ncds_drake.data.vision import load_vision_set
        vision = load_vision_set()
        # The paper's preprocessing: the demos start at rest (minimum jerk), and only the
        # target may have zero velocity, so the slow first samples are dropped.
        tasks = [preprocess(t, drop_first=0, min_speed=VISION_MIN_SPEED)
                 for t in (vision.grasp if rest == "grasp" else vision.drop)]
        return ConditionalDataset(f"vision-grasp:{rest}", list(tasks), "image", images=vision.images,
                                  image_labels=vision.labels, task_names=[f"position {k}" for k in range(len(tasks))])
    raise NCDSError(f"unknown conditional dataset {spec!r}; expected 'lasa-cond:shape', 'lasa-cond:target', "
                    "'lasa-cond:shape-target', 'vision-grasp:grasp' or 'vision-grasp:drop'")
