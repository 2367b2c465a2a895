"""Evaluate a skill with the paper's metrics (Sec. Metrics) in the dataset's units.

- accuracy: rollouts from each demonstration's start, with that demonstration's sampling
  interval and number of samples, compared with it by the paper's "DTWD" and by real DTW;
- generalisation: integral curves from an equidistant grid over the demonstration box,
  enlarged, and the time steps they spend inside the demonstration region;
- contraction: rate and spread of the realized Jacobian ∂f/∂x (and of the designed Ĵ)
  on a grid, and the distance between neighbouring integral curves over time.
"""

from dataclasses import asdict, dataclass

import numpy as np
import torch

from ncds_drake.errors import NCDSError
from ncds_drake.evaluation.metrics import (
    DemoRegion,
    contraction_rate,
    contraction_spread,
    dtw_distance,
    enlarge,
    grid_points,
    nearby_distance,
    paper_dtwd,
    time_inside,
)
from ncds_drake.skills.plain import Skill

MAX_POINTS = 10 ** 7   # points of an evaluation's curves: 100× the paper's 100 curves × 1000 steps


@dataclass
class EvalConfig:
    """What to measure and where."""

    curves: int = 100            # integral curves from the grid (paper: 100)
    steps: int = 1000            # points per curve (paper: 1000)
    box_enlarge: float = 0.5     # the grid box: demo bounding box grown by this fraction
    region_margin: float = 0.05  # hull margin, as a fraction of the demos' largest extent
    jacobian_grid: int = 400     # points for contraction rate and spread
    nearby_offset: float = 1e-3  # neighbour distance, as a fraction of the largest extent

    def __post_init__(self):
        if not (self.curves >= 1 and self.steps >= 2 and self.jacobian_grid >= 1):
            raise NCDSError(f"evaluation needs curves >= 1, steps >= 2 and jacobian_grid >= 1, got {self.curves}, "
                            f"{self.steps} and {self.jacobian_grid}")
        if self.curves * self.steps > MAX_POINTS or self.jacobian_grid > MAX_POINTS:
            raise NCDSError(f"curves × steps = {self.curves * self.steps:.3g} and jacobian_grid = {self.jacobian_grid:.3g} "
                            f"points: at most {MAX_POINTS:.0e} each (the points are held in memory at once)")
        margins = (self.box_enlarge, self.region_margin, self.nearby_offset)
        if not all(np.isfinite(m) and m >= 0 for m in margins):
            raise NCDSError(f"box_enlarge, region_margin and nearby_offset must be finite and >= 0, got {margins}")


def reproduce_demos(skill: Skill) -> list[np.ndarray]:
    """One rollout per demonstration: same start, same sampling interval, same length."""
    ds = skill.dataset
    starts = np.stack([p[0] for p in ds.positions])
    dts = np.array([np.mean(np.diff(t)) for t in ds.times])
    paths = skill.rollout(starts, max(len(p) for p in ds.positions) - 1, dt=dts)
    return [paths[i, :len(p)] for i, p in enumerate(ds.positions)]


def accuracy(skill: Skill, rollouts: list[np.ndarray] | None = None) -> dict:
    """Paper "DTWD" (Chamfer-style) and DTW per demonstration, mean ± std, in dataset units."""
    rollouts = rollouts if rollouts is not None else reproduce_demos(skill)
    demos = skill.dataset.positions
    chamfer = np.array([paper_dtwd(r, d) for r, d in zip(rollouts, demos)])
    dtw = np.array([dtw_distance(r, d) for r, d in zip(rollouts, demos)])
    final = np.array([np.linalg.norm(r[-1] - skill.target) for r in rollouts])
    return {"paper_dtwd": chamfer.tolist(), "paper_dtwd_mean": float(chamfer.mean()),
            "paper_dtwd_std": float(chamfer.std()), "dtw": dtw.tolist(), "dtw_mean": float(dtw.mean()),
            "final_distance_to_target": final.tolist(), "units": skill.dataset.units}


