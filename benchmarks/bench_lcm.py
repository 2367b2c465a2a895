"""draw_lasa over LCM (``hardware: lcm``) against the issue's targets, with the bundled Angle
skill (models/skills/angle.skill):

- the final TCP position within 1 mm of where the all-in-one ``simulate("draw_lasa")``
  lands, over memq:// (the stand-in driver and the station in one process, in lockstep) and
  over UDP with the stand-in (``ncds-drake sim-driver``) in a second process;
- real-time factor ≥ 1 with the stand-in in a second process: both run paced to the wall
  clock, so the achieved factor is at most 1 and says whether the link kept up; beside it
  the share of the driver's steps that had a fresh command, the commands' age (mean, p99;
  the driver drops them at 100 ms) and the controller's unpaced factor (simulated seconds
  per CPU second of the station's process).
Run: python benchmarks/bench_lcm.py [--skill FILE] [--duration 10] [--url udpm://...]
"""

import argparse
import dataclasses
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch
from _common import table, write_report

from ncds_drake.errors import NCDSError
from ncds_drake.skills import load_skill
from ncds_drake.systems import load_scenario, simulate
from ncds_drake.systems.stations.scenario import Lcm
from ncds_drake.systems.stations.simulate import build_run, run_scenario

DEFAULT = Path(__file__).resolve().parent.parent / "models" / "skills" / "angle.skill"


def verdict(ok: bool) -> str:
    return "met" if ok else "MISSED"


def gap_mm(a, b) -> float:
    return 1e3 * float(np.linalg.norm(np.asarray(a["tcp_path"][-1]) - np.asarray(b["tcp_path"][-1])))


