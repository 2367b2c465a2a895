"""The Drake scenarios against the issue's targets, with the bundled Angle skill
(models/skills/angle.skill, the default certified model):

- draw_lasa: final TCP error ≤ 1 mm from the mapped target; path within the paper's
  metric ≤ 3 mm of the mapped demonstration;
- push_recovery: a 20 N push for 0.2 s; the hand ends within 1 mm of the target, and the
  distance to the unperturbed run shrinks over time;
- obstacle: minimum clearance > 0 over 25 starts on a grid around the demos, all reach
  the target (within 5 mm); the same from every demonstration's start (the scenario's
  own), and demo 0's without the turn towards the target (``towards_target: false``);
- real-time factor ≥ 1.0 for 10 s of draw_lasa (plant 1 kHz, field 200 Hz), without and
  with Meshcat (recording the replay).
Run: python benchmarks/bench_sim.py [--skill FILE] [--grid 5]
"""

import argparse
import dataclasses
import os
from pathlib import Path

import numpy as np
from _common import table, write_report

from ncds_drake.errors import NCDSError
from ncds_drake.skills import load_skill
from ncds_drake.systems import load_scenario, simulate
from ncds_drake.systems.stations.scenario import Push

DEFAULT = Path(__file__).resolve().parent.parent / "models" / "skills" / "angle.skill"


