"""The loop record → train → certify → simulate, headless.

1. Record three demonstrations in draw_lasa by scripted teleoperation (the same Diagram as
   `ncds-drake record`, the sliders replaced by a script): three starts on the table, each
   stroke curving to one end, in table metres about the scenario's centre.
2. Train the default certified skill on the file (`ncds_drake.data.load_demonstrations`).
3. Certify it (`ncds_drake.evaluation.audit.audit_skill`).
4. Simulate it in draw_lasa: a skill in metres is drawn where it was recorded
   (`Planar.fit` follows the units).

    python examples/record_and_train.py --out /tmp/record_and_train [--quick]
"""

import argparse
import json
from pathlib import Path

import numpy as np
import torch

from ncds_drake.data import load_demonstrations
from ncds_drake.evaluation.audit import AuditConfig, audit_skill
from ncds_drake.systems import simulate
from ncds_drake.systems.stations.record import record_scripted, scripted_strokes
from ncds_drake.training.loop import TrainConfig
from ncds_drake.training.plain import train_skill

SCENARIO = "draw_lasa"
END = [0.0, -0.05]                # m about the scenario's centre: where the three strokes meet
STROKES = [[[-0.08, 0.06], [-0.07, -0.02], END],       # start, Bézier control point, end
           [[0.0, 0.08], [0.04, 0.02], END],
           [[0.08, 0.06], [0.07, -0.02], END]]


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", default="record_and_train_output", help="folder for demos.npz, the skill, the reports")
    p.add_argument("--quick", action="store_true", help="a short training and a coarse audit (a smoke run)")
    a = p.parse_args()
    torch.set_num_threads(1)      # small networks and one state per query: one thread is fastest
    out = Path(a.out)

    target, schedule = scripted_strokes(STROKES, home=np.zeros(2))
    recording = record_scripted(SCENARIO, target, schedule, out=out / "demos.npz")
    ends = np.array([x[-1] for x in recording.positions])
    print(f"1. recorded {len(recording.positions)} demos in {SCENARIO} ({recording.simulated_seconds:.1f} s simulated, "
          f"real-time factor {recording.real_time_factor:.2f}), ends {1e3 * np.abs(ends - END).max():.2f} mm from the "
          f"scripted end -> {recording.path}")

    dataset = load_demonstrations(recording.path)
    train = TrainConfig(epochs=60, progress=False) if a.quick else TrainConfig()
    skill = train_skill(dataset, train_config=train)
    skill_path = skill.save(out / "recorded.skill")
    print(f"2. trained the default ({skill.config.model}) skill in {skill.metadata['training_seconds']:.1f} s, "
          f"{skill.metadata['epochs']} epochs, units {skill.units!r} -> {skill_path}")

    audit = audit_skill(skill, AuditConfig(grid=15, samples=300) if a.quick else AuditConfig())
    print(f"3. certify: {audit['verdict']} ({audit['violations']} violating points)")

    result = simulate(SCENARIO, skill, html=out / "replay.html")
    print(f"4. simulated in {SCENARIO}: the TCP ended {result['final_error_mm']:.2f} mm (in the table plane) and "
          f"{result['final_height_error_mm']:.2f} mm (height) from the recorded target, "
          f"{result['scale_m_per_unit']:g} m per skill unit; replay {result['html']}")
    summary = {"recording": {"demos": len(recording.positions), "path": str(recording.path),
                             "real_time_factor": recording.real_time_factor},
               "skill": str(skill_path), "training_seconds": skill.metadata["training_seconds"],
               "certify": {"verdict": audit["verdict"], "violations": audit["violations"]},
               "simulate": {k: v for k, v in result.items() if not isinstance(v, list)}}
    (out / "summary.json").write_text(json.dumps(summary, indent=2, default=float))
    return summary


if __name__ == "__main__":
    main()
