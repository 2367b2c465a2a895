"""Recorded-in-sim demonstrations against the issue's target: 3 scripted teleoperation
demos in draw_lasa train a skill that `simulate` replays to within 5 mm of the recorded
target.

The recorder runs headless (`record_scripted`: the interactive recorder's Diagram, the
sliders replaced by a script of three strokes converging to one end); the file is read
by `load_demonstrations`, the default certified skill trained on it with all defaults,
audited (`audit_skill`) and simulated in draw_lasa, where a skill in metres is drawn as
recorded (`Planar.fit` left out). Also measured: how closely the TCP followed the script,
and the real-time factor of the recorder, headless and as `ncds-drake record` runs it
(Meshcat, sliders, unpaced).

Run: python benchmarks/bench_record.py [--quick]   (--quick: a smoke run, nothing written)
"""

import argparse
import tempfile
from pathlib import Path

import numpy as np
import torch
from _common import table, write_report

from ncds_drake.data import load_demonstrations
from ncds_drake.evaluation.audit import AuditConfig, audit_skill
from ncds_drake.systems import load_scenario, simulate
from ncds_drake.systems.stations.record import (
    RecordingSession,
    build_recorder,
    record_scripted,
    scripted_strokes,
)
from ncds_drake.systems.stations.station import table_map_for
from ncds_drake.training.loop import TrainConfig
from ncds_drake.training.plain import train_skill

SCENARIO = "draw_lasa"
END = np.array([0.0, -0.05])                  # m about the scenario's centre
STROKES = [[[-0.08, 0.06], [-0.07, -0.02], END],
           [[0.0, 0.08], [0.04, 0.02], END],
           [[0.08, 0.06], [0.07, -0.02], END]]
TARGET_MM = 5.0
INTERACTIVE_SECONDS = 5.0


def verdict(ok: bool) -> str:
    return "met" if ok else "MISSED"


def interactive_real_time_factor(seconds: float) -> float:
    """The recorder as `ncds-drake record` builds it (Meshcat visualizer, pose sliders,
    buttons), unpaced, with no browser: simulated over wall seconds."""
    from pydrake.geometry import Meshcat
    session = RecordingSession(build_recorder(SCENARIO, Meshcat(port=0)))
    session.advance(seconds)
    return session.time / session.wall_seconds


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--quick", action="store_true", help="60 epochs and a coarse audit; print only")
    a = p.parse_args()
    torch.set_num_threads(1)
    folder = Path(tempfile.mkdtemp(prefix="bench_record_"))

    target, schedule = scripted_strokes(STROKES, home=np.zeros(2))
    recording = record_scripted(SCENARIO, target, schedule, out=folder / "demos.npz")
    tracking = max(np.linalg.norm(x - np.array([target(s + ti) for ti in t]), axis=1).max()
                   for s, t, x in zip(recording.start_times, recording.times, recording.positions))
    ends = np.linalg.norm(np.array([x[-1] for x in recording.positions]) - END, axis=1)

    dataset = load_demonstrations(recording.path, log=lambda line: None)
    skill = train_skill(dataset, train_config=TrainConfig(epochs=60, progress=False) if a.quick
                        else TrainConfig(progress=False))
    audit = audit_skill(skill, AuditConfig(grid=15, samples=300) if a.quick else AuditConfig())
    run = simulate(SCENARIO, skill)
    final_W = np.asarray(run["tcp_path"][-1])
    target_W = np.asarray(run["mapped_target"])
    final = 1e3 * float(np.linalg.norm(final_W - target_W))
    end_W = table_map_for(load_scenario(SCENARIO).space, None).to_world(END)     # where the script ends, world
    to_script = 1e3 * float(np.linalg.norm(final_W[:2] - end_W[:2]))
    interactive = interactive_real_time_factor(INTERACTIVE_SECONDS)

    rows = [["replay: final TCP error to the recorded target (3-D)", f"{final:.3f} mm", f"≤ {TARGET_MM:g} mm",
             verdict(final <= TARGET_MM)],
            ["replay: in the table plane", f"{run['final_error_mm']:.3f} mm", "", ""],
            ["replay: height", f"{run['final_height_error_mm']:.3f} mm", "", ""],
            ["replay: to the scripted end", f"{to_script:.3f} mm", "", ""],
            ["replay: path vs recorded demo 0 (paper 'DTWD')", f"{run['path_paper_dtwd_mm']:.2f} mm", "", ""],
            ["recorded ends from the scripted end (max of 3)", f"{1e3 * ends.max():.3f} mm", "", ""],
            ["TCP from the scripted target while recording (max)", f"{1e3 * tracking:.2f} mm", "", ""],
            ["training (default certified model)", f"{skill.metadata['training_seconds']:.1f} s, "
             f"{skill.metadata['epochs']} epochs", "", ""],
            ["certify: violating points", f"{audit['violations']} of "
             f"{sum(audit[k]['points'] for k in ('demo_region', 'beyond') if audit.get(k))}", "0",
             verdict(audit["violations"] == 0)],
            ["recording real-time factor, headless", f"{recording.real_time_factor:.2f}", "", "reported"],
            [f"recording real-time factor, as `record` runs (Meshcat, sliders; {INTERACTIVE_SECONDS:g} s)",
             f"{interactive:.2f}", "≥ 1 to keep real time", verdict(interactive >= 1)]]
    body = (table(["measurement", "value", "target", ""], rows) +
            f"\n\nThree strokes, {recording.simulated_seconds:.1f} s simulated, sampled at 100 Hz from the measured "
            f"TCP; {dataset.n_demos} demos of {min(len(p) for p in dataset.positions)}–"
            f"{max(len(p) for p in dataset.positions)} samples after the preparation (still start and end trimmed, "
            f"ends aligned). The skill is in {skill.units!r}, drawn at {run['scale_m_per_unit']:g} m per unit.")
    raw = {"final_error_mm": final, "final_in_plane_error_mm": run["final_error_mm"],
           "final_height_error_mm": run["final_height_error_mm"], "final_to_scripted_end_mm": to_script,
           "path_paper_dtwd_mm": run["path_paper_dtwd_mm"], "recorded_end_errors_mm": (1e3 * ends).tolist(),
           "tracking_max_mm": 1e3 * tracking, "training_seconds": skill.metadata["training_seconds"],
           "epochs": skill.metadata["epochs"], "certify_violations": audit["violations"],
           "recording_real_time_factor": recording.real_time_factor,
           "interactive_real_time_factor": interactive, "simulated_seconds": recording.simulated_seconds}
    if a.quick:
        print(body)
        return
    write_report("record", "Recorded-in-sim demonstrations: record → train → certify → simulate", body, raw)


if __name__ == "__main__":
    main()
