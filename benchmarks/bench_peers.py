"""Side by side with the published flow-based peers, under one rollout protocol.

The peers — Euclideanizing Flows (Rana et al. 2020, mrana6/euclideanizing_flows) and ELCD
(Jaffe et al. 2024, seanjaffe1/Extended-Linearized-Contracting-Dynamics) — run from their
authors' code in a throwaway venv outside the project (``benchmarks/peers/run_peer.py``
says how); this script only hands them our demonstrations and measures what comes back,
with the same functions it applies to our default skill:

1. ``python benchmarks/bench_peers.py export --out /tmp/peers/data`` writes one .npz per
   shape: the demonstrations (mm, s), the grid starts and the audit points;
2. ``/tmp/peers/venv/bin/python benchmarks/peers/run_peer.py --method ef|elcd ...`` trains
   a peer on them and writes its rollouts, grid curves and realized-Jacobian eigenvalues;
3. ``python benchmarks/bench_peers.py report --results /tmp/peers/results`` trains our
   default skill on each shape, evaluates everyone identically and writes
   docs/benchmarks/peers.md and peers.json; ``--reuse docs/benchmarks/peers.json`` keeps an
   earlier report's peer rows (marked, with their date) for peers whose results are not here,
   so our row can be redone without retraining the peers.

The protocol: rollouts by RK4 from each demonstration's start with its own sampling
interval and length (paper "DTWD"); 100 grid curves over the demo box grown by 50%, 1000
RK4 steps at the dataset's interval (time inside the demonstration region); the same starts
for twice the mean demonstration duration (reaching the target within 1% of the demos'
extent, staying in the box grown by 200%); λmax(sym ∂ẋ/∂x) of the realized field on a
50×50 grid plus 2000 random points of each box (Euclidean; our model is audited in its
certified metric too).
"""

import argparse
import json
import re
import time
from pathlib import Path

import numpy as np
import torch
from _common import DOCS, table, write_report

from ncds_drake.data import load_lasa
from ncds_drake.evaluation.audit import AuditConfig, audit_points, audit_skill, max_sym_eigenvalues
from ncds_drake.evaluation.metrics import DemoRegion, enlarge, grid_points, paper_dtwd, time_inside
from ncds_drake.experiments.timing import per_call_ms
from ncds_drake.training.loop import TrainConfig
from ncds_drake.training.plain import train_skill

SHAPES = ["Angle", "Sine", "Sharpc", "Line", "Multi_Models_1"]
PAPER = {"EF": 0.72, "NCDS (paper)": 1.37}   # the extended NCDS paper's LASA-2D means, its protocol
AUDIT = AuditConfig(grid=50, samples=2000)


def protocol(dataset) -> dict:
    """Everything a method needs to be measured on ``dataset``."""
    lo, hi = dataset.bounds()
    duration = float(np.mean([t[-1] - t[0] for t in dataset.times]))
    return {"positions": np.concatenate(dataset.positions), "velocities": np.concatenate(dataset.velocities),
            "times": np.concatenate(dataset.times), "lengths": np.array([len(p) for p in dataset.positions]),
            "target": dataset.target, "dt_demo": np.array([np.mean(np.diff(t)) for t in dataset.times]),
            "dt": dataset.dt, "grid_starts": grid_points(*enlarge(lo, hi, 0.5), 100), "grid_steps": 1000,
            "converge_steps": int(np.ceil(2 * duration / dataset.dt)),
            "audit50": audit_points(*enlarge(lo, hi, 0.5), AUDIT)[0],
            "audit200": audit_points(*enlarge(lo, hi, 2.0), AUDIT)[0]}


