"""Accuracy and training time on LASA-2D (issue targets, on this machine):

- the paper's "DTWD" (Chamfer-style, LASA mm), rollouts from each demonstration's start,
  averaged over the demos of Angle, Sine, Sharpc, Line, Multi_Models_1: ≤ 1.37 (the
  paper's NCDS), aiming below 0.72 (its best baseline, Euclideanizing flows);
- training one shape to that accuracy in ≤ 60 s wall on this 2-core machine.

Every anchor mode is trained with the default settings otherwise; ``converged`` is the
fraction of 100 grid integral curves (over the demo box enlarged 50%) that end within 2%
of the demos' extent of the target after 100 s (RK4, dt = 0.05 s): a spurious attractor,
or a far field too weak to return in that time, shows up here.
Run: python benchmarks/bench_accuracy.py [--anchors target learned pinned] [--seeds 1]
"""

import argparse
import json

import numpy as np
from _common import DOCS, table, write_report

from ncds_drake.data import load_lasa
from ncds_drake.evaluation.evaluate import accuracy, extent
from ncds_drake.evaluation.metrics import enlarge, grid_points
from ncds_drake.fields.config import FieldConfig
from ncds_drake.training.loop import TrainConfig
from ncds_drake.training.plain import train_skill

SHAPES = ["Angle", "Sine", "Sharpc", "Line", "Multi_Models_1"]


def run_one(shape: str, anchor: str, seed: int) -> dict:
    ds = load_lasa(shape)
    skill = train_skill(ds, FieldConfig(dim=2, anchor=anchor), TrainConfig(seed=seed, progress=False))
    acc = accuracy(skill)
    starts = grid_points(*enlarge(*ds.bounds(), 0.5), 100)
    end = np.linalg.norm(skill.rollout(starts, 2000, dt=0.05)[:, -1] - skill.target, axis=1)
    return {"shape": shape, "anchor": anchor, "seed": seed, "seconds": skill.metadata["training_seconds"],
            "epochs": skill.metadata["epochs"], "paper_dtwd": acc["paper_dtwd_mean"], "dtw": acc["dtw_mean"],
            "converged": float((end < 0.02 * extent(skill)).mean())}


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--anchors", nargs="+", default=["target", "learned", "pinned"])
    p.add_argument("--seeds", type=int, default=1)
    p.add_argument("--shapes", nargs="+", default=SHAPES)
    a = p.parse_args()

    runs = []
    for anchor in a.anchors:
        for shape in a.shapes:
            for seed in range(a.seeds):
                r = run_one(shape, anchor, seed)
                print(f"  {anchor:8s} {shape:15s} seed {seed}: DTWD {r['paper_dtwd']:.2f} mm, "
                      f"{r['seconds']:.1f} s, converged {r['converged']:.0%}", flush=True)
                runs.append(r)
    (DOCS / "accuracy.json").parent.mkdir(parents=True, exist_ok=True)
    (DOCS / "accuracy.json").write_text(json.dumps(runs, indent=2))

    rows = []
    for anchor in a.anchors:
        mine = [r for r in runs if r["anchor"] == anchor]
        per_shape = {s: np.mean([r["paper_dtwd"] for r in mine if r["shape"] == s]) for s in a.shapes}
        mean = np.mean([r["paper_dtwd"] for r in mine])
        std = np.std([r["paper_dtwd"] for r in mine])
        worst_time = max(r["seconds"] for r in mine)
        rows.append([anchor, *[f"{per_shape[s]:.2f}" for s in a.shapes], f"**{mean:.2f} ± {std:.2f}**",
                     f"{np.mean([r['dtw'] for r in mine]):.0f}", f"{worst_time:.0f} s",
                     f"{np.mean([r['converged'] for r in mine]):.0%}"])
    rows.append(["paper NCDS", "", "", "", "", "", "1.37 ± 0.40", "", "", ""])
    rows.append(["paper Euclideanizing flow", "", "", "", "", "", "0.72 ± 0.12", "", "", ""])
    body = table(["anchor", *a.shapes, "mean 'DTWD' [mm]", "DTW [mm]", "slowest training", "converged"], rows)
    best = min(rows[:-2], key=lambda r: float(r[-4].strip("*").split(" ")[0]))
    body += (f"\n\n{a.seeds} seed(s) per shape. Target ≤ 1.37 mm: best anchor `{best[0]}` gives "
             f"{best[-4].strip('*')} mm. Training-time target ≤ 60 s per shape.\n"
             "'DTWD' is the paper's metric: mean nearest-point distance both ways (a Chamfer distance, "
             "not dynamic time warping); DTW is the real dynamic-time-warping sum, for reference.")
    write_report("accuracy", "NCDS accuracy on LASA-2D", body)


if __name__ == "__main__":
    main()
