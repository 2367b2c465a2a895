"""One latent sweep task: train a latent NCDS (VAE + latent field) and measure it."""

import time
from dataclasses import asdict

import numpy as np

from ncds_drake.data import load_dataset
from ncds_drake.evaluation.audit import AuditConfig, audit_skill
from ncds_drake.evaluation.evaluate import accuracy
from ncds_drake.experiments.task import EXPERIMENT_MODEL, EXPERIMENT_TRAIN, QUICK_MODEL, QUICK_TRAIN, skill_path
from ncds_drake.fields.config import FieldConfig
from ncds_drake.training.latent import train_latent_skill
from ncds_drake.training.loop import TrainConfig

# The VAE trains for at most 240 s and the latent field for at most 150 s (the cap of the
# other experiments), so each task fits in 7 minutes on one core.
LATENT_VAE_TRAIN = {"epochs": 800, "subsample": 2, "patience": 200, "max_time": 240.0}
QUICK_VAE_TRAIN = {"epochs": 8, "subsample": 20}


def run_latent_task(task) -> dict:
    """Train through a ``task.latent_dim``-D latent space; accuracy in the ambient units,
    the decoder manifold's fit, and the audit of the latent field."""
    start = time.perf_counter()
    ds = load_dataset(task.data)
    model = {**EXPERIMENT_MODEL, **task.model, **(QUICK_MODEL if task.quick else {})}
    train = {"seed": task.seed, "progress": False, **EXPERIMENT_TRAIN, **(QUICK_TRAIN if task.quick else {})}
    vae = {"seed": task.seed, "progress": False, **LATENT_VAE_TRAIN, **(QUICK_VAE_TRAIN if task.quick else {})}
    skill = train_latent_skill(ds, task.latent_dim, FieldConfig(dim=task.latent_dim, **model), TrainConfig(**train),
                               vae_train=TrainConfig(**vae))
    acc = accuracy(skill)
    x, _ = ds.stacked()
    recon = np.linalg.norm(skill.decode(skill.encode(x)) - x, axis=1)
    audit = audit_skill(skill.latent, AuditConfig(grid=8 if task.quick else 40, samples=50 if task.quick else 1000))
    if task.save_to:
        skill.save(skill_path(task))
    return {**asdict(task), "dim": ds.dim, "units": ds.units, "paper_dtwd": acc["paper_dtwd_mean"],
            "dtw": acc["dtw_mean"], "final_distance_to_target": float(np.max(acc["final_distance_to_target"])),
            "reconstruction_mean": float(recon.mean()), "reconstruction_max": float(recon.max()),
            "manifold_tolerance": skill.manifold_tolerance, "train_seconds": skill.metadata["training_seconds"],
            "vae_seconds": skill.metadata["vae_seconds"], "vae_epochs": skill.metadata["vae_epochs"],
            "latent_violation_fraction": audit["violation_fraction"],
            "latent_audit_max_eigenvalue": audit["max_eigenvalue"], "seconds": time.perf_counter() - start}
