"""Grasp and drop the soft object wherever it lies, judged from one camera image.

The object is put at one of three table positions (pose, colour and light varied); the
image-conditioned grasp skill (frozen small CNN, trained head, conditional NCDS in the pose
state) takes the hand to it, and the drop skill, conditioned on the same first image,
carries on to the drop pose. The results (which object the image was read as, where the
hand went, the real-time factor) are printed as JSON; ``--html`` writes a Meshcat replay.

    python examples/vision_grasp.py                      # all three positions, seed 0
    python examples/vision_grasp.py --position 2 --html vision.html
    python examples/vision_grasp.py --hold live          # re-encode every frame (30 Hz)
"""

import argparse
import json

import torch
from _common import SKILLS

from ncds_drake.skill import Skill
from ncds_drake.systems.vision_grasp import simulate_vision_grasp

SUMMARY = ("position", "predicted_at_start", "went_to", "grasp_error_mm", "reached_right_object",
           "grasp_seconds", "drop_final_error_mm", "real_time_factor", "hold")


def main() -> list:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--grasp", default=str(SKILLS / "vision_grasp.skill"))
    p.add_argument("--drop", default=str(SKILLS / "vision_drop.skill"), help="'' for grasp only")
    p.add_argument("--position", type=int, choices=[0, 1, 2], help="one position (default: all three)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--duration", type=float, default=10.0)
    p.add_argument("--hold", default="first", choices=["first", "live"])
    p.add_argument("--html", help="Meshcat replay of the (last) run")
    a = p.parse_args()
    torch.set_num_threads(1)
    grasp, drop = Skill.load(a.grasp), (Skill.load(a.drop) if a.drop else None)
    results = []
    for position in ([a.position] if a.position is not None else [0, 1, 2]):
        r = simulate_vision_grasp(grasp, drop, html=a.html, position=position, seed=a.seed,
                                  duration=a.duration, hold=a.hold)
        results.append({k: r.get(k) for k in SUMMARY})
    print(json.dumps(results, indent=1))
    return results


if __name__ == "__main__":
    main()
