"""Where a simulated second goes: every scenario profiled system by system, with its
real-time factor, against the issue's targets (10 s of each, without Meshcat):

- real-time factor ≥ 1.5 in every scenario, ≥ 3 in draw_lasa;
- everything but the field ≤ 0.35 s per simulated second (profiled, same run);
- and, reported beside it, the real-time factor of a third run drawn in Meshcat and
  recorded for the replay.

The bundled scenarios run as they are (``compile: auto``): a plain skill from its native
library, a latent or modulated skill from its AOTInductor package where the compile cache
holds one (``compile: true`` builds it, minutes once per machine), else, as a conditional
skill always, from its numpy query. The rows named "numpy" run the latent scenarios again
with ``compile: false``, what a machine without those packages runs. The "field query"
column says which query ran.

Method. Before the Diagram is built, the calc callbacks of our Python LeafSystems (the
methods their ports, cache entries and events call) are wrapped with perf_counter
accumulators that keep *exclusive* time: a callback's own seconds, less those of the
callbacks it evaluates through its input ports, so nothing is counted twice. Drake's C++
systems have no Python callbacks: the plant step is timed afterwards on the run's own states
(sampled every 10 ms, between steps; in a fresh station context, the plant's discrete update at each state
with the torque the controller gave there), the loggers by publishing each once more at the
end state. The camera renders inside the skill's read of its condition, timed there. What
is left of the run's wall time is the framework (the Simulator's event handling, the
plumbing between ports). The wrappers' own cost is calibrated and shown on its own row. The
real-time factor is the median of ``--repeats`` (3) more, unwrapped runs through
``simulate``'s own ``advance`` (one run on this VM varies by ±20%; every run's is in the JSON).

``--baseline REV`` (a git revision, or a checkout's directory) runs the same measurement on
that code, scenario by scenario interleaved with this tree's, and compares both the times
and what the runs measured (final errors, clearances, reach): each scenario runs in a fresh
process, the tree's package put first on its path.
Run: python benchmarks/bench_profile.py [--duration 10] [--scenarios ...] [--baseline HEAD]
"""

import argparse
import dataclasses
import functools
import importlib
import json
import os
import shutil
import subprocess
import sys
import tarfile
import tempfile
import time
from collections import defaultdict
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent
SKILLS = REPO / "models" / "skills"
LOG_PERIOD = 0.01          # s: the replay's state samples
#: scenario label → (bundled scenario, skill file, what changes)
SCENARIOS = {
    "draw_lasa": ("draw_lasa", "angle.skill", {}),
    "push_recovery": ("push_recovery", "angle.skill", {}),
    "obstacle": ("obstacle", "angle.skill", {}),
    "full_pose": ("full_pose", "pose.skill", {}),
    "joint_space": ("joint_space", "panda_v.skill", {}),
    "safety_region": ("safety_region", "reach.skill", {}),
    "vision_grasp": ("vision_grasp", "vision_grasp.skill", {}),
    "vision_grasp_live": ("vision_grasp", "vision_grasp.skill", {"hold": "live"}),
    "full_pose numpy": ("full_pose", "pose.skill", {"compile": False}),
    "joint_space numpy": ("joint_space", "panda_v.skill", {"compile": False}),
    "safety_region numpy": ("safety_region", "reach.skill", {"compile": False}),
}
#: row label → (module, class, methods) of the Python callbacks timed; a class or method
#: that a tree lacks is skipped
TIMED = {
    "field update": [("skill_base", "SkillSystem", ("_update",))],
    "modulation, phase switch": [("modulation_system", "ModulationSystem", ("_calc",)),
                                 ("phase_switch", "PhaseSwitch", ("_update", "_calc_velocity"))],
    "controller": [("torque_command", "TorqueCommandSystem", ("_CalcCommand", "_CalcTorque", "_CalcSaturated"))],
    "TCP pose": [("tcp", "TcpPose", ("_calc_pose", "_calc_position"))],
    "skill state": [("end_effector", "EndEffectorState", ("_calc_state",)),
                    ("pose", "PoseState", ("_calc_state",)), ("joint", "JointState", ("_calc_state",))],
    "command": [("end_effector", "EndEffectorCommand", ("_calc_velocity", "_calc_pose")),
                ("pose", "PoseCommand", ("_calc_velocity", "_calc_pose"))],
    "camera": [("conditional_system", "ConditionalSkillSystem", ("_raw_condition",)),
               ("image_swap", "ImageSwap", ("_calc",))],
    "push": [("perturbation", "PushSource", ("_CalcSpatialForces",))],
}
FIELD = ("field update", "modulation, phase switch")
ROWS = [*TIMED, "plant step", "loggers", "framework", "profiler overhead"]


