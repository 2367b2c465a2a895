"""Training: fit an NCDS to demonstrated velocities (velocity MSE, Adam, minibatches).

The loss is L_vel = 1/N Σ ‖ẋ_i − f(x_i)‖² in model coordinates (paper Sec. NCDS), plus the
regulariser's L_ε (``regularisation.py``; 0 for constant ε). Training
stops early when the epoch loss has not improved for ``patience`` epochs, restores the
best weights, and raises :class:`TrainingError` on a non-finite loss, so a failed run
never reaches a skill file.
"""

import dataclasses
import math
import time
from dataclasses import dataclass
from typing import Callable

import numpy as np
import torch
from tqdm.auto import tqdm

from ncds_drake.errors import NCDSError
from ncds_drake.fields.integrate import rollout
from ncds_drake.threads import choose_threads, parameters_of, torch_threads

NODE_SEGMENT = 8  # samples per Neural-ODE training segment


class TrainingError(NCDSError):
    """Training diverged or produced no usable model."""


@dataclass
class TrainConfig:
    """Optimisation settings (saved inside the skill file)."""

    epochs: int = 300
    batch_size: int | None = None  # None: the model's default
    lr: float = 3e-3
    seed: int = 0
    patience: int = 40          # epochs without relative improvement ≥ min_delta
    min_delta: float = 1e-3
    max_time: float = 0.0       # wall-clock budget in seconds; 0 means none
    device: str = "cpu"
    scale: bool = True          # train in scaled coordinates (remembered by the skill)
    subsample: int | None = None  # use every k-th demonstration sample; None: the model's default
    progress: bool = True
    funnel: float | None = None  # σ of the funnel twins (training/funnel.py); None: the model's default
    funnel_rate: float = 4.0     # their pull-back rate k, per mean demonstration duration
    clip: float | None = None    # gradient-norm clipping (0: none); None: the model's default

    def resolved(self, model: str) -> "TrainConfig":
        """This config with every None replaced by ``model``'s default (``MODEL_DEFAULTS``)."""
        defaults = MODEL_DEFAULTS.get(model, MODEL_DEFAULTS["ncds"])
        return dataclasses.replace(self, **{k: v for k, v in defaults.items() if getattr(self, k) is None})

    def __post_init__(self):
        for name in ("epochs", "batch_size", "patience", "subsample"):
            if getattr(self, name) is not None and int(getattr(self, name)) < 1:
                raise NCDSError(f"{name} must be a positive integer, got {getattr(self, name)!r}")
        if not (self.lr > 0 and math.isfinite(self.lr)):
            raise NCDSError(f"lr must be a finite number > 0, got {self.lr}")
        if not (self.max_time >= 0 and math.isfinite(self.max_time)):
            raise NCDSError(f"max_time must be a finite number >= 0 of seconds (0: no limit), got {self.max_time}")
        funnel = 0.0 if self.funnel is None else self.funnel
        if not (funnel >= 0 and self.funnel_rate >= 0 and math.isfinite(funnel) and math.isfinite(self.funnel_rate)):
            raise NCDSError(f"funnel and funnel_rate must be finite and >= 0, got {self.funnel} and {self.funnel_rate}")
        if self.clip is not None and not (self.clip >= 0 and math.isfinite(self.clip)):
            raise NCDSError(f"clip must be finite and >= 0 (0: no clipping), got {self.clip}")


# What None means in a TrainConfig, per model (measured: benchmarks/bench_accuracy.py). The
# metric model trains on every 8th sample plus one funnel twin of each (as many samples as
# every 4th alone), in batches of 256 (its chart regulariser costs a fixed amount per step),
# with its gradient norm clipped at 1: at lr 3e-3 an unclipped step now and then threw its
# chart far off, and early stopping ended the run.
MODEL_DEFAULTS = {"ncds": {"subsample": 4, "batch_size": 128, "funnel": 0.0, "clip": 0.0},
                  "metric": {"subsample": 8, "batch_size": 256, "funnel": 0.05, "clip": 1.0}}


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
    """Minimise ``batch_loss`` over minibatches of ``n`` samples, on the torch threads the
    model's size calls for (``ncds_drake.threads``); returns the loss history."""
    choice = choose_threads(parameters_of(model), min(cfg.batch_size or n, n), "training")
    if cfg.progress:
        tqdm.write(str(choice))
    with torch_threads(choice):
        history = _fit(model, n, batch_loss, cfg)
    return {**history, "threads": choice.threads}


def _fit(model, n: int, batch_loss: Callable, cfg: TrainConfig) -> dict:
    generator = torch.Generator(device="cpu").manual_seed(cfg.seed)
    opt = torch.optim.Adam(model.parameters(), lr=cfg.lr)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=cfg.epochs, eta_min=cfg.lr * 1e-2)
    best, best_state, stale, losses = float("inf"), None, 0, []
    start = time.perf_counter()
    # A with-block: an error or an interrupt clears the bar before its one line is printed.
    with tqdm(range(cfg.epochs), desc="train", disable=not cfg.progress, leave=False, mininterval=0.5) as bar:
        for _epoch in bar:
            perm = torch.randperm(n, generator=generator)
            total = 0.0
            for idx in perm.split(cfg.batch_size):
                try:
                    loss = batch_loss(idx)
                except torch.linalg.LinAlgError as exc:   # e.g. a metric model's chart Jacobian gone singular
                    raise TrainingError(f"training diverged: {exc} (try a smaller --lr than {cfg.lr})") from None
                if not torch.isfinite(loss):
                    raise TrainingError(f"training diverged: the loss became {loss.item()} "
                                        f"(try a smaller --lr than {cfg.lr})")
                opt.zero_grad(set_to_none=True)
                loss.backward()
                if cfg.clip:
                    torch.nn.utils.clip_grad_norm_(model.parameters(), cfg.clip)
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
    if best_state is None:
        raise TrainingError("training produced no finite loss")
    model.load_state_dict(best_state)
    return {"losses": losses, "best_loss": best, "epochs": len(losses),
            "seconds": time.perf_counter() - start}