def verdict(ok: bool) -> str:
    return "met" if ok else "MISSED"


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--skill", default=str(DEFAULT))
    p.add_argument("--grid", type=int, default=5, help="obstacle starts: grid × grid")
    a = p.parse_args()
    skill = load_skill(a.skill)
    rows = []

    draw = simulate("draw_lasa", skill)
    rows += [["draw_lasa: final error", f"{draw['final_error_mm']:.2f} mm", "≤ 1 mm", verdict(draw["final_error_mm"] <= 1)],
             ["draw_lasa: path vs mapped demo (paper 'DTWD')", f"{draw['path_paper_dtwd_mm']:.2f} mm", "≤ 3 mm",
              verdict(draw["path_paper_dtwd_mm"] <= 3)],
             ["draw_lasa: real-time factor, no Meshcat (10 s)", f"{draw['real_time_factor']:.2f}", "≥ 1.0",
              verdict(draw["real_time_factor"] >= 1)]]

    from pydrake.geometry import Meshcat
    meshcat = Meshcat(port=0)
    shown = simulate("draw_lasa", skill, meshcat=meshcat)
    rows.append(["draw_lasa: real-time factor, Meshcat + recording (10 s)", f"{shown['real_time_factor']:.2f}", "",
                 "reported"])

    pushed_scn = load_scenario("push_recovery")
    pushed = simulate(pushed_scn, skill)
    calm = simulate(dataclasses.replace(pushed_scn, push=Push()), skill)
    gap = np.linalg.norm(np.array(pushed["tcp_path"]) - np.array(calm["tcp_path"]), axis=1)
    t = np.array(pushed["times"])
    after = t >= pushed_scn.push.start + pushed_scn.push.duration
    peak = int(np.argmax(np.where(after, gap, -1)))
    shrinking = bool(np.all(np.diff(gap[peak:]) <= 1e-6))
    rows += [["push_recovery: final error", f"{pushed['final_error_mm']:.2f} mm", "≤ 1 mm",
              verdict(pushed["final_error_mm"] <= 1)],
             ["push_recovery: largest gap to the unpushed run", f"{1e3 * gap[peak]:.1f} mm at t = {t[peak]:.2f} s", "", ""],
             ["push_recovery: gap at the end", f"{1e3 * gap[-1]:.2f} mm", "≤ 5 mm", verdict(1e3 * gap[-1] <= 5)],
             ["push_recovery: gap shrinks monotonically after its peak", "yes" if shrinking else
              f"no (grows by up to {1e3 * max(0.0, np.max(np.diff(gap[peak:]))):.3f} mm per 10 ms)", "shrinks",
              verdict(shrinking)]]

    scn = load_scenario("obstacle")
    lo, hi = skill.dataset.bounds()
    pad = 0.1 * (hi - lo)
    gx, gy = np.meshgrid(np.linspace(lo[0] - pad[0], hi[0] + pad[0], a.grid),
                         np.linspace(lo[1] - pad[1], hi[1] + pad[1], a.grid))
    start0 = skill.dataset.positions[scn.start_demo][0]
    clearances, errors, refused = [], [], 0
    for x in np.stack([gx.ravel(), gy.ravel()], axis=1):
        try:
            r = simulate(dataclasses.replace(scn, start_offset=(x - start0).tolist()), skill)
        except NCDSError:
            refused += 1   # a start inside the (inflated) obstacle
            continue
        clearances.append(r["min_clearance_m"])
        errors.append(r["final_error_mm"])
        print(f"  start {np.round(x, 1)}: clearance {1e3 * r['min_clearance_m']:.1f} mm, "
              f"final error {r['final_error_mm']:.2f} mm", flush=True)
    demo_runs = {}                # the scenario's own start, and every other demo's, as the user runs it
    for k in range(len(skill.dataset.positions)):
        try:
            demo_runs[k] = simulate(dataclasses.replace(scn, start_demo=k), skill)
        except NCDSError:
            continue
        print(f"  demo {k} start: final error {demo_runs[k]['final_error_mm']:.2f} mm", flush=True)
    unturned = simulate(dataclasses.replace(scn, space=dataclasses.replace(scn.space, towards_target=False)), skill)
    n = len(clearances)
    demo_errors = [r["final_error_mm"] for r in demo_runs.values()]
    rows += [[f"obstacle: from the demos' starts, reaching the target (≤ 5 mm; {len(demo_runs)} of "
              f"{len(skill.dataset.positions)} starts clear of it)", f"{sum(e <= 5 for e in demo_errors)} of "
              f"{len(demo_runs)}", f"{len(demo_runs)} of {len(demo_runs)}", verdict(all(e <= 5 for e in demo_errors))],
             ["obstacle: from the demos' starts, worst final error / min clearance",
              f"{max(demo_errors):.2f} mm / {1e3 * min(r['min_clearance_m'] for r in demo_runs.values()):.1f} mm",
              "", ""],
             [f"obstacle: demo {scn.start_demo}'s start without the turn towards the target (`towards_target: "
              "false`): final error", f"{unturned['final_error_mm']:.1f} mm", "", "reported"]]
    rows += [[f"obstacle: min clearance over {n} grid starts ({refused} refused: inside the obstacle)",
              f"{1e3 * min(clearances):.1f} mm", "> 0", verdict(min(clearances) > 0)],
             ["obstacle: starts reaching the target (≤ 5 mm)", f"{sum(e <= 5 for e in errors)} of {n}",
              f"{n} of {n}", verdict(all(e <= 5 for e in errors))],
             ["obstacle: worst final error", f"{max(errors):.2f} mm", "", ""]]
    body = table(["measurement", "value", "target", ""], rows)
    body += (f"\n\nSkill: `{os.path.relpath(a.skill)}` ({skill.metadata.get('dataset')}, model `{skill.config.model}`), mapped "
             f"{draw['scale_m_per_unit'] * 1e3:.2f} mm per LASA mm onto the table. Clearance is the TCP's "
             "horizontal distance to the cylinder's surface; the modulation keeps a 25 mm margin for the finger pads.")
    keys = ("final_error_mm", "path_paper_dtwd_mm", "real_time_factor", "wall_seconds")
    raw = {"skill": os.path.relpath(a.skill), "draw_lasa": {k: draw[k] for k in keys},
           "draw_lasa_meshcat": {k: shown[k] for k in keys},
           "push_recovery": {**{k: pushed[k] for k in keys}, "gap_mm": (1e3 * gap).tolist(), "times": t.tolist(),
                             "gap_shrinks_after_peak": shrinking},
           "obstacle": {"starts": len(clearances) + refused, "refused": refused, "min_clearance_m": clearances,
                        "final_error_mm": errors,
                        "demo_starts": {k: {key: r[key] for key in ("final_error_mm", "min_clearance_m",
                                                                    "path_paper_dtwd_mm", "real_time_factor")}
                                        for k, r in demo_runs.items()},
                        "demo_start_without_turn": {key: unturned[key] for key in ("final_error_mm", "min_clearance_m")}}}
    write_report("simulation", "Drake scenarios on the simulated Panda", body, raw)


if __name__ == "__main__":
    main()
