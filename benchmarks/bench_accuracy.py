"""The default skill against the paper's NCDS on LASA-2D (issue targets, on this machine):

- paper "DTWD" (Chamfer-style, LASA mm), rollouts from each demonstration's start with its
  own sampling interval and length: mean ≤ 1.37 over Angle, Sine, Sharpc, Line,
  Multi_Models_1 (the paper's NCDS), no shape above 2.0; the same on shapes nobody tuned on;
- zero audit violations of the realized field (in the model's metric) on the demo box grown
  by 50% and by 200%;
- time outside the demonstration region (of 1000 grid steps) no worse than NCDS with
  state-independent ε;
- every grid curve within 1% of the demos' extent of the target after twice the mean
  demonstration duration, and none leaving the box grown by 200%;
- training ≤ 60 s per shape; one velocity query ≤ 0.25 ms.

Rows: the default (``train_skill(dataset)``, no options), the default without the chart's
radial term (``chart_radial=0``, the default until 2026-12-22) and the paper's NCDS with
state-independent ε (``--models`` adds the constant ε of ``--model ncds``). Raw numbers:
docs/benchmarks/accuracy.json. Run alone: python benchmarks/bench_accuracy.py [--seeds 3
--other-seeds 1] [--jobs 2 --threads 1] (jobs: trainings in parallel processes, each on
``--threads``) [--resume runs.jsonl].
"""

import argparse
import json
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np
import torch
from _common import table, write_report

from ncds_drake.data import load_lasa
from ncds_drake.evaluation.audit import AuditConfig, audit_skill
from ncds_drake.evaluation.evaluate import EvalConfig, accuracy, extent, grid_curves
from ncds_drake.evaluation.metrics import DemoRegion, enlarge, time_inside
from ncds_drake.experiments.timing import per_call_ms
from ncds_drake.fields.config import FieldConfig, default_config
from ncds_drake.training.loop import TrainConfig
from ncds_drake.training.plain import train_skill

SHAPES = ["Angle", "Sine", "Sharpc", "Line", "Multi_Models_1"]
UNSEEN = ["GShape", "Snake"]      # never looked at while choosing the defaults
MODELS = {"default (metric)": None,
          "default without the radial term": {"model": "metric", "chart_radial": 0.0},
          "NCDS, state-independent ε": {"model": "ncds", "regulariser": "state-independent"},
          "NCDS (`--model ncds`, constant ε)": {"model": "ncds"}}
DEFAULT_MODELS = ["default (metric)", "default without the radial term", "NCDS, state-independent ε"]


def model_config(ds, options: dict | None) -> FieldConfig | None:
    if options is None:
        return None
    return default_config(ds, **options) if options["model"] == "metric" else FieldConfig(dim=ds.dim, **options)


def run_one(shape: str, name: str, seed: int) -> dict:
    ds = load_lasa(shape)
    skill = train_skill(ds, model_config(ds, MODELS[name]), TrainConfig(seed=seed, progress=False))
    starts, curves = grid_curves(skill, EvalConfig())
    inside = time_inside(curves, DemoRegion.from_demos(ds.positions, 0.05 * extent(skill)))
    long = skill.rollout(starts, int(np.ceil(2 * ds.duration() / ds.dt)))
    lo, hi = enlarge(*ds.bounds(), 2.0)
    audits = [audit_skill(skill, AuditConfig(enlarge=e, grid=50, samples=2000)) for e in (0.5, 2.0)]
    return {"shape": shape, "model": name, "seed": seed, "paper_dtwd": accuracy(skill)["paper_dtwd_mean"],
            "steps_outside": float(1000 - inside.mean()),
            "reach_fraction": float((np.linalg.norm(long[:, -1] - ds.target, axis=1) < 0.01 * extent(skill)).mean()),
            "stay_fraction": float(np.all((long >= lo) & (long <= hi), axis=(1, 2)).mean()),
            "violations": [a["violations"] for a in audits], "audit_points": [a["points"] for a in audits],
            "max_eigenvalue": [a["max_eigenvalue"] for a in audits], "audit_metric": audits[0]["metric"],
            "seconds": skill.metadata["training_seconds"], "epochs": skill.metadata["epochs"],
            "query_ms": per_call_ms(lambda: skill.velocity(starts[0]), 1000)}


