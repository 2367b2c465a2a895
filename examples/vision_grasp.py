"""Grasp and drop the soft toy wherever it lies, judged from one camera image.

The toy is put at one of three table positions (pose, colour and light varied); the
image-conditioned grasp skill (frozen small CNN, trained head, conditional NCDS in the pose
state) takes the hand to it, and the drop skill, conditioned on the same first image,
carries on to the drop pose. Printed: which object the image was read as, where the hand
went, the real-time factor; ``--html`` writes a Meshcat replay of the last run.

    python examples/vision_grasp.py                      # all three positions, seed 0
    python examples/vision_grasp.py --position 2 --html vision.html
    python examples/vision_grasp.py --hold live          # re-encode every camera frame (30 Hz)
"""

import dataclasses
import json

import torch
from _common import SKILLS, parser

from ncds_drake.skills import load_skill
from ncds_drake.systems import load_scenario, simulate

SUMMARY = ("position", "predicted_at_start", "went_to", "grasp_error_mm", "reached_right_object",
           "grasp_seconds", "drop_final_error_mm", "real_time_factor", "hold")


def main() -> list:
    p = parser(__doc__, SKILLS / "vision_grasp.skill")
    p.add_argument("--position", type=int, choices=[0, 1, 2], help="one position (default: all three)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--hold", default="first", choices=["first", "live"])
    a = p.parse_args()
    torch.set_num_threads(1)
    skill, scenario = load_skill(a.skill), load_scenario(a.scenario or "vision_grasp")
    results = []
    for position in ([a.position] if a.position is not None else [0, 1, 2]):
        vision = dataclasses.replace(scenario.vision, position=position, seed=a.seed, hold=a.hold)
        r = simulate(dataclasses.replace(scenario, vision=vision), skill, a.duration, html=a.html)
        results.append({k: r.get(k) for k in SUMMARY})
    print(json.dumps(results, indent=1))
    return results


if __name__ == "__main__":
    main()