def ours(dataset, p: dict, seed: int) -> dict:
    """Our default skill through the same protocol (and its certificate)."""
    skill = train_skill(dataset, train_config=TrainConfig(seed=seed, progress=False))
    rollouts = [skill.rollout(x[0], len(x) - 1, dt=dt) for x, dt in zip(dataset.positions, p["dt_demo"])]
    field = skill.to(torch.float64).field
    certificate = audit_skill(skill, AuditConfig(enlarge=0.5, grid=50, samples=2000))
    certificate200 = audit_skill(skill, AuditConfig(enlarge=2.0, grid=50, samples=2000))
    return {"rollouts": np.concatenate(rollouts),
            "grid_curves": skill.rollout(p["grid_starts"], p["grid_steps"] - 1),
            "long_curves": skill.rollout(p["grid_starts"], p["converge_steps"]),
            "audit50_eig": max_sym_eigenvalues(field, p["audit50"], strict=False),
            "audit200_eig": max_sym_eigenvalues(field, p["audit200"], strict=False),
            "query_ms": per_call_ms(lambda: skill.velocity(p["grid_starts"][0]), 2000),
            "train_seconds": skill.metadata["training_seconds"], "epochs": skill.metadata["epochs"],
            "certified_violations": certificate["violations"] + certificate200["violations"],
            "settings": json.dumps({"model": skill.config.to_dict(), "train": skill.train_config})}


def measure(dataset, p: dict, out: dict) -> dict:
    """The protocol's figures from a method's arrays."""
    split = np.cumsum(p["lengths"])[:-1]
    rollouts = np.split(out["rollouts"], split)
    region = DemoRegion.from_demos(dataset.positions, 0.05 * extent_of(dataset))
    inside = time_inside(out["grid_curves"], region)
    end = np.linalg.norm(out["long_curves"][:, -1] - dataset.target, axis=1)
    lo, hi = enlarge(*dataset.bounds(), 2.0)
    stays = np.all((out["long_curves"] >= lo) & (out["long_curves"] <= hi), axis=(1, 2))
    e50, e200 = (np.asarray(out[k], dtype=float) for k in ("audit50_eig", "audit200_eig"))
    return {"paper_dtwd": float(np.mean([paper_dtwd(r, d) for r, d in zip(rollouts, dataset.positions)])),
            "steps_inside": float(inside.mean()), "steps_outside": float(p["grid_steps"] - inside.mean()),
            "reach_fraction": float((end < 0.01 * extent_of(dataset)).mean()), "stay_fraction": float(stays.mean()),
            "violations50": int(np.sum(e50 >= 0)), "violations200": int(np.sum(e200 >= 0)),
            "non_finite": int(np.sum(~np.isfinite(e50)) + np.sum(~np.isfinite(e200))),
            "max_eig50": float(np.nanmax(e50)), "audit_points": int(len(e50) + len(e200)),
            "query_ms": float(out["query_ms"]), "train_seconds": float(out["train_seconds"]),
            **({"certified_violations": int(out["certified_violations"])} if "certified_violations" in out else {})}


def extent_of(dataset) -> float:
    lo, hi = dataset.bounds()
    return float(np.max(hi - lo))


def cmd_export(a) -> None:
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    for shape in a.shapes:
        np.savez(out / f"{shape}.npz", **protocol(load_lasa(shape)))
        print(f"wrote {out / shape}.npz")


def earlier_rows(path: Path) -> list[dict]:
    """The peers' rows of an earlier report (``--reuse``: its JSON, dated by the markdown
    beside it), each marked with where it came from; our own rows are left out."""
    note = path.with_suffix(".md")
    date = re.search(r"` on (\d{4}-\d{2}-\d{2})\.", note.read_text()) if note.is_file() else None
    made = date.group(1) if date else "an earlier run"
    return [{**r, "reused_from": f"{path.name} of {made}"} for r in json.loads(path.read_text())
            if not r["method"].startswith("ncds-drake")]


