"""Speed of one velocity query and of rollouts (issue targets, on this machine):

- one velocity query of the default skill (the certified metric model, single state,
  ``Skill.velocity``) ≤ 0.25 ms;
- the paper's NCDS (D=2, 2×500 hidden): Gauss–Legendre quadrature against torchdiffeq
  dopri5 on the same network, each timed in float32 *and* float64 with a tolerance that
  dtype can reach (float32: rtol = atol = 1e-6; float64: 1e-10), agreement measured in
  the same dtype (≤ 1e-5 mm/s in float64), quadrature ≥ 20× faster;
- 100 grid integral curves × 1000 RK4 steps for the 2×500 NCDS ≤ 30 s.

Both skills are trained on LASA Angle so their weights are real ones (the 2×500 NCDS
briefly, 20 epochs). Raw numbers: docs/benchmarks/speed.json.
Run: python benchmarks/bench_speed.py [--threads 1]
"""

import argparse
import json
import time

import numpy as np
import torch
from _common import DOCS, table, write_report

from ncds_drake.data import load_lasa
from ncds_drake.evaluation.evaluate import EvalConfig, grid_curves
from ncds_drake.experiments.timing import per_call_ms
from ncds_drake.fields.config import FieldConfig
from ncds_drake.training.loop import TrainConfig
from ncds_drake.training.plain import train_skill

TOLERANCE = {torch.float32: 1e-6, torch.float64: 1e-10}   # what each dtype's dopri5 can reach


def ncds_rows(skill, states: np.ndarray, repeats: int) -> tuple[list, dict]:
    """Quadrature and dopri5 per dtype: time of one query, and their gap on ``states``."""
    rows, raw = [], {}
    for dtype in (torch.float32, torch.float64):
        s = skill.to(dtype)
        s.model.config.rtol = s.model.config.atol = TOLERANCE[dtype]
        x = torch.as_tensor(s.scaling.to_model(states), dtype=dtype)
        with torch.inference_mode():
            quad = per_call_ms(lambda: s.model(x[:1], "quadrature"), repeats)
            dopri = per_call_ms(lambda: s.model(x[:1], "dopri5"), max(20, repeats // 20))
            gap = float((s.model(x, "quadrature") - s.model(x, "dopri5")).abs().max()) * s.scaling.scale
        name = str(dtype).removeprefix("torch.")
        raw[name] = {"quadrature_ms": quad, "dopri5_ms": dopri, "dopri5_tol": TOLERANCE[dtype], "max_gap_mm_s": gap}
        rows += [[f"NCDS 2×500 query, quadrature K={s.config.nodes}, {name}", f"{quad:.3f} ms", "", ""],
                 [f"NCDS 2×500 query, dopri5 (rtol = atol = {TOLERANCE[dtype]:g}), {name}", f"{dopri:.3f} ms", "", ""],
                 [f"speed-up of quadrature over dopri5, {name}", f"{dopri / quad:.0f}×", "≥ 20×",
                  "met" if dopri / quad >= 20 else "MISSED"],
                 [f"max ‖f_quad − f_dopri5‖ over {len(states)} states, {name} [mm/s]", f"{gap:.1e}",
                  "≤ 1e-5" if dtype == torch.float64 else "", ("met" if gap <= 1e-5 else "MISSED")
                  if dtype == torch.float64 else ""]]
    return rows, raw


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--repeats", type=int, default=2000)
    p.add_argument("--threads", type=int, default=1, help="torch threads (default 1: a query is one small job)")
    a = p.parse_args()
    torch.set_num_threads(a.threads)

    ds = load_lasa("Angle")
    default = train_skill(ds, train_config=TrainConfig(progress=False))
    rng = np.random.default_rng(0)
    lo, hi = ds.bounds()
    states = rng.uniform(lo, hi, size=(200, 2))
    query = per_call_ms(lambda: default.velocity(states[0]), a.repeats)
    with torch.no_grad():
        torch_query = per_call_ms(lambda: default.field(torch.as_tensor(states[:1], dtype=torch.float32)),
                                  a.repeats // 4)
    with torch.no_grad():
        torch64 = default.to(torch.float64).field(torch.as_tensor(states)).numpy()
    agree = float(np.abs(default.velocity(states) - torch64).max())

    ncds = train_skill(ds, FieldConfig(dim=2, hidden=(500, 500)), TrainConfig(epochs=20, subsample=8, progress=False))
    rows_ncds, raw = ncds_rows(ncds, states, a.repeats)
    torch.set_num_threads(2)   # a batch of 100 curves is one large job: both cores
    t = time.perf_counter()
    grid_curves(ncds, EvalConfig(curves=100, steps=1001))
    curves_s = time.perf_counter() - t

    cfg = default.config
    rows = [[f"default skill query (`Skill.velocity`: metric, {cfg.chart} chart, {cfg.chart_layers} layers × "
             f"{cfg.chart_width}, numpy float64)", f"{query:.3f} ms", "≤ 0.25 ms", "met" if query <= 0.25 else "MISSED"],
            ["the same field through torch (`Skill.field`, float32, one state)", f"{torch_query:.3f} ms", "", ""],
            ["max ‖numpy − torch float64‖ over 200 states [mm/s]", f"{agree:.1e}", "", ""],
            *rows_ncds,
            ["100 grid curves × 1000 RK4 steps, NCDS 2×500 (2 threads)", f"{curves_s:.1f} s", "≤ 30 s",
             "met" if curves_s <= 30 else "MISSED"]]
    body = table(["measurement", "value", "target", ""], rows)
    body += (f"\n\n{a.threads} torch thread(s) for the single queries, 2 for the grid curves. The paper reports "
             "1.23 ms per integration step for its 2-D NCDS "
             "(Table time_comp). Velocities are in LASA mm/s (the Angle field's peak speed is about 60 mm/s). "
             "dopri5 is timed at a tolerance its dtype can reach: below float32's precision (1e-9 on float32 "
             "input) it only takes extra steps.")
    raw.update({"default_query_ms": query, "default_torch_query_ms": torch_query, "numpy_torch_gap_mm_s": agree,
                "grid_curves_s": curves_s, "threads": a.threads})
    (DOCS / "speed.json").write_text(json.dumps(raw, indent=2))
    write_report("speed", "Field speed", body)


if __name__ == "__main__":
    main()