def seed_range(runs: list[dict]) -> str:
    """' (lo–hi over seeds)': the spread of the per-seed mean DTWD, empty for one seed."""
    seeds = sorted({r["seed"] for r in runs})
    if len(seeds) < 2:
        return ""
    means = [np.mean([r["paper_dtwd"] for r in runs if r["seed"] == seed]) for seed in seeds]
    return f" ({min(means):.2f}–{max(means):.2f} over seeds)"


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--models", nargs="+", default=DEFAULT_MODELS, choices=list(MODELS))
    p.add_argument("--seeds", type=int, default=1, help="seeds of the default on the five shapes")
    p.add_argument("--other-seeds", type=int, help="seeds of the other models (default: --seeds)")
    p.add_argument("--unseen-seeds", type=int, default=1, help="seeds of the default on the unseen shapes")
    p.add_argument("--shapes", nargs="+", default=SHAPES + UNSEEN)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--jobs", type=int, default=1, help="trainings at once, in separate processes")
    p.add_argument("--resume", type=Path, help="a JSON-lines file: each finished run is appended to it, and runs "
                                               "it already holds are not redone (a long run survives a stop)")
    a = p.parse_args()
    torch.set_num_threads(a.threads)

    def seeds(name, shape):
        n = a.seeds if name == "default (metric)" else (a.other_seeds or a.seeds)
        return range(a.unseen_seeds if shape in UNSEEN else n)
    tasks = [(shape, name, seed) for name in a.models
             for shape in (a.shapes if name == "default (metric)" else [s for s in a.shapes if s in SHAPES])
             for seed in seeds(name, shape)]
    done = {}
    if a.resume and a.resume.is_file():
        done = {(r["shape"], r["model"], r["seed"]): r for r in map(json.loads, a.resume.read_text().splitlines())}
    with ProcessPoolExecutor(a.jobs, initializer=torch.set_num_threads, initargs=(a.threads,)) as pool:
        pending = [None if task in done else pool.submit(run_one, *task) for task in tasks]
        runs = []
        for task, future in zip(tasks, pending):
            r = done[task] if future is None else future.result()
            if future is not None and a.resume:
                with a.resume.open("a") as f:
                    f.write(json.dumps(r) + "\n")
            print(f"  {r['model']:32s} {r['shape']:15s} seed {r['seed']}: DTWD {r['paper_dtwd']:.2f} mm, outside "
                  f"{r['steps_outside']:.0f}, {r['seconds']:.0f} s, violations {r['violations']}", flush=True)
            runs.append(r)

    rows = []
    for name in a.models:
        mine = [r for r in runs if r["model"] == name]
        for group, shapes in (("five", SHAPES), ("unseen", UNSEEN)):
            got = [r for r in mine if r["shape"] in shapes]
            if not got:
                continue
            cell = {s: [r for r in got if r["shape"] == s] for s in shapes}
            dtwd = [f"{np.mean([r['paper_dtwd'] for r in cell[s]]):.2f} / {np.mean([r['steps_outside'] for r in cell[s]]):.0f}"
                    if cell[s] else "–" for s in shapes]
            rows.append([name + ("" if group == "five" else " (unseen shapes)"),
                         *(dtwd + [""] * (len(SHAPES) - len(dtwd))),
                         f"**{np.mean([r['paper_dtwd'] for r in got]):.2f}**" + seed_range(got),
                         f"{sum(sum(r['violations']) for r in got)} of {sum(sum(r['audit_points']) for r in got)}",
                         f"{np.mean([r['reach_fraction'] for r in got]):.0%} / {np.mean([r['stay_fraction'] for r in got]):.0%}",
                         f"{max(r['seconds'] for r in got):.0f} s", f"{np.mean([r['query_ms'] for r in got]):.3f} ms"])
    rows.append(["paper NCDS (its protocol)", "135", "176", "209", "255", "105", "1.37", "", "", "", ""])
    header = ["model", *[f"{s}: DTWD mm / steps outside" for s in SHAPES], "mean DTWD [mm]",
              "audit violations (50% + 200% boxes)", "reach target in 2T / stay in box", "slowest training",
              "one query"]
    body = table(header, rows)
    body += (f"\n\nSeeds: {a.seeds} for the default on the five shapes, {a.unseen_seeds} on the unseen ones, "
             f"{a.other_seeds or a.seeds} for the other rows; means over seeds per cell; {a.jobs} training(s) at "
             f"once, {a.threads} torch thread(s) each (training seconds are from that run). Unseen shapes (columns in order): "
             f"{', '.join(UNSEEN)}. 'steps outside': of 1000 RK4 steps of 100 grid curves over the demo box "
             "grown by 50%, those outside the demonstration region (lower is better; the paper's figures are in "
             "its last row, per shape). The audit is in each model's "
             "own metric (J_ψᵀJ_ψ for the default, the identity for NCDS). NCDS runs with its default `target` "
             "anchor; with the paper's learned anchor see docs/results/certified (Angle 5.8 mm, 354 steps outside). "
             "'DTWD' is the paper's metric: mean "
             "nearest-point distance both ways (a Chamfer distance, not dynamic time warping).")
    write_report("accuracy", "The default skill against the paper's NCDS on LASA-2D", body, runs)


if __name__ == "__main__":
    main()