class Accumulators:
    """Exclusive seconds and calls per label of the wrapped callbacks."""

    def __init__(self):
        self.seconds, self.calls = defaultdict(float), defaultdict(int)
        self._stack = []
        self.on = True

    def wrap(self, label: str, fn):
        stack, seconds, calls, clock = self._stack, self.seconds, self.calls, time.perf_counter

        @functools.wraps(fn)
        def timed(*args, **kwargs):
            if not self.on:
                return fn(*args, **kwargs)
            stack.append(0.0)
            start = clock()
            try:
                return fn(*args, **kwargs)
            finally:
                elapsed = clock() - start
                inner = stack.pop()
                seconds[label] += elapsed - inner
                calls[label] += 1
                if stack:
                    stack[-1] += elapsed
        return timed


def wrapper_cost(acc: Accumulators, n: int = 20000) -> float:
    """Seconds one wrapped call adds (a wrapped no-op against the bare one, best of 5)."""
    bare = lambda: None  # noqa: E731
    timed = Accumulators().wrap("calibration", bare)
    best = []
    for f in (bare, timed) * 5:
        start = time.perf_counter()
        for _ in range(n):
            f()
        best.append((time.perf_counter() - start) / n)
    return max(0.0, min(best[1::2]) - min(best[0::2]))


def patch(acc: Accumulators) -> tuple[list, list]:
    """Wrap the TIMED callbacks in place; returns what to restore and the "Class.method" names
    this tree lacks (their time, if the tree has it elsewhere, falls to the framework row)."""
    undo, missing = [], []
    for label, targets in TIMED.items():
        for module, name, methods in targets:
            try:
                cls = getattr(importlib.import_module(f"ncds_drake.systems.{module}"), name)
            except (ImportError, AttributeError):
                missing.append(name)
                continue
            for method in methods:
                if method in vars(cls):
                    undo.append((cls, method, vars(cls)[method]))
                    setattr(cls, method, acc.wrap(label, vars(cls)[method]))
                else:
                    missing.append(f"{name}.{method}")
    return undo, missing


def scenario_of(label: str, compile: bool):
    from ncds_drake.systems import load_scenario
    name, _, change = SCENARIOS[label]
    sc = dataclasses.replace(load_scenario(name), compile=compile and change.get("compile", load_scenario(name).compile))
    if "hold" in change:
        sc = dataclasses.replace(sc, vision=dataclasses.replace(sc.vision, hold=change["hold"]))
    return sc


def profiled_advance(run, duration: float):
    """``simulate.advance`` in steps of LOG_PERIOD, sampling between them the plant state and
    the controller's torque for the plant replay; returns (context, wall seconds, samples, the
    time reached, the error that stopped the run or None). The torque evaluated at a sample is
    the one the next step uses (from the cache), so it counts as run time; reading the state
    does not."""
    from pydrake.systems.analysis import Simulator
    simulator = Simulator(run.diagram)
    context = simulator.get_mutable_context()
    plant = run.station.plant
    plant_context = plant.GetMyMutableContextFromRoot(context)
    plant.SetPositions(plant_context, run.station.q0)
    controller = run.chain.systems["controller"]
    torque, controller_context = controller.GetOutputPort("torque"), controller.GetMyContextFromRoot(context)
    samples, error = [], None
    start = time.perf_counter()
    try:
        simulator.Initialize()
        wall = time.perf_counter() - start
        for k in range(1, int(round(duration / LOG_PERIOD)) + 1):
            start = time.perf_counter()
            simulator.AdvanceTo(min(k * LOG_PERIOD, duration))
            u = torque.Eval(controller_context)
            wall += time.perf_counter() - start
            samples.append((plant.GetPositionsAndVelocities(plant_context), np.array(u)))
    except RuntimeError as exc:           # the run stopped (a NaN, a state inside an obstacle)
        wall += time.perf_counter() - start
        error = f"stopped at t={context.get_time():.3f} s: {exc}"
    return context, wall, samples, context.get_time(), error


