"""Training: fit an NCDS to demonstrated velocities (velocity MSE, Adam, minibatches).

The loss is L_vel = 1/N Σ ‖ẋ_i − f(x_i)‖² in model coordinates (paper Sec. NCDS), plus the
regulariser's L_ε (``regularisation.py``; 0 for constant ε). Training
stops early when the epoch loss has not improved for ``patience`` epochs, restores the
best weights, and raises :class:`TrainingError` on a non-finite loss, so a failed run
never reaches a skill file.
"""

import time
from dataclasses import asdict, dataclass
from typing import Callable

import numpy as np
import torch
from tqdm.auto import tqdm

from ncds_drake.data.dataset import Dataset, Scaling
from ncds_drake.errors import NCDSError
from ncds_drake.fields import build_field
from ncds_drake.integrate import rollout
from ncds_drake.ncds import NCDSConfig
from ncds_drake.skill import Skill

NODE_SEGMENT = 8  # samples per Neural-ODE training segment


class TrainingError(NCDSError):
    """Training diverged or produced no usable model."""


@dataclass
class TrainConfig:
    """Optimisation settings (saved inside the skill file)."""

    epochs: int = 300
    batch_size: int = 128
    lr: float = 3e-3
    seed: int = 0
    patience: int = 40          # epochs without relative improvement ≥ min_delta
    min_delta: float = 1e-3
    max_time: float = 0.0       # wall-clock budget in seconds; 0 means none
    device: str = "cpu"
    scale: bool = True          # train in scaled coordinates (remembered by the skill)
    subsample: int = 4          # use every k-th demonstration sample
    progress: bool = True

    def __post_init__(self):
        for name in ("epochs", "batch_size", "patience", "subsample"):
            if int(getattr(self, name)) < 1:
                raise NCDSError(f"{name} must be a positive integer, got {getattr(self, name)!r}")
        if not self.lr > 0:
            raise NCDSError(f"lr must be > 0, got {self.lr}")
        if self.max_time < 0:
            raise NCDSError(f"max_time must be >= 0 seconds, got {self.max_time}")


def resolve_device(name: str) -> torch.device:
    """``cpu`` by default; ``cuda`` only when asked for and present."""
    if name == "cpu":
        return torch.device("cpu")
    if name.startswith("cuda"):
        if not torch.cuda.is_available():
            raise NCDSError(f"device {name!r} was asked for, but no CUDA device is available; use --device cpu")
        return torch.device(name)
    raise NCDSError(f"unknown device {name!r}; expected 'cpu' or 'cuda[:N]'")


def velocity_loss(model, x: torch.Tensor, xdot: torch.Tensor) -> Callable:
    """L_vel + L_ε on a minibatch of samples (paper Sec. NCDS)."""
    def batch_loss(idx):
        return torch.mean((model(x[idx]) - xdot[idx]).pow(2).sum(-1)) + model.regularisation_loss(x[idx])
    return batch_loss


def segment_loss(model, starts: torch.Tensor, paths: torch.Tensor, dt: torch.Tensor) -> Callable:
    """Neural-ODE loss: RK4 from each segment's start, positions matched along the segment."""
    def batch_loss(idx):
        pred = rollout(model, starts[idx], paths.shape[1], dt[idx])
        return torch.mean((pred[:, 1:] - paths[idx]).pow(2).sum(-1))
    return batch_loss


def demo_segments(positions: list, times: list, length: int, stride: int):
    """Windows of ``length`` + 1 samples (every ``stride``-th sample) from each demonstration."""
    starts, paths, dts = [], [], []
    for p, t in zip(positions, times):
        p, t = p[::stride], t[::stride]
        for i in range(0, len(p) - length):
            starts.append(p[i])
            paths.append(p[i + 1:i + 1 + length])
            dts.append(np.mean(np.diff(t[i:i + 1 + length])))
    return np.array(starts), np.array(paths), np.array(dts)[:, None]


def fit(model, n: int, batch_loss: Callable, cfg: TrainConfig) -> dict:
    """Minimise ``batch_loss`` over minibatches of ``n`` samples; returns the loss history."""
    generator = torch.Generator(device="cpu").manual_seed(cfg.seed)
    opt = torch.optim.Adam(model.parameters(), lr=cfg.lr)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=cfg.epochs, eta_min=cfg.lr * 1e-2)
    best, best_state, stale, losses = float("inf"), None, 0, []
    start = time.perf_counter()
    bar = tqdm(range(cfg.epochs), desc="train", disable=not cfg.progress, leave=False, mininterval=0.5)
    for _epoch in bar:
        perm = torch.randperm(n, generator=generator)
        total = 0.0
        for idx in perm.split(cfg.batch_size):
            loss = batch_loss(idx)
            if not torch.isfinite(loss):
                raise TrainingError(f"training diverged: the loss became {loss.item()} "
                                    f"(try a smaller --lr than {cfg.lr})")
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            total += loss.item() * len(idx)
        epoch_loss = total / n
        losses.append(epoch_loss)
        sched.step()
        bar.set_postfix(loss=f"{epoch_loss:.3e}", lr=f"{opt.param_groups[0]['lr']:.1e}", refresh=False)
        improved = best == float("inf") or epoch_loss < best - cfg.min_delta * abs(best)  # negative losses too (−ELBO)
        if improved:
            best, stale = epoch_loss, 0
            best_state = {k: v.detach().clone() for k, v in model.state_dict().items()}
        else:
            stale += 1
        if stale >= cfg.patience or (cfg.max_time and time.perf_counter() - start > cfg.max_time):
            break
    bar.close()
    if best_state is None:
        raise TrainingError("training produced no finite loss")
    model.load_state_dict(best_state)
    return {"losses": losses, "best_loss": best, "epochs": len(losses),
            "seconds": time.perf_counter() - start}


