"""One sweep task: train a variant on a dataset with a seed, then measure it."""

import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import torch

from ncds_drake.audit import AuditConfig, audit_skill
from ncds_drake.data import load_dataset
from ncds_drake.evaluation import EvalConfig, evaluate
from ncds_drake.ncds import NCDSConfig
from ncds_drake.train import TrainConfig, train_skill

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


def run_task(task: Task) -> dict:
    """Train and measure: accuracy, time inside the demo region, designed and realized contraction."""
    if task.latent_dim:
        from ncds_drake.experiments.latent_task import run_latent_task
        return run_latent_task(task)
    start = time.perf_counter()
    ds = load_dataset(task.data)
    model = {**EXPERIMENT_MODEL, **task.model, **(QUICK_MODEL if task.quick else {})}
    train = {"seed": task.seed, "progress": False, **EXPERIMENT_TRAIN, **(QUICK_TRAIN if task.quick else {})}
    skill = train_skill(ds, NCDSConfig(dim=ds.dim, **model), TrainConfig(**train))
    ev = evaluate(skill, EvalConfig(curves=16 if task.quick else 100, steps=100 if task.quick else 1000,
                                    jacobian_grid=64 if task.quick else 400))
    if task.save_to:
        skill.save(skill_path(task))
    audit = audit_skill(skill, AuditConfig(grid=8 if task.quick else 40, samples=50 if task.quick else 1000))
    with torch.no_grad():
        eps = skill.model.epsilon(torch.zeros(1, ds.dim)).reshape(-1, ds.dim)[0].tolist()
    c = ev["contraction"]
    return {**asdict(task), "dim": ds.dim, "train_seconds": skill.metadata["training_seconds"],
            "final_loss": skill.metadata["final_loss"],
            "paper_dtwd": ev["accuracy"]["paper_dtwd_mean"],
            "time_inside": ev.get("time_inside", {}).get("per_curve"),
            "time_outside_mean": ev.get("time_inside", {}).get("outside_mean"),
            "steps": ev["config"]["steps"],
            "designed_rate_max": c["designed_rate_max"], "designed_spread_max": c["designed_spread_max"],
            "realized_rate_max": c["realized_rate_max"], "realized_spread_max": c["realized_spread_max"],
            "realized_violation_fraction": audit["violation_fraction"], "audit_points": audit["points"],
            "audit_max_eigenvalue": audit["max_eigenvalue"], "audit_metric": audit["metric"],
            "pairs_that_separate": ev["nearby"]["pairs_that_ever_separate"],
            "epsilon_at_target": eps, "seconds": time.perf_counter() - start}
