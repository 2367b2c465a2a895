"""The latent-skill Drake scenarios against the issue's targets, with the bundled latent
skills (models/skills/pose.skill, models/skills/panda_v.skill; `make skill` retrains them):

- full_pose: the final pose within 2 mm and 0.5° of the target, the TCP path within 8 mm of the
  demonstration (issue 16);
- joint_space: the V-shape skill reproduced, its target reached within 5 mm at the TCP;
- full_pose and joint_space at real-time factor ≥ 1.5 (issue 19) (plant 1 kHz, latent field 100 Hz,
  the scenarios' float64 numpy query; ``--compile``: the AOTInductor query from the compile
  cache, whose one-off build or load time is reported, not counted).
Every start demonstration is run for ``--duration`` simulated seconds.
Run: python benchmarks/bench_latent_sim.py [--duration 10]
"""

import argparse
import dataclasses
import time
from pathlib import Path

import torch
from _common import table, write_report

from ncds_drake.skills import load_skill
from ncds_drake.systems import load_scenario, simulate

SKILLS = Path(__file__).resolve().parent.parent / "models" / "skills"


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--duration", type=float, default=10.0)
    p.add_argument("--demos", type=int, nargs="*", help="start demos (default: every demo of each skill)")
    p.add_argument("--rate", type=float, help="latent field rate [Hz] (default: the scenario's latent_field_rate)")
    p.add_argument("--compile", action="store_true", help="the compiled query (compile: true) instead of numpy")
    a = p.parse_args()
    torch.set_num_threads(1)
    rows, raw = [], []
    for name, file in (("full_pose", "pose.skill"), ("joint_space", "panda_v.skill")):
        skill = load_skill(SKILLS / file)
        start = time.perf_counter()
        if a.compile:
            skill.compile(progress=True)
        compile_s = time.perf_counter() - start
        scenario = dataclasses.replace(load_scenario(name), compile=a.compile)
        rate = a.rate or scenario.latent_field_rate
        for demo in (a.demos if a.demos else range(skill.dataset.n_demos)):
            r = simulate(dataclasses.replace(scenario, latent_field_rate=rate, start_demo=demo), skill, a.duration)
            if name == "full_pose":
                error = f"{r['final_position_error_mm']:.3f} mm, {r['final_orientation_error_deg']:.4f}°"
                ok = r["final_position_error_mm"] <= 2.0 and r["final_orientation_error_deg"] <= 0.5
                path_ok = "met" if r["path_paper_dtwd_mm"] <= 8.0 else "MISSED"
            else:
                error = f"{r['final_tcp_error_mm']:.2f} mm (joints {r['final_joint_error_rad']:.4f} rad)"
                ok = r["final_tcp_error_mm"] <= 5.0
                path_ok = ""
            rtf = r["real_time_factor"]
            raw.append({"scenario": name, "field_hz": rate, "start_demo": demo, "compile_s": compile_s,
                        **{k: v for k, v in r.items() if isinstance(v, (int, float, str, bool))}})
            rows.append([name, f"{rate:g}", demo, error, "met" if ok else "MISSED",
                         f"{r['path_paper_dtwd_mm']:.1f}", path_ok, f"{rtf:.2f}", "met" if rtf >= 1.5 else "MISSED",
                         f"{compile_s:.0f}"])
    body = (table(["scenario", "field [Hz]", "start demo", "final error (TCP)", "target", "TCP path vs demo, paper "
                   "'DTWD' [mm]", "≤ 8 mm", "real-time factor", "≥ 1.5", "compile [s]"], rows)
            + "\n\nTargets (issue 16): full_pose final error ≤ 2 mm and 0.5°, path ≤ 8 mm; joint_space within 5 mm "
              "from every start. Real-time factor ≥ 1.5: issue 19."
            + f"\n\n{a.duration:g} s simulated per run; plant 1 kHz, latent field at the rate shown (zero-order hold), "
              "one torch thread, no Meshcat; the latent query "
              + ("compiled (AOTInductor, from the compile cache)." if a.compile else "in float64 numpy (`fast_query`)."))
    write_report("latent_sim", "Latent skills on the Panda: full_pose and joint_space", body, raw)


if __name__ == "__main__":
    main()