def over_udp(skill_file, scenario, duration, folder: Path) -> tuple[dict, dict, float]:
    """The station here, the stand-in in a second process, both paced: (result, the driver's
    command statistics, the station's CPU seconds over the run)."""
    path = folder / "draw_lasa_lcm.yaml"
    path.write_text(f"name: draw_lasa_lcm\nhardware: lcm\nlcm: {{url: '{scenario.lcm.url}'}}\nspace: !Planar {{}}\n")
    stats_file = folder / "driver.json"
    driver = subprocess.Popen([sys.executable, "-m", "ncds_drake.cli", "sim-driver", "--skill", str(skill_file),
                               "--scenario", str(path), "--json", str(stats_file)],
                              stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        for line in driver.stdout:
            print(f"  {line.rstrip()}", flush=True)
            if "ready" in line:
                break
        else:
            raise NCDSError("the stand-in driver did not come up")
        run = build_run(path, load_skill(skill_file))
        cpu = time.process_time()
        result = run_scenario(run, duration)
        cpu = time.process_time() - cpu
    finally:
        driver.send_signal(signal.SIGINT)
        tail = driver.communicate(timeout=60)[0]
        print("  " + tail.strip().replace("\n", "\n  "), flush=True)
    return result, json.loads(stats_file.read_text()), cpu


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--skill", default=str(DEFAULT))
    p.add_argument("--duration", type=float, default=10.0, help="simulated seconds of draw_lasa (default 10)")
    p.add_argument("--url", default="udpm://239.255.76.67:7667?ttl=0", help="the UDP run's LCM URL")
    a = p.parse_args()
    torch.set_num_threads(1)
    skill = load_skill(a.skill)
    ref = simulate("draw_lasa", skill, duration=a.duration)
    print(f"in-process simulation: {ref['real_time_factor']:.2f}× real time", flush=True)

    memq_scenario = dataclasses.replace(load_scenario("draw_lasa"), hardware="lcm", lcm=Lcm(url="memq://"))
    run = build_run(memq_scenario, skill)
    memq = run_scenario(run, a.duration)
    lock = run.station.lockstep.command_stats()
    path_gap = 1e3 * float(np.max(np.linalg.norm(np.asarray(memq["tcp_path"]) - np.asarray(ref["tcp_path"]), axis=1)))
    print(f"memq:// lockstep: {gap_mm(memq, ref):.5f} mm from the simulation's end", flush=True)
    rows = [["memq:// lockstep: final position vs the in-process simulation", f"{gap_mm(memq, ref):.4f} mm", "≤ 1 mm",
             verdict(gap_mm(memq, ref) <= 1)],
            ["memq:// lockstep: largest gap along the path", f"{path_gap:.3f} mm", "", "reported"],
            ["memq:// lockstep: steps with a fresh command; command age", f"{100 * lock['fresh_share']:.1f}%; "
             f"{lock['command_age_mean_ms']:.2f} ms", "", "reported"],
            ["memq:// lockstep: real-time factor (both diagrams, one process, unpaced)",
             f"{memq['real_time_factor']:.2f}", "", "reported"]]

    udp_scenario = dataclasses.replace(memq_scenario, lcm=Lcm(url=a.url))
    raw = {"skill": os.path.relpath(a.skill), "duration": a.duration,
           "simulated": {k: ref[k] for k in ("final_error_mm", "real_time_factor")},
           "memq": {"final_gap_mm": gap_mm(memq, ref), "path_gap_mm": path_gap,
                    "final_error_mm": memq["final_error_mm"], "real_time_factor": memq["real_time_factor"], **lock}}
    with tempfile.TemporaryDirectory() as folder:
        try:
            udp, driver, cpu = over_udp(a.skill, udp_scenario, a.duration, Path(folder))
        except NCDSError as exc:
            rows.append(["UDP, stand-in in a second process", f"failed: {exc}", "", "MISSED"])
            raw["udp"] = {"error": str(exc)}
        else:
            unpaced = a.duration / cpu
            age_p99 = driver["command_age_p99_ms"]
            rows += [["UDP: final position vs the in-process simulation", f"{gap_mm(udp, ref):.3f} mm", "≤ 1 mm",
                      verdict(gap_mm(udp, ref) <= 1)],
                     ["UDP: real-time factor achieved (both paced to the wall clock)",
                      f"{udp['real_time_factor']:.3f}", "≥ 1 (0.99: kept up)", verdict(udp["real_time_factor"] >= 0.99)],
                     ["UDP: the controller's unpaced real-time factor (per CPU second)", f"{unpaced:.2f}", "≥ 1",
                      verdict(unpaced >= 1)],
                     ["UDP: driver steps with a command applied / a fresh one",
                      f"{100 * driver['applied_share']:.1f}% / {100 * driver['fresh_share']:.1f}%", "", "reported"],
                     ["UDP: command age at the driver, mean / p99",
                      f"{driver['command_age_mean_ms']:.2f} / {age_p99:.2f} ms", "< 100 ms (expiry)",
                      verdict(age_p99 < 100)]]
            raw["udp"] = {"url": a.url, "final_gap_mm": gap_mm(udp, ref), "final_error_mm": udp["final_error_mm"],
                          "real_time_factor": udp["real_time_factor"], "station_cpu_seconds": cpu,
                          "unpaced_real_time_factor": unpaced, "statuses": udp["statuses"], "driver": driver}
    body = table(["measurement", "value", "target", ""], rows)
    body += (f"\n\n{a.duration:g} s of draw_lasa with `{os.path.relpath(a.skill)}`; the in-process simulation ran "
             f"at {ref['real_time_factor']:.2f}× real time here. In lockstep the driver publishes the status of each "
             "plant step half a step before it and the station answers in time, so the loop has the simulation's "
             "timing; the paths differ by the fingers (the link holds them at the start) and by when the skill "
             "reads the state (the simulated plant steps before the skill's update at the same instant). Over UDP "
             "both processes keep their own clock; a command is applied from the first driver step after it arrives.")
    write_report("lcm", "draw_lasa over LCM: the station and the stand-in driver", body, raw)


if __name__ == "__main__":
    main()
