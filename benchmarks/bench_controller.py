"""One step of the Cartesian impedance controller, three ways, interleaved in one run.

- ``numpy``: the law in numpy (``native=False``), the inputs checked in Python first;
- ``native, Python checks``: the native law, the inputs checked and the twist held to the
  Cartesian limits in Python first (what the controller did up to 2a235ad);
- ``native, one call``: the native call checks the inputs and holds the twist itself
  (``CartesianImpedanceController._checked_tau``, the default now).

Each is the controller's whole command (``_CalcCommand``: input ports read, checks, Drake's
kinematics, the law, clipping) on the same 200 states near the postures the scenarios hold,
for the drawing and the pose gains. The variants run in alternating rounds, so a machine whose
speed drifts (this VM's does, by ±30% over minutes) slows them alike; the figure is the median
over rounds of the mean per step. Outputs are compared too: the largest torque difference
from the numpy variant, and whether the flags agree.
Run alone: python benchmarks/bench_controller.py [--rounds 9]
"""

import argparse
import time

import numpy as np
from _common import table, write_report
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform, RollPitchYaw
from pydrake.multibody.plant import MultibodyPlant

from ncds_drake.systems.controller import CartesianImpedanceController
from ncds_drake.systems.stations.chain import DRAWING_GAINS, POSE_GAINS
from ncds_drake.systems.stations.panda import HOME_Q, add_panda

STATES = 200
VARIANTS = ("numpy", "native, Python checks", "native, one call")


def panda_plant() -> MultibodyPlant:
    plant = MultibodyPlant(time_step=0.001)
    add_panda(plant)
    plant.Finalize()
    return plant


def controllers(plant, gains) -> dict:
    """The three variants; the second is the native controller with its one-call path set aside."""
    numpy_law = CartesianImpedanceController(plant, gains=gains, q_nominal=HOME_Q, native=False)
    checked_first = CartesianImpedanceController(plant, gains=gains, q_nominal=HOME_Q, native=True)
    checked_first._checked_tau = lambda context, x: None
    one_call = CartesianImpedanceController(plant, gains=gains, q_nominal=HOME_Q, native=True)
    return dict(zip(VARIANTS, (numpy_law, checked_first, one_call)))


def contexts(controller, inputs) -> list:
    out = []
    for x, X_des, V_des in inputs:
        context = controller.CreateDefaultContext()
        controller.GetInputPort("plant_state").FixValue(context, x)
        controller.GetInputPort("desired_pose").FixValue(context, X_des)
        controller.GetInputPort("desired_velocity").FixValue(context, V_des)
        out.append(context)
    return out


def scenario_inputs(plant, rng) -> list:
    """States near the scenarios' postures and speeds, targets near the hand."""
    out = []
    for _ in range(STATES):
        q = HOME_Q + np.r_[rng.uniform(-0.3, 0.3, 7), 0.0, 0.0]
        x = np.concatenate([q, np.r_[rng.normal(0.0, 0.2, 7), 0.0, 0.0]])
        X_des = RigidTransform(RollPitchYaw(rng.normal(0.0, 0.2, 3) + [np.pi, 0.0, 0.0]),
                               rng.normal([0.45, 0.0, 0.3], 0.1))
        out.append((x, X_des, rng.normal(0.0, 0.1, 6)))
    return out


def measure(label: str, gains, rounds: int, rng) -> list:
    plant = panda_plant()
    systems = controllers(plant, gains)
    inputs = scenario_inputs(plant, rng)
    ctx = {name: contexts(system, inputs) for name, system in systems.items()}
    value = AbstractValue.Make((np.zeros(plant.num_actuated_dofs()), False, False, False))
    results = {}
    for name, system in systems.items():       # the outputs, and a warm-up
        outputs = []
        for context in ctx[name]:
            system._CalcCommand(context, value)
            tau, saturated, limited, fault = value.get_value()
            outputs.append((np.array(tau), saturated, limited, fault))
        results[name] = outputs
    seconds = {name: [] for name in systems}
    for _ in range(rounds):
        for name, system in systems.items():
            calc, contexts_of = system._CalcCommand, ctx[name]
            start = time.perf_counter()
            for context in contexts_of:
                calc(context, value)
            seconds[name].append((time.perf_counter() - start) / len(contexts_of))
    reference = results["numpy"]
    rows = []
    for name in systems:
        diff = max(float(np.abs(a[0] - b[0]).max()) for a, b in zip(results[name], reference))
        flags = all(a[1:] == b[1:] for a, b in zip(results[name], reference))
        rows.append({"gains": label, "variant": name, "us_per_step": 1e6 * float(np.median(seconds[name])),
                     "us_per_round": [1e6 * s for s in seconds[name]], "max_torque_difference": diff,
                     "flags_agree": flags})
    return rows


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--rounds", type=int, default=9)
    a = p.parse_args()
    rng = np.random.default_rng(0)
    rows = [r for label, gains in (("drawing", DRAWING_GAINS), ("pose", POSE_GAINS))
            for r in measure(label, gains, a.rounds, rng)]
    base = {r["gains"]: r["us_per_step"] for r in rows if r["variant"] == "numpy"}
    body = table(["gains", "variant", "one step [µs]", "at 1 kHz [s per simulated s]", "against numpy",
                  "largest torque difference from numpy [N·m]", "flags agree"],
                 [[r["gains"], r["variant"], f"{r['us_per_step']:.1f}", f"{r['us_per_step'] * 1e-3:.3f}",
                   f"{r['us_per_step'] / base[r['gains']]:.2f}×", f"{r['max_torque_difference']:.1e}",
                   "yes" if r["flags_agree"] else "NO"] for r in rows])
    body += (f"\n\n{STATES} states near the scenarios' postures, {a.rounds} alternating rounds, the median of "
             "the rounds' mean step. A step is the controller's `_CalcCommand` (its inputs fixed in the context, "
             "so reading a port is a cached Eval); in a simulation the profile's controller row also holds the "
             "output ports' calls. Method: the script's docstring.\n")
    write_report("controller", "One impedance-controller step: numpy, native after Python checks, one native call",
                 body, raw={"rows": rows})


if __name__ == "__main__":
    main()
