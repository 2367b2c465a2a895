"""What every example shares: a scenario (bundled, or your YAML), a skill (given, or the
bundled default), one ``simulate`` call, a JSON summary."""

import argparse
import json
from pathlib import Path

import torch

from ncds_drake.skills import load_skill
from ncds_drake.systems import load_scenario, simulate

SKILLS = Path(__file__).resolve().parent.parent / "models" / "skills"


def parser(doc: str, default_skill: Path) -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=doc, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--skill", default=str(default_skill), help=f"skill file (default: bundled {default_skill.name})")
    p.add_argument("--scenario", help="a scenario YAML file instead of the bundled one")
    p.add_argument("--duration", type=float)
    p.add_argument("--html", help="write the Meshcat replay here")
    p.add_argument("--meshcat", action="store_true", help="serve Meshcat while simulating")
    return p


def summary(result: dict) -> dict:
    return {k: v for k, v in result.items() if not isinstance(v, list)}


def main(scenario_name: str, doc: str, default_skill: Path = SKILLS / "angle.skill") -> dict:
    a = parser(doc, default_skill).parse_args()
    torch.set_num_threads(1)       # one state per query: a second thread only adds synchronisation
    result = simulate(load_scenario(a.scenario or scenario_name), load_skill(a.skill), a.duration, html=a.html,
                      meshcat=a.meshcat)
    print(json.dumps(summary(result), indent=2))
    return result