def plant_step_seconds(station, samples) -> float:
    """Mean seconds of one plant step, replayed on a fresh station context at the samples."""
    diagram, plant = station.diagram, station.plant
    context = diagram.CreateDefaultContext()
    plant_context = diagram.GetMutableSubsystemContext(plant, context)
    actuation = diagram.GetInputPort("actuation")
    scratch = plant.CreateDefaultContext()                  # its state receives the step's result
    next_state = scratch.get_mutable_state()
    total = 0.0
    for x, u in samples:
        plant.SetPositionsAndVelocities(plant_context, x)
        actuation.FixValue(context, u)
        start = time.perf_counter()
        plant.CalcForcedUnrestrictedUpdate(plant_context, next_state)    # the plant's step
        total += time.perf_counter() - start
    return total / len(samples)


def logger_seconds(run, context, duration: float, repeats: int = 50) -> float:
    """Seconds per simulated second of the run's loggers: one more publish of each at the end
    state (its input already evaluated), times the samples it took per simulated second. (In
    a run that stopped, a logger whose input cannot be evaluated there is left out.)"""
    total = 0.0
    for logger in run.loggers.values():
        logger_context = logger.GetMyContextFromRoot(context)
        samples = logger.FindLog(context).num_samples()
        start = time.perf_counter()
        try:
            for _ in range(repeats):
                logger.ForcedPublish(logger_context)
        except RuntimeError:
            continue
        total += (time.perf_counter() - start) / repeats * samples / duration
    return total


def behaviour(result: dict) -> dict:
    """What a run measured (its scalars, without the timing ones), and its TCP path."""
    timing = ("wall_seconds", "real_time_factor", "duration")
    out = {k: v for k, v in result.items() if isinstance(v, (bool, int, float)) and k not in timing
           and not k.startswith("field_update_ms")}
    out["tcp_path"] = result["tcp_path"]
    return out


def query_kind(skill) -> str:
    """How the run's skill (the chain's) was queried: numpy, its native library (a plain skill)
    or its AOTInductor package."""
    if getattr(skill, "compiled", None) is None:
        return "numpy"
    return "native" if skill.kind == "plain" else "AOTInductor"


def meshcat_factor(sc, skill, duration: float) -> float:
    """The real-time factor of one more run, drawn in a Meshcat (served on a free port) and
    recorded for the replay at 32 frames per second, as ``simulate --html`` runs it."""
    from pydrake.geometry import Meshcat, MeshcatParams

    from ncds_drake.systems.stations.simulate import advance, build_run
    viewer = Meshcat(MeshcatParams(port=0))
    _, wall = advance(build_run(sc, skill, viewer), duration)
    return duration / wall


def measure(label: str, duration: float, compile: bool, repeats: int = 3) -> dict:
    """Profile one scenario in this process (both runs): seconds per simulated second by row."""
    import ncds_drake
    from ncds_drake.skills import load_skill
    from ncds_drake.systems.stations import results
    from ncds_drake.systems.stations.simulate import advance, build_run
    sc = scenario_of(label, compile)
    skill = load_skill(SKILLS / SCENARIOS[label][1])
    acc = Accumulators()
    undo, missing = patch(acc)
    try:
        run = build_run(sc, skill)
        acc.seconds.clear(), acc.calls.clear()
        context, wall, samples, reached, error = profiled_advance(run, duration)
        acc.on = False
        plant_step = plant_step_seconds(run.station, samples) / run.station.scenario.time_step
        loggers = logger_seconds(run, context, reached)
    finally:
        for cls, method, fn in undo:
            setattr(cls, method, fn)
    rtf_meshcat = None
    factors = []
    if error is None:
        plain = build_run(sc, skill)
        plain_context, plain_wall = advance(plain, duration)
        result = results.measure(plain, plain_context, duration, plain_wall)
        measured = behaviour(result)
        factors = [result["real_time_factor"]] + [duration / advance(build_run(sc, skill), duration)[1]
                                                  for _ in range(repeats - 1)]
        rtf = float(np.median(factors))
        rtf_meshcat = meshcat_factor(sc, skill, duration)
    else:    # the same run again would stop at the same place: the factor is the profiled run's
        rtf, measured = reached / wall, {"error": error}
    per = 1.0 / reached
    query = query_kind(run.chain.skill)
    rows = {name: acc.seconds.get(name, 0.0) * per for name in TIMED}
    calls = sum(n for name, n in acc.calls.items())
    overhead = calls * wrapper_cost(acc) * per
    rows.update({"plant step": plant_step, "loggers": loggers, "profiler overhead": overhead})
    rows["framework"] = wall * per - sum(rows.values())
    non_field = sum(v for k, v in rows.items() if k not in FIELD and k != "profiler overhead")
    return {"scenario": label, "query": query, "code": str(Path(ncds_drake.__file__).parent), "duration": reached,
            "error": error,
            "real_time_factor": rtf, "real_time_factors": factors, "real_time_factor_meshcat": rtf_meshcat,
            "profiled_wall_per_second": wall * per,
            "seconds_per_simulated_second": rows, "non_field": non_field,
            "field": sum(rows[k] for k in FIELD), "calls_per_simulated_second": {k: v * per for k, v in acc.calls.items()},
            "behaviour": measured, "untimed_callbacks": missing}


