"""One sweep task: train a variant on a dataset with a seed, then measure it."""

from dataclasses import dataclass, field
from pathlib import Path

# Every experiment uses the paper's learned anchor (x0, ẋ0 trained) unless a variant says
# otherwise, and bounds training at 150 s so that each experiment fits in 30 minutes on two
# cores (no task of the full runs in docs/results reached it; the longest took 143 s).
EXPERIMENT_MODEL = {"anchor": "learned"}
EXPERIMENT_TRAIN = {"max_time": 150.0}
QUICK_MODEL = {"hidden": (32, 32)}
QUICK_TRAIN = {"epochs": 8, "subsample": 20}


@dataclass
class Task:
    """A picklable description of one run (sent to worker processes or Ray)."""

    data: str
    variant: str
    model: dict = field(default_factory=dict)
    seed: int = 0
    quick: bool = False
    save_to: str = ""      # a folder: keep the trained skill there (for figures)
    latent_dim: int = 0    # > 0: a latent NCDS through a VAE (``latent_task.py``)


def skill_path(task: Task) -> Path:
    name = f"{task.variant}-{task.data.split(':')[-1].replace(',', '+')}-seed{task.seed}.skill"
    return Path(task.save_to) / name
