"""Training a plain skill: fit a velocity field to demonstrated velocities (paper Sec. NCDS, block B)."""

import time
from dataclasses import asdict

import torch

from ncds_drake.data.dataset import Dataset, Scaling
from ncds_drake.errors import NCDSError
from ncds_drake.fields.build import build_field
from ncds_drake.fields.config import FieldConfig, default_config
from ncds_drake.skills.plain import Skill
from ncds_drake.training.funnel import funnel_samples
from ncds_drake.training.loop import (
    NODE_SEGMENT,
    TrainConfig,
    demo_segments,
    fit,
    resolve_device,
    segment_loss,
    velocity_loss,
)


def train_skill(dataset: Dataset, model_config: FieldConfig | None = None,
                train_config: TrainConfig | None = None) -> Skill:
    """Learn a :class:`Skill` from a preprocessed dataset (paper Sec. NCDS, block B); without a
    ``model_config``, the certified default (``fields.config.default_config``)."""
    mcfg = model_config or default_config(dataset)
    cfg = (train_config or TrainConfig()).resolved(mcfg.model)
    if mcfg.dim != dataset.dim:
        raise NCDSError(f"model dimension {mcfg.dim} does not match the dataset's D={dataset.dim}")
    device = resolve_device(cfg.device)
    torch.manual_seed(cfg.seed)
    scaling = Scaling.fit(dataset) if cfg.scale else Scaling.identity(dataset.dim)
    to_t = lambda a: torch.as_tensor(a, dtype=torch.float32, device=device)  # noqa: E731
    model = build_field(mcfg, target=to_t(scaling.to_model(dataset.target))).to(device)
    if mcfg.model == "node":
        starts, paths, dt = demo_segments([scaling.to_model(p) for p in dataset.positions], dataset.times,
                                          NODE_SEGMENT, cfg.subsample)
        n, batch_loss = len(starts), segment_loss(model, to_t(starts), to_t(paths), to_t(dt))
    else:
        x, xdot = dataset.stacked()
        x, xdot = scaling.to_model(x[::cfg.subsample]), xdot[::cfg.subsample] / scaling.scale
        x, xdot = funnel_samples(x, xdot, cfg.funnel, cfg.funnel_rate, dataset.duration(), seed=cfg.seed)
        n, batch_loss = len(x), velocity_loss(model, to_t(x), to_t(xdot))
    history = fit(model, n, batch_loss, cfg)
    metadata = {"dataset": dataset.name, "units": dataset.units, "samples": int(n),
                "training_seconds": float(history["seconds"]), "final_loss": float(history["best_loss"]),
                "epochs": int(history["epochs"]), "loss_history": [float(v) for v in history["losses"]],
                "created": time.strftime("%Y-%m-%dT%H:%M:%S%z")}
    return Skill(model.cpu(), scaling, dataset, metadata, train_config=asdict(cfg))
