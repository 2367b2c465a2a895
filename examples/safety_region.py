"""Keep a latent reach-to-grasp skill inside its Riemannian safety region on the Panda.

A sphere on the demonstrations' path is avoided (the obstacle guard S_O), the motion keeps
to the demonstrated region (the data guard S_D), and during the run the sphere is moved
once: the region is reshaped without recalibrating or retraining anything. Meshcat shows
the robot, the sphere and, beside the robot, the latent safety map S = min(S_D, S_O) with
the encoded demonstrations and the latent trajectory; the replay is written as HTML and
the final map as PNG. The results (errors, clearance, guards, timing) are printed as JSON.

    python examples/safety_region.py                        # demo 0's start, move at 2 s
    python examples/safety_region.py --start 0:0,0,0.09     # demo 0's start, 9 cm higher
    python examples/safety_region.py --no-meshcat --no-move # timing only
"""

import argparse
import json

import numpy as np
import torch
from _common import SKILLS
from pydrake.geometry import Meshcat

from ncds_drake.errors import NCDSError
from ncds_drake.skill import Skill
from ncds_drake.systems.safety_region import (build_safety_region, default_obstacle_W, run_safety_region,
                                              shifted_start)


def parse_start(text: str, skill):
    """``3`` → demo 3; ``3:DX,DY,DZ`` → demo 3's start moved by (DX, DY, DZ) m."""
    demo, _, offset = text.partition(":")
    try:
        demo = int(demo)
        if not offset:
            return demo
        return shifted_start(skill, demo, [float(v) for v in offset.split(",")])
    except (ValueError, IndexError):
        raise NCDSError(f"--start must be DEMO or DEMO:DX,DY,DZ (metres), got {text!r}") from None


def main() -> dict:
    default_skill = SKILLS / "reach.skill" if (SKILLS / "reach.skill").exists() else SKILLS / "pose.skill"
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--skill", default=str(default_skill),
                   help=f"a 6-D pose latent skill (default: {default_skill.name})")
    p.add_argument("--duration", type=float, default=10.0, help="simulated seconds")
    p.add_argument("--start", default="0", help="DEMO (its start) or DEMO:DX,DY,DZ (that start moved, m)")
    p.add_argument("--move-at", type=float, default=2.0, help="time of the obstacle's move [s]")
    p.add_argument("--move-by", default="0,-0.05,0", help="the move DX,DY,DZ [m, world]")
    p.add_argument("--no-move", action="store_true", help="keep the obstacle where it starts")
    p.add_argument("--html", default="demo_output/safety_region.html", help="Meshcat replay file")
    p.add_argument("--png", default="demo_output/safety_region_map.png", help="latent safety map file")
    p.add_argument("--no-meshcat", action="store_true", help="no Meshcat, replay or map (for timing)")
    p.add_argument("--no-compile", action="store_true", help="run the torch model eagerly")
    a = p.parse_args()
    torch.set_num_threads(1)       # one state per query: a second thread only adds synchronisation

    skill = Skill.load(a.skill)
    obstacle = default_obstacle_W(skill)
    schedule = [] if a.no_move else [(a.move_at, obstacle + np.array([float(v) for v in a.move_by.split(",")]))]
    meshcat = None if a.no_meshcat else Meshcat()
    station = build_safety_region(skill, a.duration, start=parse_start(a.start, skill), obstacle=obstacle,
                                  schedule=schedule, meshcat=meshcat, compile=not a.no_compile)
    if meshcat is not None:
        print(f"Meshcat: {meshcat.web_url()}", flush=True)
    result = run_safety_region(station, html=None if meshcat is None else a.html,
                               png=None if meshcat is None else a.png)
    summary = {k: v for k, v in result.items() if not isinstance(v, list)}
    summary["obstacle_W"] = obstacle.tolist()
    summary["schedule"] = [(t, where.ravel().tolist()) for t, where in station.schedule]
    print(json.dumps(summary, indent=2))
    return result


if __name__ == "__main__":
    main()
