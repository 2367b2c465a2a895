"""Speed of the NCDS field (issue targets, on this machine):

- one velocity query (D=2, 2×500 hidden, single state) ≤ 0.25 ms, ≥ 20× faster than
  torchdiffeq dopri5 on the same network, agreeing to 1e-5;
- 100 grid integral curves × 1000 RK4 steps for a 2×500 skill ≤ 30 s.

The 2×500 skill is trained briefly (20 epochs) on LASA Angle so its weights are real ones.
Run: python benchmarks/bench_speed.py
"""

import argparse
import time

import numpy as np
import torch
from _common import table, write_report

from ncds_drake.data import load_lasa
from ncds_drake.evaluation.evaluate import EvalConfig, grid_curves
from ncds_drake.experiments.timing import per_call_ms
from ncds_drake.fields.config import FieldConfig
from ncds_drake.training.loop import TrainConfig
from ncds_drake.training.plain import train_skill


def per_call(fn, repeats: int) -> float:
    """Median seconds per call over ``repeats`` calls (after a warm-up)."""
    return per_call_ms(fn, repeats) / 1e3


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--repeats", type=int, default=2000)
    p.add_argument("--dopri-tol", type=float, default=1e-9, help="dopri5 rtol and atol")
    a = p.parse_args()

    ds = load_lasa("Angle")
    skill = train_skill(ds, FieldConfig(dim=2, hidden=(500, 500)),
                        TrainConfig(epochs=20, subsample=8, progress=False))
    rng = np.random.default_rng(0)
    lo, hi = ds.bounds()
    x = rng.uniform(lo, hi, size=(1, 2))
    quad = per_call(lambda: skill.velocity(x[0]), a.repeats)

    model = skill.model
    model.config.rtol = model.config.atol = a.dopri_tol
    xt = torch.as_tensor(skill.scaling.to_model(x), dtype=torch.float32)
    with torch.inference_mode():
        dopri = per_call(lambda: model(xt, "dopri5"), max(20, a.repeats // 20))
        s64 = skill.to(torch.float64)
        s64.model.config.rtol = s64.model.config.atol = a.dopri_tol
        states = torch.as_tensor(skill.scaling.to_model(rng.uniform(lo, hi, size=(200, 2))), dtype=torch.float64)
        gap_64 = (s64.model(states, "quadrature") - s64.model(states, "dopri5")).abs().max().item() * skill.scaling.scale
        gap_32 = (model(states.float(), "quadrature").double()
                  - s64.model(states, "dopri5")).abs().max().item() * skill.scaling.scale

    t = time.perf_counter()
    grid_curves(skill, EvalConfig(curves=100, steps=1001))
    curves_s = time.perf_counter() - t

    rows = [
        [f"one velocity query, Gauss–Legendre K={skill.config.nodes} (`Skill.velocity`, float32)",
         f"{quad * 1e3:.3f} ms", "≤ 0.25 ms",
         "met" if quad <= 0.25e-3 else "MISSED"],
        [f"one velocity query, torchdiffeq dopri5 (tol {a.dopri_tol:g})", f"{dopri * 1e3:.3f} ms", "", ""],
        ["speed-up of quadrature over dopri5", f"{dopri / quad:.0f}×", "≥ 20×", "met" if dopri / quad >= 20 else "MISSED"],
        ["max ‖f_quad − f_dopri5‖ over 200 states, float64 [mm/s]", f"{gap_64:.1e}", "≤ 1e-5",
         "met" if gap_64 <= 1e-5 else "MISSED"],
        ["same, quadrature in float32 (the default dtype) [mm/s]", f"{gap_32:.1e}", "", ""],
        ["100 grid curves × 1000 RK4 steps, 2×500", f"{curves_s:.1f} s", "≤ 30 s", "met" if curves_s <= 30 else "MISSED"],
    ]
    body = table(["measurement", "value", "target", ""], rows)
    body += ("\n\nThe paper reports 1.23 ms per integration step for its 2-D NCDS (Table time_comp). "
             "Velocities are in LASA mm/s; the field's peak speed on Angle is about 60 mm/s.")
    write_report("speed", "NCDS field speed", body)


if __name__ == "__main__":
    main()
