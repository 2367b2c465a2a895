"""What every example shares: get a skill (given, or the bundled default), run a scenario."""

import argparse
import json
from pathlib import Path

from ncds_drake.skill import Skill
from ncds_drake.systems.simulate import simulate

SKILLS = Path(__file__).resolve().parent.parent / "models" / "skills"
DEFAULT_SKILL = SKILLS / "angle.skill"


def main(scenario_name: str, doc: str, default_skill: Path = DEFAULT_SKILL) -> dict:
    p = argparse.ArgumentParser(description=doc)
    p.add_argument("--skill", default=str(default_skill), help=f"skill file (default: bundled {default_skill.name})")
    p.add_argument("--duration", type=float)
    p.add_argument("--html", help="write the Meshcat replay here")
    p.add_argument("--meshcat", action="store_true", help="serve Meshcat while simulating")
    a = p.parse_args()
    result = simulate(Skill.load(a.skill), scenario_name, a.duration, html=a.html, meshcat=a.meshcat)
    summary = {k: v for k, v in result.items() if not isinstance(v, list)}
    print(json.dumps(summary, indent=2))
    return result