def worker(a) -> None:
    import torch
    torch.set_num_threads(1)
    out = [measure(label, a.duration, not a.no_compile, a.repeats) for label in a.scenarios]
    Path(a.out).write_text(json.dumps(out))


def baseline_tree(ref: str, into: Path) -> Path:
    """A package root for the code of ``ref`` (a directory in the repository's layout, or a
    git revision): ncds_drake/ with systems/ and models/ inside, as the editable install maps them."""
    source = Path(ref)
    if not source.is_dir():
        source = into / "checkout"
        source.mkdir()
        archive = into / "checkout.tar"
        subprocess.run(["git", "-C", str(REPO), "archive", "-o", str(archive), ref, "ncds_drake", "systems", "models"],
                       check=True)
        with tarfile.open(archive) as tar:
            tar.extractall(source, filter="data")
    root = into / "package"
    shutil.copytree(source / "ncds_drake", root / "ncds_drake", ignore=shutil.ignore_patterns("__pycache__"))
    shutil.copytree(source / "systems", root / "ncds_drake" / "systems", ignore=shutil.ignore_patterns("__pycache__"))
    (root / "ncds_drake" / "models").symlink_to((source / "models").resolve())
    return root


def run_worker(labels, a, folder: Path, package: Path | None) -> list:
    out = folder / f"{'baseline' if package else 'tree'}_{labels[0]}.json"
    env = dict(os.environ)
    if package is not None:
        env["PYTHONPATH"] = os.pathsep.join([str(package), env.get("PYTHONPATH", "")])
    command = [sys.executable, str(Path(__file__).resolve()), "--worker", "--out", str(out), "--duration",
               str(a.duration), "--repeats", str(a.repeats), "--scenarios", *labels] + (
                   ["--no-compile"] if a.no_compile else [])
    subprocess.run(command, check=True, env=env, cwd=Path(__file__).resolve().parent)
    return json.loads(out.read_text())


def verdict(ok: bool) -> str:
    return "met" if ok else "MISSED"


def profile_table(measured: list) -> str:
    from _common import table
    header = ["scenario", "field query", "real-time factor", "target", "with Meshcat recording"] + ROWS + [
        "field", "everything but the field", "≤ 0.35"]
    rows = []
    for m in measured:
        target = 3.0 if m["scenario"] == "draw_lasa" else 1.5
        s = m["seconds_per_simulated_second"]
        rows.append([m["scenario"], m.get("query", "—"), f"{m['real_time_factor']:.2f}",
                     f"≥ {target:g}: {verdict(m['real_time_factor'] >= target)}",
                     "—" if m.get("real_time_factor_meshcat") is None else f"{m['real_time_factor_meshcat']:.2f}"]
                    + [f"{s[r]:.3f}" for r in ROWS] + [f"{m['field']:.3f}", f"**{m['non_field']:.3f}**",
                                                        verdict(m["non_field"] <= 0.35)])
    stopped = [f"- {m['scenario']}: {m['error']} (profiled up to there)" for m in measured if m.get("error")]
    return table(header, rows) + ("\n\nRuns that stopped:\n" + "\n".join(stopped) if stopped else "")