def extent(skill: Skill) -> float:
    lo, hi = skill.dataset.bounds()
    return float(np.max(hi - lo))


def grid_curves(skill: Skill, cfg: EvalConfig) -> tuple[np.ndarray, np.ndarray]:
    """Starts on the enlarged demo box and their integral curves (N, steps, D)."""
    starts = grid_points(*enlarge(*skill.dataset.bounds(), cfg.box_enlarge), cfg.curves)
    return starts, skill.rollout(starts, cfg.steps - 1)


def evaluate(skill: Skill, cfg: EvalConfig | None = None) -> dict:
    """All of the above as one JSON-ready dict."""
    cfg = cfg or EvalConfig()
    ds = skill.dataset
    rollouts = reproduce_demos(skill)
    starts, curves = grid_curves(skill, cfg)
    result = {"skill": skill.metadata.get("dataset"), "dim": skill.dim, "config": asdict(cfg),
              "accuracy": accuracy(skill, rollouts)}
    if skill.dim % 2 == 0:
        region = DemoRegion.from_demos(ds.positions, cfg.region_margin * extent(skill))
        inside = time_inside(curves, region)
        result["time_inside"] = {"mean": float(inside.mean()), "std": float(inside.std()),
                                 "outside_mean": float(cfg.steps - inside.mean()), "per_curve": inside.tolist(),
                                 "margin": region.margin, "steps": cfg.steps}
    points = grid_points(*enlarge(*ds.bounds(), cfg.box_enlarge), cfg.jacobian_grid, seed=1)
    realized = skill.to(torch.float64).jacobian(points)
    with torch.no_grad():
        model_points = torch.as_tensor(skill.scaling.to_model(points), dtype=torch.float32)
        designed = skill.model.jacobian_hat(model_points).double().numpy()
    result["contraction"] = {
        "realized_rate_max": float(contraction_rate(realized).max()),
        "realized_rate_mean": float(contraction_rate(realized).mean()),
        "realized_spread_max": float(contraction_spread(realized).max()),
        "realized_spread_mean": float(contraction_spread(realized).mean()),
        "designed_rate_max": float(contraction_rate(designed).max()),
        "designed_spread_max": float(contraction_spread(designed).max()),
        "points": int(len(points))}
    offset = cfg.nearby_offset * extent(skill)
    direction = np.random.default_rng(2).normal(size=starts.shape)
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    neighbours = skill.rollout(starts + offset * direction, cfg.steps - 1)
    gap = np.linalg.norm(curves - neighbours, axis=-1)
    growth = gap[:, 1:] > gap[:, :-1] * (1 + 1e-6)
    result["nearby"] = {"initial": offset, "mean_over_time": nearby_distance(curves, neighbours).tolist(),
                        "max_ratio": float((gap / gap[:, :1]).max()),
                        "pairs_that_ever_separate": float(growth.any(axis=1).mean())}
    return result


def evaluate_latent(skill, cfg: EvalConfig | None = None) -> dict:
    """A latent skill: accuracy of the decoded rollouts in the ambient units, how well the
    decoder's manifold holds the demonstrations, and ``evaluate`` of the latent field in z."""
    x, _ = skill.dataset.stacked()
    recon = np.linalg.norm(skill.decode(skill.encode(x)) - x, axis=1)
    distance = skill.manifold_distance(x)
    return {"skill": skill.metadata.get("dataset"), "dim": skill.dim, "latent_dim": skill.latent_dim,
            "accuracy": accuracy(skill),
            "manifold": {"reconstruction_mean": float(recon.mean()), "reconstruction_max": float(recon.max()),
                         "demo_distance_max": float(distance.max()), "tolerance": skill.manifold_tolerance,
                         "units": skill.dataset.units},
            "latent": evaluate(skill.latent, cfg)}
