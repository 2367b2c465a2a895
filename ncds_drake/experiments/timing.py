"""Time of one velocity query, with and without the VAE (paper Table time_comp).

Timing depends on the architecture only, so the models are the defaults the CLI trains
(latent: the paper's injective flow and a 2-D latent NCDS of 256×256; ambient: NCDS
256×256), freshly initialised on each dataset's coordinates. A latent skill is timed
eagerly and compiled with ``torch.compile`` (its compile time is reported too).
"""

import time
from dataclasses import asdict

import numpy as np
import torch

from ncds_drake.data import Scaling, load_dataset
from ncds_drake.fields.build import build_field
from ncds_drake.fields.config import FieldConfig
from ncds_drake.latent.vae import LatentVAE, VAEConfig, fit_normalisation
from ncds_drake.skills.latent import LatentSkill
from ncds_drake.skills.plain import Skill
from ncds_drake.training.latent import default_transition_rate, latent_dataset

PAPER_MS = {(0, 2): 1.23, (0, 8): 40.9, (2, 8): 20.2, (2, 44): 121.0}
TARGET_MS = {(2, 8): 1.0, (2, 44): 6.0}
CASES = [(0, "lasa:Angle"), (0, "lasa8d"), (0, "lasa44"), (2, "pose"), (2, "panda-v"), (2, "lasa8d"),
         (2, "lasa44")]


def per_call_ms(fn, repeats: int) -> float:
    """Median milliseconds per call, after a warm-up."""
    for _ in range(min(20, repeats)):
        fn()
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return 1e3 * float(np.median(times))


def initialised_skill(ds) -> Skill:
    scaling = Scaling.fit(ds)
    target = torch.as_tensor(scaling.to_model(ds.target), dtype=torch.float32)
    return Skill(build_field(FieldConfig(dim=ds.dim), target=target), scaling, ds, {})


def initialised_latent_skill(ds, latent_dim: int) -> LatentSkill:
    x, _ = ds.stacked()
    center, scale = fit_normalisation(x, ds.orientation)
    vae = LatentVAE(VAEConfig(dim=ds.dim, latent_dim=latent_dim, orientation=ds.orientation, center=center,
                              scale=scale)).eval()
    zs = latent_dataset(vae, ds)
    return LatentSkill(vae, initialised_skill(zs), ds, {}, {"rate": default_transition_rate(ds), "tolerance": 1e-3})


def time_task(task, repeats: int = 300) -> dict:
    """Milliseconds per single-state query (eager, and compiled for a latent skill)."""
    torch.set_num_threads(1)
    ds = load_dataset(task.data)
    x = ds.positions[0][len(ds.positions[0]) // 3]
    skill = initialised_latent_skill(ds, task.latent_dim) if task.latent_dim else initialised_skill(ds)
    repeats = 10 if task.quick else repeats
    out = {**asdict(task), "dim": ds.dim, "eager_ms": per_call_ms(lambda: skill.velocity(x), repeats)}
    if task.latent_dim and not task.quick:
        start = time.perf_counter()
        skill.compile()
        out["compile_seconds"] = time.perf_counter() - start
        out["compiled_ms"] = per_call_ms(lambda: skill.velocity(x), repeats)
    return out