def train_skill(dataset: Dataset, model_config: NCDSConfig | None = None,
                train_config: TrainConfig | None = None) -> Skill:
    """Learn a :class:`Skill` from a preprocessed dataset (paper Sec. NCDS, block B)."""
    cfg = train_config or TrainConfig()
    mcfg = model_config or NCDSConfig(dim=dataset.dim)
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
        x, xdot = x[::cfg.subsample], xdot[::cfg.subsample]
        n, batch_loss = len(x), velocity_loss(model, to_t(scaling.to_model(x)), to_t(xdot / scaling.scale))
    history = fit(model, n, batch_loss, cfg)
    metadata = {"dataset": dataset.name, "units": dataset.units, "samples": int(n),
                "training_seconds": float(history["seconds"]), "final_loss": float(history["best_loss"]),
                "epochs": int(history["epochs"]), "loss_history": [float(v) for v in history["losses"]],
                "created": time.strftime("%Y-%m-%dT%H:%M:%S%z")}
    return Skill(model.cpu(), scaling, dataset, metadata, train_config=asdict(cfg))



def train_vae(dataset: Dataset, vae_config, cfg: TrainConfig):
    """Fit the latent model's VAE by maximising the ELBO (paper Algorithm Training, line 5)."""
    from ncds_drake.latent import LatentVAE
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
    from ncds_drake.latent import VAEConfig, check_first_cover, fit_normalisation
    x, _ = dataset.stacked()
    check_first_cover(x, dataset.orientation)
    center, scale = fit_normalisation(x, dataset.orientation)
    vae_config = VAEConfig(dim=dataset.dim, latent_dim=latent_dim, orientation=dataset.orientation,
                           center=center, scale=scale, **(vae_options or {}))
    return train_vae(dataset, vae_config, cfg)


def train_latent_skill(dataset: Dataset, latent_dim: int, model_config: NCDSConfig | None = None,
                       train_config: TrainConfig | None = None, vae_train: TrainConfig | None = None,
                       vae_options: dict | None = None, transition_rate: float | None = None):
    """Latent NCDS (paper Algorithm Training): train the VAE, encode the demonstrations,
    estimate latent velocities, train an NCDS (any variant ``model_config`` names) on them."""
    from ncds_drake.latent_skill import LatentSkill, default_transition_rate, latent_dataset
    started = time.perf_counter()
    cfg = train_config or TrainConfig()
    vae, vae_history = fit_latent_vae(dataset, latent_dim, vae_train or cfg, vae_options)
    zs = latent_dataset(vae, dataset)
    mcfg = model_config or NCDSConfig(dim=latent_dim)
    latent = train_skill(zs, mcfg if mcfg.dim == latent_dim else NCDSConfig(**{**asdict(mcfg), "dim": latent_dim}), cfg)
    with torch.no_grad():
        r = torch.cat([vae.encode(torch.as_tensor(p, dtype=torch.float32))[1].norm(dim=-1) for p in dataset.positions])
    transition = {"rate": transition_rate or default_transition_rate(dataset), "tolerance": max(float(r.max()), 1e-6)}
    metadata = {"dataset": dataset.name, "units": dataset.units, "kind": "latent", "latent_dim": latent_dim,
                "vae_seconds": float(vae_history["seconds"]), "vae_epochs": int(vae_history["epochs"]),
                "vae_final_loss": float(vae_history["best_loss"]),
                "vae_loss_history": [float(v) for v in vae_history["losses"]],
                "latent_training_seconds": latent.metadata["training_seconds"],
                "training_seconds": time.perf_counter() - started, "train_config": asdict(cfg),
                "created": time.strftime("%Y-%m-%dT%H:%M:%S%z")}
    skill = LatentSkill(vae, latent, dataset, metadata, transition)
    from ncds_drake.riemann import fit_decoder_variance
    skill.variance = fit_decoder_variance(skill)      # σ(z) for safety regions (no training)
    return skill
