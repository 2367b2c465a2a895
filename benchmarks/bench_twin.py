"""One NCDS query through torch against its numpy twin (``fields/ncds_numpy.py``), in one run
on one torch thread.

Rows: the bundled conditional skills (``vision_grasp``, ``vision_drop``: 6-D pose, image
condition; ``lasa_target``, ``lasa_shape``: 2-D), each at task 0's encoded condition through
``ConditionalSkill.velocity_at`` (the twin in float32, as its weights), and a plain 2-D NCDS
skill (``--model ncds``, the default architecture, briefly trained on LASA Angle) through
``Skill.velocity``. Each time: the median of single-state calls after a warm-up; the error is
the largest relative difference from the torch path over a demonstration's samples.
Run alone: python benchmarks/bench_twin.py [--repeats N]
"""

import argparse
from pathlib import Path

import numpy as np
import torch
from _common import table, write_report

from ncds_drake.data import load_lasa
from ncds_drake.experiments.timing import per_call_ms
from ncds_drake.fields.config import FieldConfig
from ncds_drake.skills import load_skill
from ncds_drake.training.loop import TrainConfig
from ncds_drake.training.plain import train_skill

SKILLS = Path(__file__).resolve().parent.parent / "models" / "skills"
CONDITIONAL = ("vision_grasp", "vision_drop", "lasa_target", "lasa_shape")


def with_and_without(skill, query, states: np.ndarray, repeats: int) -> dict:
    """Times and outputs of ``query`` with the skill's twin and with it set aside (torch)."""
    out = {}
    twin = skill.fast_field
    for label, field in (("twin", twin), ("torch", None)):
        skill.fast_field = field
        try:
            out[f"{label}_ms"] = per_call_ms(lambda: query(states[0]), repeats)
            out[label] = np.array([query(x) for x in states])
        finally:
            skill.fast_field = twin
    error = float(np.abs(out["twin"] - out["torch"]).max() / np.abs(out["torch"]).max())
    return {"twin_ms": out["twin_ms"], "torch_ms": out["torch_ms"], "relative_error": error}


def conditional_row(name: str, repeats: int) -> dict:
    skill = load_skill(SKILLS / f"{name}.skill")
    encoded, x_star = skill.encode_condition(skill.condition_of(0))
    states = skill.tasks[0].positions[0][::10]
    row = with_and_without(skill, lambda x: skill.velocity_at(x, encoded, x_star), states, repeats)
    return {"skill": f"{name}.skill", "kind": "conditional", "dim": skill.dim, "hidden": list(skill.config.hidden),
            **row}


def plain_ncds_row(repeats: int) -> dict:
    data = load_lasa("Angle")
    skill = train_skill(data, FieldConfig(dim=2, model="ncds"), TrainConfig(epochs=5, progress=False))
    row = with_and_without(skill, skill.velocity, data.positions[0][::10], repeats)
    return {"skill": "NCDS on Angle (--model ncds)", "kind": "plain", "dim": 2, "hidden": list(skill.config.hidden),
            **row}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--repeats", type=int, default=2000)
    a = p.parse_args()
    torch.set_num_threads(1)
    rows = [conditional_row(name, a.repeats) for name in CONDITIONAL] + [plain_ncds_row(a.repeats)]
    body = table(["skill", "kind", "D", "hidden", "torch query [ms]", "numpy twin [ms]", "speed-up",
                  "vs torch (relative)"],
                 [[r["skill"], r["kind"], r["dim"], "×".join(map(str, r["hidden"])), f"{r['torch_ms']:.3f}",
                   f"{r['twin_ms']:.3f}", f"{r['torch_ms'] / r['twin_ms']:.1f}×", f"{r['relative_error']:.1e}"]
                  for r in rows])
    body += ("\n\nOne torch thread; the median of single-state calls after a warm-up. The twin computes in the "
             "model's dtype, float32 for these skills as for their torch path, so the two differ by float32 "
             "rounding. Method: the script's docstring.\n")
    write_report("twin", "One NCDS query: torch against its numpy twin", body, raw={"rows": rows})


if __name__ == "__main__":
    main()