def comparison(before: list, after: list) -> str:
    from _common import table
    rows = []
    for b, a in zip(before, after):
        mb, ma = b["behaviour"], a["behaviour"]
        if "error" in mb or "error" in ma:
            gap, what = "—", f"before: {mb.get('error', 'ran through')}; after: {ma.get('error', 'ran through')}"
        else:
            gap = f"{1e3 * np.linalg.norm(np.asarray(ma['tcp_path']) - np.asarray(mb['tcp_path']), axis=1).max():.4f}"
            changed = [f"{k} {mb[k]:.4g} → {ma[k]:.4g}" for k in ma if k != "tcp_path" and k in mb
                       and not np.isclose(float(ma[k]), float(mb[k]), rtol=1e-9, atol=1e-12)]
            what = "; ".join(changed) if changed else "all equal"
        rows.append([a["scenario"], f"{b['real_time_factor']:.2f} → {a['real_time_factor']:.2f}",
                     f"{b['non_field']:.3f} → {a['non_field']:.3f}", f"{b['field']:.3f} → {a['field']:.3f}", gap, what])
    return table(["scenario", "real-time factor", "everything but the field [s/s]", "field [s/s]",
                  "largest TCP path gap [mm]", "what the run measured (before → after, where they differ)"], rows)


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--duration", type=float, default=10.0, help="simulated seconds per scenario (default 10)")
    p.add_argument("--repeats", type=int, default=3,
                   help="unprofiled runs per scenario; the real-time factor is their median (default 3)")
    p.add_argument("--scenarios", nargs="+", default=list(SCENARIOS), choices=list(SCENARIOS))
    p.add_argument("--baseline", help="also profile this code (a git revision or a checkout's directory) and compare")
    p.add_argument("--no-compile", action="store_true",
                   help="every query in numpy (compile: false), and no separate 'numpy' rows (a quick check)")
    p.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    p.add_argument("--out", help=argparse.SUPPRESS)
    a = p.parse_args()
    if a.worker:
        return worker(a)
    if a.no_compile:
        a.scenarios = [label for label in a.scenarios if "compile" not in SCENARIOS[label][2]]
    import torch
    from _common import write_report
    torch.set_num_threads(1)     # as in the workers (the report's machine line says so)
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        package = baseline_tree(a.baseline, folder) if a.baseline else None
        before, after = [], []
        for label in a.scenarios:
            print(f"{label} ...", flush=True)
            if package is not None:
                before += run_worker([label], a, folder, package)
            after += run_worker([label], a, folder, None)
    body = (profile_table(after) + f"\n\nSeconds per simulated second ({a.duration:g} s of each scenario, plant "
            "1 kHz, fields at the scenarios' rates, no Meshcat but in the column that says so, one torch "
            "thread). The field is the skills' "
            "updates and the planar modulation; the camera renders when the skill reads its image (once with "
            "`hold: first`, once a frame of `vision.camera_rate`, 30 Hz, with `live`). The real-time factor "
            f"is the median of {a.repeats} unprofiled runs, the Meshcat one a single run. Method: the script's docstring.")
    untimed = sorted({name for m in after for name in m.get("untimed_callbacks", [])})
    if untimed:
        body += f" Callbacks this tree lacks (their time, if any, is in the framework row): {', '.join(untimed)}."
    raw = {"profile": [{k: v for k, v in m.items() if k != "behaviour"} for m in after]}
    if package is not None:
        body += (f"\n\n## Against `{a.baseline}`\n\nEach scenario ran in a fresh process, the baseline's first, "
                 "then this tree's.\n\n" + comparison(before, after))
        raw["baseline"] = {"ref": a.baseline,
                           "profile": [{k: v for k, v in m.items() if k != "behaviour"} for m in before],
                           "behaviour": [{k: v for k, v in m["behaviour"].items() if k != "tcp_path"} for m in before]}
    raw["behaviour"] = [{k: v for k, v in m["behaviour"].items() if k != "tcp_path"} for m in after]
    write_report("profile", "Per-step cost of the scenarios, system by system", body, raw)


if __name__ == "__main__":
    main()