def cmd_report(a) -> None:
    torch.set_num_threads(a.threads)
    results = Path(a.results)
    earlier = earlier_rows(Path(a.reuse)) if a.reuse else []
    runs = []
    for shape in a.shapes:
        ds = load_lasa(shape)
        p = protocol(ds)
        t = time.perf_counter()
        runs.append({"method": "ncds-drake default (metric)", "shape": shape, **measure(ds, p, ours(ds, p, a.seed))})
        print(f"  ours {shape}: {runs[-1]['paper_dtwd']:.2f} mm ({time.perf_counter() - t:.0f} s)", flush=True)
        for method, name in (("ef", "Euclideanizing Flows"), ("elcd", "ELCD")):
            path = results / f"{method}_{shape}.npz"
            if path.is_file():
                out = dict(np.load(path, allow_pickle=False))
                runs.append({"method": name, "shape": shape, **measure(ds, p, out),
                             "settings": str(out["settings"])})
            else:
                runs += [r for r in earlier if r["method"] == name and r["shape"] == shape]
    (DOCS / "peers.json").write_text(json.dumps(runs, indent=2))
    methods = list(dict.fromkeys(r["method"] for r in runs))
    rows = []
    for m in methods:
        mine = {r["shape"]: r for r in runs if r["method"] == m}
        cells = [f"{mine[s]['paper_dtwd']:.2f} / {mine[s]['steps_inside']:.0f}" if s in mine else "–" for s in a.shapes]
        got = list(mine.values())
        rows.append([m, *cells, f"**{np.mean([r['paper_dtwd'] for r in got]):.2f}**",
                     f"{np.mean([r['reach_fraction'] for r in got]):.0%} / {np.mean([r['stay_fraction'] for r in got]):.0%}",
                     f"{sum(r['violations50'] + r['violations200'] for r in got)} of {sum(r['audit_points'] for r in got)}"
                     + (f" (certified metric: {sum(r['certified_violations'] for r in got)})"
                        if "certified_violations" in got[0] else ""),
                     f"{np.mean([r['query_ms'] for r in got]):.3f} ms", f"{max(r['train_seconds'] for r in got):.0f} s"])
    body = table(["method", *[f"{s}: DTWD mm / steps inside" for s in a.shapes], "mean DTWD [mm]",
                  "reach target in 2T / stay in box", "Euclidean audit: λ ≥ 0 at", "one query", "slowest training"],
                 rows)
    ours_shapes = {r["shape"]: r["paper_dtwd"] for r in runs if r["method"].startswith("ncds-drake")}
    for m in methods[1:]:
        shared = [r["shape"] for r in runs if r["method"] == m]
        if len(shared) < len(ours_shapes):
            body += (f"\n\n{m} ran on {', '.join(shared)} only; the mean is over those, and ours over the same "
                     f"shapes is {np.mean([ours_shapes[s] for s in shared]):.2f} mm.")
    reused = {r["method"]: r["reused_from"] for r in runs if "reused_from" in r}
    if reused:
        body += ("\n\nNot re-run here (their results were not on this machine): "
                 + ", ".join(f"{m}, whose rows are the figures measured under this protocol in {where}"
                             for m, where in reused.items()) + " (`--reuse`); our rows are new.")
    if not any(r["method"] == "Euclideanizing Flows" for r in runs):
        body += ("\n\nEuclideanizing Flows is not in this run: with its authors' settings (1000 epochs, full batch) "
                 "one shape takes 20–35 min here. An earlier run of it under this protocol (quoted in issue 16, not "
                 "re-measured here) gave on Angle 2.59 mm, 585 of 1000 steps inside, λmax(sym ∂f/∂x) = +172 and "
                 "14.7 ms per query; `run_peer.py --method ef` reproduces it.")
    body += ("\n\nPaper figures (the extended NCDS paper, its own protocol): Euclideanizing Flows 0.72 mm, NCDS "
             "1.37 mm (LASA-2D means). 'steps inside': of 1000 grid steps, inside the demonstration region "
             "(higher is better). How the peers were run: benchmarks/peers/run_peer.py (module docstring); the "
             "settings of every run are in docs/benchmarks/peers.json.")
    write_report("peers", "Side by side with Euclideanizing Flows and ELCD (one protocol)", body)


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="command", required=True)
    e = sub.add_parser("export")
    e.add_argument("--out", default="/tmp/peers/data")
    e.add_argument("--shapes", nargs="+", default=SHAPES)
    e.set_defaults(func=cmd_export)
    r = sub.add_parser("report")
    r.add_argument("--results", default="/tmp/peers/results")
    r.add_argument("--shapes", nargs="+", default=SHAPES)
    r.add_argument("--seed", type=int, default=0)
    r.add_argument("--threads", type=int, default=2)
    r.add_argument("--reuse", help="an earlier peers.json: peers without results under --results keep its rows")
    r.set_defaults(func=cmd_report)
    a = p.parse_args()
    a.func(a)


if __name__ == "__main__":
    main()
