"""Keep a latent reach-to-grasp skill inside its Riemannian safety region on the Panda.

A sphere on the demonstrations' path is avoided (the obstacle guard S_O), the motion keeps
to the demonstrated region (the data guard S_D), and during the run the sphere is moved
once: the region is reshaped without recalibrating or retraining anything. Meshcat shows
the robot, the sphere and, beside the robot, the latent safety map S = min(S_D, S_O) with
the encoded demonstrations and the latent trajectory; the replay is written as HTML and
the final map as PNG.

    python examples/safety_region.py                         # demo 0's start, move at 2 s
    python examples/safety_region.py --offset 0,0.09,0       # demo 0's start, 9 cm to the side
"""

import dataclasses
import json

import numpy as np
import torch
from _common import SKILLS, parser, summary

from ncds_drake.skills import load_skill
from ncds_drake.systems import load_scenario, simulate
from ncds_drake.systems.stations.station import safety_spheres


def main() -> dict:
    p = parser(__doc__, SKILLS / "reach.skill")
    p.add_argument("--offset", help="DX,DY,DZ: the start moved by this [m]")
    p.add_argument("--move-at", type=float, default=2.0, help="time of the obstacle's move [s] (0: no move)")
    p.add_argument("--move-by", default="0,-0.05,0", help="the move DX,DY,DZ [m, world]")
    p.add_argument("--png", default="demo_output/safety_region_map.png", help="latent safety map file")
    a = p.parse_args()
    torch.set_num_threads(1)
    skill, scenario = load_skill(a.skill), load_scenario(a.scenario or "safety_region")
    if a.offset:
        scenario = dataclasses.replace(scenario, start_offset=[*map(float, a.offset.split(",")), 0.0, 0.0, 0.0])
    if a.move_at > 0:
        sphere = scenario.space.obstacles[0]
        where = safety_spheres(scenario, skill, scenario.space.centre).centres[0] + np.fromstring(a.move_by, sep=",")
        moved = dataclasses.replace(sphere, schedule=[[a.move_at, *where]])
        scenario = dataclasses.replace(scenario, space=dataclasses.replace(scenario.space, obstacles=[moved]))
    result = simulate(scenario, skill, a.duration, html=a.html or "demo_output/safety_region.html", meshcat=True,
                      png=a.png)
    print(json.dumps(summary(result), indent=2))
    return result


if __name__ == "__main__":
    main()
