"""Training a latent skill (paper Algorithm Training): the VAE, the encoded demonstrations, the latent field."""

import copy
import time
from dataclasses import asdict

import numpy as np
import torch

from ncds_drake.data.dataset import Dataset
from ncds_drake.fields.config import FieldConfig, default_config
from ncds_drake.latent.sheet import TargetSheet
from ncds_drake.latent.vae import LatentVAE, VAEConfig, check_first_cover, fit_normalisation
from ncds_drake.safety.riemann import fit_decoder_variance
from ncds_drake.skills.latent import LatentSkill
from ncds_drake.training.loop import TrainConfig, fit
from ncds_drake.training.plain import train_skill


def train_vae(dataset: Dataset, vae_config, cfg: TrainConfig):
    """Fit the latent model's VAE by maximising the ELBO (paper Algorithm Training, line 5)."""
    cfg = cfg.resolved("ncds")
    torch.manual_seed(cfg.seed)
    x, _ = dataset.stacked()
    x = torch.as_tensor(x[::cfg.subsample], dtype=torch.float32)
    vae = LatentVAE(vae_config)
    generator = torch.Generator().manual_seed(cfg.seed)
    history = fit(vae, len(x), lambda idx: -vae.elbo(x[idx], generator), cfg)
    return vae.eval(), history


def fit_latent_vae(dataset: Dataset, latent_dim: int, cfg: TrainConfig, vae_options: dict | None = None):
    """Check the first cover, fit the VAE's normalisation and train it on ``dataset``:
    (vae, history), the first steps of every latent skill."""
    x, _ = dataset.stacked()
    check_first_cover(x, dataset.orientation)
    center, scale = fit_normalisation(x, dataset.orientation)
    vae_config = VAEConfig(dim=dataset.dim, latent_dim=latent_dim, orientation=dataset.orientation,
                           center=center, scale=scale, **(vae_options or {}))
    return train_vae(dataset, vae_config, cfg)


def train_latent_skill(dataset: Dataset, latent_dim: int, model_config: FieldConfig | None = None,
                       train_config: TrainConfig | None = None, vae_train: TrainConfig | None = None,
                       vae_options: dict | None = None, transition_rate: float | None = None):
    """Latent NCDS (paper Algorithm Training): train the VAE, encode the demonstrations,
    estimate latent velocities, train an NCDS (any variant ``model_config`` names) on them."""
    started = time.perf_counter()
    cfg = train_config or TrainConfig()
    vae, vae_history = fit_latent_vae(dataset, latent_dim, vae_train or cfg, vae_options)
    zs = latent_dataset(vae, dataset)
    mcfg = model_config or default_config(zs)
    latent = train_skill(zs, mcfg if mcfg.dim == latent_dim else FieldConfig(**{**asdict(mcfg), "dim": latent_dim}), cfg)
    transition = target_transition(vae, dataset, zs, transition_rate or default_transition_rate(dataset))
    metadata = {"dataset": dataset.name, "units": dataset.units, "kind": "latent", "latent_dim": latent_dim,
                "vae_seconds": float(vae_history["seconds"]), "vae_epochs": int(vae_history["epochs"]),
                "vae_final_loss": float(vae_history["best_loss"]),
                "vae_loss_history": [float(v) for v in vae_history["losses"]],
                "latent_training_seconds": latent.metadata["training_seconds"],
                "training_seconds": time.perf_counter() - started, "train_config": asdict(cfg),
                "created": time.strftime("%Y-%m-%dT%H:%M:%S%z")}
    skill = LatentSkill(vae, latent, dataset, metadata, transition)
    skill.variance = fit_decoder_variance(skill)      # σ(z) for safety regions (no training)
    return skill


def latent_dataset(vae: LatentVAE, dataset: Dataset) -> Dataset:
    """Encoded demonstrations z_t = m(x_t) with velocities by finite differences
    (paper Algorithm Training; second-order central differences, zero at the target)."""
    positions, velocities = [], []
    with torch.no_grad():
        for p, t in zip(dataset.positions, dataset.times):
            z = vae.encode(torch.as_tensor(p, dtype=vae.center.dtype))[0].double().numpy()
            zdot = np.gradient(z, t, axis=0)
            zdot[-1] = 0.0
            positions.append(z)
            velocities.append(zdot)
        target = vae.encode(torch.as_tensor(dataset.target[None], dtype=vae.center.dtype))[0][0].double().numpy()
    for z in positions:   # every demonstration ends at the common target, so at one code
        z[-1] = target
    return Dataset(f"latent:{dataset.name}", positions, velocities, [t.copy() for t in dataset.times],
                   target, units="latent")


def target_transition(vae: LatentVAE, dataset: Dataset, codes: Dataset, rate: float) -> dict:
    """The transition of a latent skill: rate k, the target sheet through x* (``latent.sheet``,
    width from the encoded demonstrations ``codes``) and r₀ = the largest ‖w‖ = ‖z_e − e(z)‖
    of the demonstrations."""
    sheet = TargetSheet.through_target(vae, dataset.target, np.concatenate(codes.positions))
    with torch.no_grad():
        x = torch.as_tensor(np.concatenate(dataset.positions), dtype=torch.float64)
        z, z_e = copy.deepcopy(vae).double().encode(x)
        r = (z_e - sheet.offset(z)).norm(dim=-1)
    return {"rate": float(rate), "tolerance": max(float(r.max()), 1e-6), "sheet": sheet.to_dict()}


def default_transition_rate(dataset: Dataset) -> float:
    """k = 10 / (mean demonstration duration): the transition takes a tenth of a demo per e-fold."""
    return 10.0 / float(np.mean([t[-1] - t[0] for t in dataset.times]))
