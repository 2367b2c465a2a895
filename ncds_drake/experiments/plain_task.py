"""One plain sweep task: train a field variant on a dataset with a seed, then measure it."""

import time
from dataclasses import asdict

import torch

from ncds_drake.data import load_dataset
from ncds_drake.evaluation.audit import AuditConfig, audit_skill
from ncds_drake.evaluation.evaluate import EvalConfig, evaluate
from ncds_drake.experiments.task import EXPERIMENT_MODEL, EXPERIMENT_TRAIN, QUICK_MODEL, QUICK_TRAIN, Task, skill_path
from ncds_drake.fields.config import FieldConfig, default_config
from ncds_drake.training.loop import TrainConfig
from ncds_drake.training.plain import train_skill


def run_plain_task(task: Task) -> dict:
    """Train and measure: accuracy, time inside the demo region, designed and realized contraction."""
    start = time.perf_counter()
    ds = load_dataset(task.data)
    model = {**EXPERIMENT_MODEL, **task.model, **(QUICK_MODEL if task.quick else {})}
    train = {"seed": task.seed, "progress": False, **EXPERIMENT_TRAIN, **(QUICK_TRAIN if task.quick else {})}
    config = default_config(ds, **model) if model.get("model") == "metric" else FieldConfig(dim=ds.dim, **model)
    skill = train_skill(ds, config, TrainConfig(**train))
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
