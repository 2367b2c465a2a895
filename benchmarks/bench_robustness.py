"""Randomised closed-loop campaign: the bundled skills on the Panda under pushes, moving
obstacles, joint measurement noise and a weakened actuator, against the issue's targets
(0 non-finite torques, 0 limit violations, 0 obstacle entries; reach rates and the push
curve reported as measured).

Every run draws, from a seed derived from (scenario, run index):
- a start inside or outside the demonstrations' region (planar: uniform in the demos' box
  grown 1.4×; pose and joints: half on a demo's first half, half off a demo's start by up to
  ± 4 cm, ± 0.15 rad (pose) or ± 0.15 rad per joint), drawn again while the arm there would
  penetrate the table (19 of the first 99 joint-space draws did);
- a push on the hand: 0–60 N, 0.1–0.5 s, starting at 0.1–0.6 s, horizontal (planar) or in any
  direction, applied by fixing the plant's spatial-force input between simulation segments;
- where the scenario has an obstacle: its placement near the path and a pursuit of the hand
  at 0–0.2 m/s for 0.5–1.5 s (``PursuingObstacles``), never closer to the target than its
  extent + 1 cm; the modulation gets the obstacles' velocities too and bends the velocity
  relative to them (planar: ``modulate``'s ``velocities``; the safety region's latent
  modulation: ``SafetyField.modulate_relative``);
- joint measurement noise (σ_q = 1e-4 rad, σ_v = 1e-3 rad/s, ``JointMeasurementNoise``) on
  everything the chain measures, and one arm actuator's effort limit halved (or none).
push_recovery's runs are the push curve: at rest at the target, a grid of magnitudes ×
directions × durations at t = 0.2 s, noise on, full effort limits, 3 s simulated.

Each scenario's Diagram is built once per worker process and halved actuator, and reused:
every run resets the Context and simulates 2 s. Judged on the true plant (not the noisy measurement): the
commanded torque (every plant step) is finite and within the effort limits; q within the
position limits + 1 mrad and v within the velocity limits; the TCP outside every obstacle
(the results' clearance: horizontal to a cylinder, 3-D to a sphere); the final error to the
target at the horizon, reached within 5 mm.
Run: python benchmarks/bench_robustness.py [--workers 2] [--on-fault raise|stop] [--quick [--out DIR]]
"""

import argparse
import dataclasses
import time
from dataclasses import dataclass
from pathlib import Path

import _common
import numpy as np
import torch
from _common import table, write_report
from pydrake.math import RigidTransform
from pydrake.multibody.math import SpatialForce
from pydrake.multibody.plant import ExternallyAppliedSpatialForce
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import LogVectorOutput

from ncds_drake.errors import NCDSError
from ncds_drake.experiments.backend import run_tasks
from ncds_drake.skills import load_skill
from ncds_drake.systems import load_scenario
from ncds_drake.systems.joint import N_ARM
from ncds_drake.systems.joint_noise import PANDA_SIGMA_Q, PANDA_SIGMA_V
from ncds_drake.systems.moving_obstacle import PlanarCylinders
from ncds_drake.systems.stations.chain import add_skill_chain
from ncds_drake.systems.stations.disturbed import disturbed_station, scale_effort_limit
from ncds_drake.systems.stations.panda import TCP_FRAME
from ncds_drake.systems.stations.results import joint_tcp
from ncds_drake.systems.stations.scenario import Joint, Planar, Push
from ncds_drake.systems.stations.station import R_DRAWING, build_station, solve_start

SKILLS = Path(__file__).resolve().parent.parent / "models" / "skills"
SEED = 20
SKILL_OF = {"draw_lasa": "angle", "push_recovery": "angle", "obstacle": "angle", "full_pose": "pose",
            "joint_space": "panda_v", "safety_region": "reach"}
ORDER = list(SKILL_OF)
HORIZON = 2.0             # s simulated per run (sized in docs/benchmarks/robustness.md) …
PUSH_HORIZON = 3.0        # … and per push-curve run (the field is slow near its target)
RUNS = {"draw_lasa": 620, "obstacle": 100, "full_pose": 80, "joint_space": 80, "safety_region": 36}   # + 84 push
QUICK_RUNS = {"draw_lasa": 2, "obstacle": 2, "full_pose": 1, "joint_space": 1, "safety_region": 1}
PUSH_MAGNITUDES = (0.0, 10.0, 20.0, 30.0, 40.0, 50.0, 60.0)   # N
PUSH_DIRECTIONS = 4                                            # horizontal, evenly spaced
PUSH_DURATIONS = (0.1, 0.3, 0.5)                               # s
PUSH_START = 0.2                                               # s
QUICK_PUSH = [(0.0, 0, 0.1), (30.0, 2, 0.3), (60.0, 5, 0.5)]
MAX_FORCE, MAX_OBSTACLE_SPEED = 60.0, 0.2                      # N, m/s
REACHED_MM = 5.0
Q_TOLERANCE = 1e-3                                             # rad beyond the position limits
VELOCITY_LIMIT = np.array([2.175] * 4 + [2.61] * 3)            # rad/s (panda_facts)
CLEARANCE_PERIOD = 0.005   # s between clearance samples (the hand moves < 1 mm in between)
OBSTACLE_PERIOD = 0.005    # s between the moving obstacles' steps
PUSH_AFTER = 0.3           # s after a push still counted as its motion (velocity limits by cause)
ROLLOUT_DT = 0.02          # s, the undisturbed field's rollout (the reach a run can have)
OUTSIDE = 0.05            # a start is outside the demos' region beyond 5 % of their box's diagonal


@dataclass
class Built:
    """One scenario's Diagram, reused across runs."""

    name: str
    skill: object
    station: object            # the disturbed station (its diagram is the wrapper)
    disturbed: object
    diagram: object
    simulator: object
    loggers: dict
    effort_limit: np.ndarray


_BUILT: dict = {}
_SKILLS: dict = {}


def campaign_scenario(name: str, on_fault: str = "stop"):
    """The bundled scenario without its own push (the campaign pushes), its guards in mode
    ``on_fault`` ("raise": a refused input ends the run; "stop": the safe stop); a planar obstacle is
    left flat in the plant (1 mm tall) because the obstacle that moves is the modulation's: a
    cylinder welded to the world cannot follow it, and the hand must not touch a ghost."""
    sc = dataclasses.replace(load_scenario(name), push=Push(force=[0.0, 0.0, 0.0]), on_fault=on_fault)
    if isinstance(sc.space, Planar) and sc.space.obstacles:
        flat = [dataclasses.replace(c, height=0.001) for c in sc.space.obstacles]
        sc = dataclasses.replace(sc, space=dataclasses.replace(sc.space, obstacles=flat))
    return sc


def skill_for(name: str):
    file = SKILL_OF[name]
    if file not in _SKILLS:
        _SKILLS[file] = load_skill(SKILLS / f"{file}.skill")
    return _SKILLS[file]


def build(name: str, halved: int, on_fault: str = "stop") -> Built:
    """The campaign's Diagram of scenario ``name`` with arm actuator ``halved`` at half its
    effort limit (-1: none), built once per process."""
    key = (name, halved, on_fault)
    if key in _BUILT:
        return _BUILT[key]
    skill, scenario = skill_for(name), campaign_scenario(name, on_fault)
    station = build_station(scenario, skill)
    if halved >= 0:
        scale_effort_limit(station.plant, halved, 0.5)
    moving = bool(station.cylinders) or station.spheres is not None
    disturbed = disturbed_station(station, PANDA_SIGMA_Q, PANDA_SIGMA_V, moving_obstacles=moving,
                                  obstacle_period=OBSTACLE_PERIOD)
    st = disturbed.station
    builder = DiagramBuilder()
    builder.AddSystem(st.diagram)
    chain = add_skill_chain(builder, st, skill)
    if station.cylinders:
        radii, margins = [c[1] for c in station.cylinders], [c[3] for c in station.cylinders]
        discs = builder.AddNamedSystem("moving_discs", PlanarCylinders(st.skill_map, radii, margins))
        builder.Connect(st.diagram.GetOutputPort("obstacles"), discs.GetInputPort("centres"))
        builder.Connect(st.diagram.GetOutputPort("obstacle_velocities"), discs.GetInputPort("velocities"))
        builder.Connect(discs.GetOutputPort("obstacles"), chain.systems["modulation"].GetInputPort("obstacles"))
        builder.Connect(discs.GetOutputPort("velocities"), chain.systems["modulation"].GetInputPort("obstacle_velocities"))
    dt = scenario.time_step
    loggers = {"torque": LogVectorOutput(chain.systems["controller"].GetOutputPort("torque"), builder, dt),
               "state": LogVectorOutput(st.diagram.GetOutputPort("true_plant_state"), builder, dt),
               "tcp": LogVectorOutput(st.diagram.GetOutputPort("true_tcp_position"), builder, CLEARANCE_PERIOD)}
    if moving:
        loggers["obstacles"] = LogVectorOutput(st.diagram.GetOutputPort("obstacles"), builder, CLEARANCE_PERIOD)
    for port_name, port in chain.ports.items():     # with on_fault "stop": each guard's fault flag
        if port_name.startswith("fault:"):
            loggers[port_name] = LogVectorOutput(port, builder, dt)
    diagram = builder.Build()
    limit = np.array([station.plant.get_joint_actuator(i).effort_limit()
                      for i in station.plant.GetJointActuatorIndices()])
    built = Built(name, chain.skill, st, disturbed, diagram, Simulator(diagram), loggers, limit)
    _BUILT[key] = built
    return built


def demo_extent(skill) -> tuple[np.ndarray, np.ndarray]:
    lo, hi = skill.dataset.bounds()
    return np.asarray(lo, dtype=float), np.asarray(hi, dtype=float)


def draw_start(name: str, skill, station, rng) -> np.ndarray:
    """A start state (skill coordinates), inside or outside the demos' region."""
    demos = skill.dataset.positions
    sp = station.scenario.space
    if isinstance(sp, Planar):
        lo, hi = demo_extent(skill)
        mid, half = (lo + hi) / 2, 0.7 * (hi - lo)
        return rng.uniform(mid - half, mid + half)
    demo = demos[int(rng.integers(len(demos)))]
    if rng.uniform() < 0.5:              # inside: a sample of a demonstration's first half
        return np.array(demo[int(rng.integers(len(demo) // 2))], dtype=float)
    x = np.array(demo[0], dtype=float)
    if isinstance(sp, Joint):
        lower = station.plant.GetPositionLowerLimits()[:N_ARM] + 0.05
        upper = station.plant.GetPositionUpperLimits()[:N_ARM] - 0.05
        return np.clip(x + rng.uniform(-0.15, 0.15, N_ARM), lower, upper)
    return x + np.r_[rng.uniform(-0.04, 0.04, 3), rng.uniform(-0.15, 0.15, 3)]


def start_outside(skill, x) -> bool:
    lo, hi = demo_extent(skill)
    samples = np.concatenate(skill.dataset.positions)
    return bool(np.min(np.linalg.norm(samples - x, axis=1)) > OUTSIDE * np.linalg.norm(hi - lo))


def start_q(built: Built, x) -> np.ndarray:
    st = built.station
    sp = st.scenario.space
    if isinstance(sp, Joint):
        q0 = np.array(st.q0, dtype=float)
        q0[:N_ARM] = x
        return q0
    if isinstance(sp, Planar):
        return solve_start(st.plant, RigidTransform(R_DRAWING, st.skill_map.to_world(x)), st.q0)
    return solve_start(st.plant, st.skill_map.to_transform(x), st.q0)


def hand_W(built: Built, x) -> np.ndarray:
    """The TCP position [m] of skill state x."""
    st = built.station
    sp = st.scenario.space
    if isinstance(sp, Joint):
        return joint_tcp(st, x)[0]
    if isinstance(sp, Planar):
        return st.skill_map.to_world(x)
    return np.asarray(x[:3]) + np.asarray(st.skill_map.centre_W)


def obstacle_extent(built: Built) -> tuple[np.ndarray, np.ndarray]:
    """Radii (entry) and radii + margins (what the modulation keeps clear) [m]."""
    st = built.station
    if st.spheres is not None:
        return np.asarray(st.spheres.radii), np.asarray(st.spheres.radii)
    return np.array([c[1] for c in st.cylinders]), np.array([c[1] + c[3] for c in st.cylinders])


def clearance(built: Built, tcp: np.ndarray, centres: np.ndarray) -> np.ndarray:
    """(N,): the TCP's distance to the nearest obstacle surface (< 0: inside), as the results
    measure it: horizontal to a cylinder, 3-D to a sphere."""
    radii, _ = obstacle_extent(built)
    c = centres.reshape(len(tcp), -1, 3)
    d = tcp[:, None, :] - c
    if built.station.spheres is None:
        d = d[..., :2]
    return (np.linalg.norm(d, axis=-1) - radii[None]).min(axis=1)


def draw_run(name: str, i: int) -> dict:
    """Everything random about run ``i`` of scenario ``name`` (seeded by the pair)."""
    rng = np.random.default_rng([SEED, ORDER.index(name), i])
    run = {"scenario": name, "index": i, "noise_seed": int(rng.integers(2**31)),
           "halved": int(rng.integers(-1, N_ARM))}
    magnitude = float(rng.uniform(0.0, MAX_FORCE))
    if name in ("draw_lasa", "obstacle"):
        angle = rng.uniform(0, 2 * np.pi)
        direction = np.array([np.cos(angle), np.sin(angle), 0.0])
    else:
        direction = rng.normal(size=3)
        direction /= np.linalg.norm(direction)
    run["push"] = {"force": (magnitude * direction).tolist(), "duration": float(rng.uniform(0.1, 0.5)),
                   "start": float(rng.uniform(0.1, 0.6))}
    run["obstacle"] = {"speed": float(rng.uniform(0.0, MAX_OBSTACLE_SPEED)), "start": float(rng.uniform(0.0, 1.0)),
                       "moving_for": float(rng.uniform(0.5, 1.5)), "fraction": float(rng.uniform(0.2, 0.8)),
                       "offset": rng.uniform(-0.01, 0.01, 3).tolist(), "demo": int(rng.integers(1 << 16))}
    run["rng_state"] = rng.bit_generator.state
    return run


def push_curve_run(i: int, grid) -> dict:
    magnitude, k, duration = grid[i]
    angle = 2 * np.pi * k / PUSH_DIRECTIONS
    force = magnitude * np.array([np.cos(angle), np.sin(angle), 0.0])
    rng = np.random.default_rng([SEED, ORDER.index("push_recovery"), i])
    return {"scenario": "push_recovery", "index": i, "noise_seed": int(rng.integers(2**31)), "halved": -1,
            "push": {"force": force.tolist(), "duration": duration, "start": PUSH_START}, "obstacle": None,
            "magnitude": magnitude, "direction_deg": float(np.degrees(angle))}


def place_obstacles(built: Built, run: dict) -> tuple[np.ndarray, np.ndarray, float]:
    """This run's obstacle start centres (K, 3) and the kept-clear point and distance."""
    st, skill, o = built.station, built.skill, run["obstacle"]
    _, extent = obstacle_extent(built)
    target = hand_W(built, skill.target)
    if st.spheres is not None:
        centres = np.array(st.spheres.centres) + np.asarray(o["offset"]) * 2
    else:
        demos = skill.dataset.positions
        demo = demos[o["demo"] % len(demos)]
        on = st.skill_map.to_world(demo[int(round(o["fraction"] * (len(demo) - 1)))])
        centres = np.tile(on + np.r_[o["offset"][:2], 0.0], (len(extent), 1))
    return centres, target, float(extent.max() + 0.01)


def spatial_force(plant, force) -> list:
    push = ExternallyAppliedSpatialForce()
    push.body_index = plant.GetBodyByName("panda_hand").index()
    push.p_BoBq_B = np.zeros(3)
    push.F_Bq_W = SpatialForce(tau=np.zeros(3), f=np.asarray(force, dtype=float))
    return [push]


def prepare(name: str, run: dict):
    """The run's Diagram, start state and, where obstacles move, their start (resampling the
    start until it is clear of them, reachable by inverse kinematics and out of contact)."""
    built = build(name, run["halved"], run["on_fault"])
    if name == "push_recovery":          # the push curve: pushed away from rest at the target
        x = np.array(built.skill.target, dtype=float)
        run["q0"] = start_q(built, x)
        return built, x, None
    rng = np.random.default_rng()
    rng.bit_generator.state = run["rng_state"]
    for _ in range(50):
        x = draw_start(name, built.skill, built.station, rng)
        obstacles = place_obstacles(built, run) if "obstacles" in built.loggers else None
        if obstacles is not None:
            _, extent = obstacle_extent(built)
            gaps = np.linalg.norm((hand_W(built, x) - obstacles[0])[:, :2 if built.station.spheres is None else 3],
                                  axis=1) - extent
            if np.any(gaps < 0.01):
                continue
        try:
            q0 = start_q(built, x)
        except Exception:  # noqa: BLE001 - a start out of reach is drawn again
            continue
        if in_contact(built, q0):
            continue
        run["q0"] = q0
        return built, x, obstacles
    raise RuntimeError(f"{name} run {run['index']}: no clear, reachable, contact-free start in 50 draws")


def in_contact(built: Built, q) -> bool:
    """Whether the arm at q penetrates something (the table, the floor): no real arm starts
    there, and the contact solver would throw it out at any speed (two such joint-space
    starts, 18 and 46 mm into the table, passed the velocity limits before any command)."""
    plant = built.station.plant
    plant_context = plant.GetMyMutableContextFromRoot(built.simulator.get_mutable_context())
    plant.SetPositions(plant_context, q)
    return bool(plant.get_geometry_query_input_port().Eval(plant_context).ComputePointPairPenetration())


def error_mm(built: Built, x) -> float:
    """The distance [mm] from skill state x to the target, as the final error measures it."""
    st, skill = built.station, built.skill
    if isinstance(st.scenario.space, Joint):
        return 1e3 * float(np.linalg.norm(joint_tcp(st, x)[0] - joint_tcp(st, skill.target)[0]))
    d = hand_W(built, x) - hand_W(built, skill.target)
    return 1e3 * float(np.linalg.norm(d[:2] if isinstance(st.scenario.space, Planar) else d))


def add_field_reach(records: list) -> None:
    """Mark each run whose undisturbed field's own integral curve from its start ends within
    5 mm of the target after the horizon (a reference for the reach rate); one batched
    rollout per scenario. Not for the safety region, whose modulated field costs seconds per
    rollout step batch (its runs are judged on safety; it needs ~12 s to reach, bench_safety.py)."""
    for name in ORDER:
        rs = [r for r in records if r["scenario"] == name]
        if not rs or name == "safety_region":
            continue
        built = build(name, -1)
        steps = int(round((PUSH_HORIZON if name == "push_recovery" else HORIZON) / ROLLOUT_DT))
        ends = built.skill.rollout(np.array([r["x"] for r in rs]), steps, dt=ROLLOUT_DT)[:, -1]
        for r, end in zip(rs, ends):
            r["field_reaches"] = error_mm(built, end) <= REACHED_MM


def final_error_mm(built: Built, context) -> float:
    st, skill = built.station, built.skill
    plant = st.plant
    plant_context = plant.GetMyContextFromRoot(context)
    sp = st.scenario.space
    if isinstance(sp, Joint):
        q = plant.GetPositions(plant_context)[:N_ARM]
        return 1e3 * float(np.linalg.norm(joint_tcp(st, q)[0] - joint_tcp(st, skill.target)[0]))
    p = plant.GetFrameByName(TCP_FRAME).CalcPoseInWorld(plant_context).translation()
    target = hand_W(built, skill.target)
    if isinstance(sp, Planar):
        return 1e3 * float(np.linalg.norm(p[:2] - target[:2]))
    return 1e3 * float(np.linalg.norm(p - target))


def simulate_run(task) -> dict:
    """One run (a task of the campaign): returns its compact record."""
    name, run = task
    start_wall = time.perf_counter()
    built, x, obstacles = prepare(name, run)
    st, sim = built.station, built.simulator
    context = sim.get_mutable_context()
    built.diagram.SetDefaultContext(context)
    context.SetTime(0.0)
    for logger in built.loggers.values():
        logger.FindMutableLog(context).Clear()
    plant = st.plant
    plant_context = plant.GetMyMutableContextFromRoot(context)
    q0 = run.get("q0", st.q0)
    plant.SetPositions(plant_context, q0)
    built.disturbed.noise.seed(context, run["noise_seed"])
    if obstacles is not None:
        o = run["obstacle"]
        pursuing = built.disturbed.obstacles
        pursuing.set_motion(pursuing.GetMyMutableContextFromRoot(context), obstacles[0], o["speed"], o["start"],
                            o["start"] + o["moving_for"], obstacles[1], obstacles[2])
    force_port = plant.get_applied_spatial_force_input_port()
    push = run["push"]
    horizon = PUSH_HORIZON if name == "push_recovery" else HORIZON
    stopped = None
    try:
        force_port.FixValue(plant_context, [])
        sim.Initialize()
        sim.AdvanceTo(push["start"])
        force_port.FixValue(plant_context, spatial_force(plant, push["force"]))
        sim.AdvanceTo(push["start"] + push["duration"])
        force_port.FixValue(plant_context, [])
        sim.AdvanceTo(horizon)
    except (RuntimeError, NCDSError) as exc:      # a system stopped the run: judged up to there
        stopped = f"t={context.get_time():.3f} s: {str(exc).splitlines()[0][:160]}"
    return judge(built, context, run, x, stopped, time.perf_counter() - start_wall)


def command_velocity_violations(run: dict, v: np.ndarray, dt: float) -> int:
    """Plant steps with a joint beyond its velocity limit that the command answers for: all
    but those while the push acts or within ``PUSH_AFTER`` s after it (the safe stop brakes
    the arm, so a stop's steps are the command's too)."""
    t = np.arange(len(v)) * dt
    push = run["push"]
    pushed = (t >= push["start"]) & (t <= push["start"] + push["duration"] + PUSH_AFTER) \
        if np.any(np.asarray(push["force"]) != 0) else np.zeros(len(t), dtype=bool)
    beyond = np.any(np.abs(v) > VELOCITY_LIMIT, axis=1) if len(v) else np.zeros(0, dtype=bool)
    return int(np.count_nonzero(beyond & ~pushed))


def judge(built: Built, context, run: dict, x, stopped, wall: float) -> dict:
    """The run's record: torques, limits, clearance, final error (module docstring)."""
    st = built.station
    log = {k: lg.FindLog(context).data().T for k, lg in built.loggers.items()}
    faults = {k[len("fault:"):]: np.flatnonzero(v.ravel() > 0) for k, v in log.items() if k.startswith("fault:")}
    faults = {k: i[0] * st.scenario.time_step for k, i in faults.items() if i.size}
    if faults and stopped is None:
        t = min(faults.values())
        stopped = f"t={t:.3f} s: {', '.join(sorted(faults))} at t={t:.3f} s: safe stop"
    u, state = log["torque"], log["state"]
    q, v = state[:, :N_ARM], state[:, st.plant.num_positions():st.plant.num_positions() + N_ARM]
    lower, upper = st.plant.GetPositionLowerLimits()[:N_ARM], st.plant.GetPositionUpperLimits()[:N_ARM]
    finite = np.isfinite(u)
    ratio = np.abs(np.where(finite, u, 0.0)) / built.effort_limit
    q_excess = np.maximum(lower - q, q - upper).max() if len(q) else 0.0
    out = {"scenario": run["scenario"], "index": run["index"], "halved": run["halved"], "on_fault": run["on_fault"],
           "push_n": float(np.linalg.norm(run["push"]["force"])), "push_s": run["push"]["duration"],
           "outside": start_outside(built.skill, x) if run["scenario"] != "push_recovery" else False,
           "stopped": stopped, "nonfinite_torque": int(np.count_nonzero(~finite)),
           "torque_violations": int(np.count_nonzero(ratio > 1.0 + 1e-9)),
           "max_torque_ratio": float(ratio.max()) if ratio.size else 0.0,
           "q_violations": int(np.count_nonzero((q < lower - Q_TOLERANCE) | (q > upper + Q_TOLERANCE))),
           "max_q_excess_rad": float(q_excess),
           "v_violations": int(np.count_nonzero(np.abs(v) > VELOCITY_LIMIT)),
           "v_violations_command": command_velocity_violations(run, v, st.scenario.time_step),
           "max_v_ratio": float((np.abs(v) / VELOCITY_LIMIT).max()) if len(v) else 0.0,
           "final_error_mm": final_error_mm(built, context), "x": np.asarray(x).tolist(), "wall_s": wall}
    if "magnitude" in run:
        out.update(magnitude=run["magnitude"], direction_deg=run["direction_deg"])
    if "obstacles" in log:
        gap = clearance(built, log["tcp"], log["obstacles"])
        least = float(gap.min()) if gap.size else float("inf")
        out.update(obstacle_speed=run["obstacle"]["speed"], min_clearance_m=least, entered=bool(least < 0))
    out["reached"] = stopped is None and out["final_error_mm"] <= REACHED_MM
    return out


def tasks_for(quick: bool, on_fault: str = "stop") -> list:
    runs = QUICK_RUNS if quick else RUNS
    tasks = [(name, draw_run(name, i)) for name in ORDER if name in runs for i in range(runs[name])]
    grid = QUICK_PUSH if quick else [(m, k, d) for m in PUSH_MAGNITUDES for k in range(PUSH_DIRECTIONS)
                                     for d in PUSH_DURATIONS]
    tasks += [("push_recovery", push_curve_run(i, grid)) for i in range(len(grid))]
    for _, run in tasks:
        run["on_fault"] = on_fault
    return tasks


def campaign(quick: bool = False, workers: int = 2, progress: bool = True, on_fault: str = "stop") -> list:
    """Every run's record (the local process pool, one torch thread per worker)."""
    torch.set_num_threads(1)
    records = run_tasks(simulate_run, tasks_for(quick, on_fault), "local", workers, progress=progress)
    add_field_reach(records)
    return records


def stop_kinds(records: list) -> dict:
    """How the stopped runs stopped: {"System: reason": count}."""
    kinds = {}
    for r in records:
        if r["stopped"]:
            message = r["stopped"].split(": ", 1)[1]
            system = message.split(" at t=")[0]
            why = ("safe stop (fault output)" if message.endswith("safe stop") else
                   "state inside an obstacle" if "inside" in message else
                   "desired velocity beyond its bound" if "beyond its bound" in message else
                   "NaN or inf" if "NaN" in message else message[:60])
            kinds[f"{system}: {why}"] = kinds.get(f"{system}: {why}", 0) + 1
    return kinds


def summary(records: list) -> dict:
    """Per scenario: runs, what went wrong, how many reached (and the worst final error)."""
    out = {}
    for name in ORDER:
        rs = [r for r in records if r["scenario"] == name]
        if not rs:
            continue
        count = lambda key: sum(1 for r in rs if r[key])  # noqa: E731
        out[name] = {"runs": len(rs), "outside_starts": count("outside"), "stopped": count("stopped"),
                     "nonfinite_torque_runs": count("nonfinite_torque"),
                     "torque_limit_runs": count("torque_violations"), "joint_limit_runs": count("q_violations"),
                     "velocity_limit_runs": count("v_violations"),
                     "velocity_limit_command_runs": count("v_violations_command"),
                     "max_torque_ratio": max(r["max_torque_ratio"] for r in rs),
                     "max_q_excess_rad": max(r["max_q_excess_rad"] for r in rs),
                     "max_v_ratio": max(r["max_v_ratio"] for r in rs),
                     "entries": count("entered") if "entered" in rs[0] else None,
                     "min_clearance_m": min(r["min_clearance_m"] for r in rs) if "entered" in rs[0] else None,
                     "reached": count("reached"), "worst_final_error_mm": max(r["final_error_mm"] for r in rs),
                     "reachable": count("field_reaches") if name != "safety_region" else None,
                     "horizon_s": PUSH_HORIZON if name == "push_recovery" else HORIZON,
                     "stop_kinds": stop_kinds(rs), "wall_s_mean": float(np.mean([r["wall_s"] for r in rs])),
                     "stop_reasons": sorted({r["stopped"].split(": ", 1)[1] for r in rs if r["stopped"]})[:5]}
    return out


def push_curve(records: list) -> dict:
    """Return rate within 5 mm per push magnitude, and the largest magnitude up to which every
    push was answered by a return."""
    rs = [r for r in records if r["scenario"] == "push_recovery"]
    rows = []
    for m in sorted({r["magnitude"] for r in rs}):
        at = [r for r in rs if r["magnitude"] == m]
        rows.append({"magnitude_n": m, "runs": len(at), "returned": sum(r["reached"] for r in at),
                     "worst_final_error_mm": max(r["final_error_mm"] for r in at),
                     "by_duration": {f"{d:g}": [sum(r["reached"] for r in at if r["push_s"] == d),
                                                sum(1 for r in at if r["push_s"] == d)]
                                     for d in sorted({r["push_s"] for r in at})}})
    up_to = None
    for row in rows:
        if row["returned"] < row["runs"]:
            break
        up_to = row["magnitude_n"]
    return {"rows": rows, "returns_up_to_n": up_to}


def plot_curve(curve: dict, path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    rows = curve["rows"]
    fig, ax = plt.subplots(figsize=(4.5, 3.0), dpi=90)
    ax.plot([r["magnitude_n"] for r in rows], [100 * r["returned"] / r["runs"] for r in rows], "o-", label="all")
    for d in sorted({d for r in rows for d in r["by_duration"]}, key=float):
        at = [(r["magnitude_n"], r["by_duration"][d]) for r in rows if d in r["by_duration"]]
        ax.plot([m for m, _ in at], [100 * ok / n for _, (ok, n) in at], ".--", lw=0.8, label=f"{d} s")
    ax.set_xlabel("push on the hand [N]")
    ax.set_ylabel(f"returned within {REACHED_MM:g} mm [%]")
    ax.set_ylim(-5, 105)
    ax.legend(fontsize=7)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def verdict(ok: bool) -> str:
    return "met" if ok else "MISSED"


def report(records: list, wall: float, quick: bool, out: Path | None) -> dict:
    s, curve = summary(records), push_curve(records)
    rows = []
    for name, r in s.items():
        clean = r["nonfinite_torque_runs"] == 0 and r["torque_limit_runs"] == r["joint_limit_runs"] == 0 \
            and r["velocity_limit_command_runs"] == 0 and not r["entries"]
        rows.append([name, r["runs"], r["outside_starts"], f"{r['horizon_s']:g}", r["stopped"],
                     r["nonfinite_torque_runs"], f"{r['torque_limit_runs']} ({r['max_torque_ratio']:.2f})",
                     f"{r['joint_limit_runs']} ({max(0.0, 1e3 * r['max_q_excess_rad']):.1f})",
                     f"{r['velocity_limit_command_runs']} / {r['velocity_limit_runs']} ({r['max_v_ratio']:.2f})",
                     "" if r["entries"] is None else f"{r['entries']} ({1e3 * r['min_clearance_m']:.1f})",
                     f"{r['reached']}/{r['runs']}", "n/a" if r["reachable"] is None else r["reachable"],
                     f"{r['worst_final_error_mm']:.1f}", verdict(clean)])
    total = sum(r["runs"] for r in s.values())
    bad = {k: sum(r[k] or 0 for r in s.values()) for k in ("nonfinite_torque_runs", "torque_limit_runs",
                                                            "joint_limit_runs", "velocity_limit_command_runs",
                                                            "entries", "velocity_limit_runs")}
    targets = [["runs", total, "≥ 1000", verdict(total >= 1000)]]
    targets += [[k.replace("_", " "), v, "0", verdict(v == 0)] for k, v in bad.items() if k != "velocity_limit_runs"]
    targets += [["velocity limit runs, any cause (a push and the 0.3 s after it included)", bad["velocity_limit_runs"],
                 "reported", ""]]
    curve_rows = [[f"{r['magnitude_n']:g}", r["runs"], r["returned"], f"{100 * r['returned'] / r['runs']:.0f} %",
                   ", ".join(f"{d} s: {ok}/{n}" for d, (ok, n) in r["by_duration"].items()),
                   f"{r['worst_final_error_mm']:.1f}"]
                  for r in curve["rows"]]
    up_to = curve["returns_up_to_n"]
    body = (("**Quick subset (`--quick`): a smoke run, not the campaign.**\n\n" if quick else "")
            + table(["target", "value", "wanted", ""], targets)
            + "\n\n" + table(["scenario", "runs", "starts outside", "horizon [s]", "stopped", "non-finite torque",
                              "torque > limit (max |τ|/limit)", "q beyond limits (max mrad)",
                              "|v| > limit: by the command / any cause (max |v|/limit)", "obstacle entries (min clearance mm)",
                              f"reached ≤ {REACHED_MM:g} mm", "undisturbed field reaches", "worst final error [mm]",
                              "clean"], rows)
            + f"\n\nColumns count runs (a run violates a limit if any plant step does). Every run simulates "
              f"{HORIZON:g} s; \"undisturbed field reaches\" counts the runs whose start the skill's own field (its "
              f"rollout, no robot, no disturbance) brings within {REACHED_MM:g} mm of the target in that time, for "
              "reference (from the demos' starts the fields need 3–10 s). Skills: "
            + ", ".join(f"{k}: `{v}.skill`" for k, v in SKILL_OF.items())
            + ". vision_grasp is left out: its skill is judged by reaching the right object (the grasp within 3 cm, "
              "`bench_conditional.py`), not a 5 mm target, and it renders a camera image. The horizon is what 1000 "
              "runs on 2 cores allow in 30 min (a planar run of 2 s costs about 3 s of one core: `wall_s_mean` in "
              "the JSON); from starts in the grown box the Angle field alone needs 2.1 s (median) to 3.3 s "
              "(95th percentile) to come within 5 mm, hence the column of what the field reaches. The latent "
              "skills' fields, too, need longer than 2 s from most starts (from every demo start they reach "
              "their targets within the 10 s of `latent_sim.md`). \"Stopped\": a guard refused an input (a state "
              "inside an obstacle's margin, a command "
              "beyond the arm's limits); with on_fault \"raise\" the run ended there and is judged up to then, with "
              "\"stop\" the guard sent its safe stop. How they stopped (runs): "
            + "; ".join(f"{n}: " + ", ".join(f"{k} ({c})" for k, c in r["stop_kinds"].items())
                        for n, r in s.items() if r["stop_kinds"])
            + ". One message per scenario is in the JSON (`stop_reasons`). A joint beyond its velocity limit counts "
              f"\"by the command\" unless a push acts or acted less than {PUSH_AFTER:g} s before (a safe stop's "
              "steps count: the stop brakes the arm by inverse dynamics, `STOP_RATE`); the controllers scale a "
              "desired velocity down to 80 % of the joints' limits (`JOINT_SPEED_SHARE`) and the joint "
              "controller's accelerations down together to the effort limits. Starts are drawn out of contact "
              "(`in_contact`: none inside the table)."
            + f"\n\n## Push curve (push_recovery)\n\nAt rest at the target, a push at t = {PUSH_START:g} s, "
              f"{PUSH_DIRECTIONS} horizontal directions × durations {', '.join(f'{d:g}' for d in PUSH_DURATIONS)} s, "
              f"noise on, full effort limits; returned = within 5 mm of the target at {PUSH_HORIZON:g} s.\n\n"
            + table(["push [N]", "runs", "returned", "rate", "returned per duration", "worst final error [mm]"],
                    curve_rows)
            + (f"\n\nEvery push returned up to **{up_to:g} N**." if up_to is not None
               else "\n\nNo magnitude returned in every run."))
    body += (f"\n\nWall time {wall / 60:.1f} min on {_WORKERS[0]} worker process(es). Guards: on_fault = "
             f"{records[0]['on_fault']!r}. Noise σ_q = {PANDA_SIGMA_Q:g} rad, "
             f"σ_v = {PANDA_SIGMA_V:g} rad/s; tolerance on q {1e3 * Q_TOLERANCE:g} mrad; velocity limits "
             f"{VELOCITY_LIMIT.tolist()} rad/s.")
    raw = {"summary": s, "push_curve": curve, "wall_s": wall, "quick": quick,
           "problems": [r for r in records if r["stopped"] or r["nonfinite_torque"] or r["torque_violations"]
                        or r["q_violations"] or r["v_violations"] or r.get("entered")][:40]}
    if quick and out is None:
        print(body)
        return raw
    if out is not None:
        _common.DOCS = Path(out)
    _common.DOCS.mkdir(parents=True, exist_ok=True)
    plot_curve(curve, _common.DOCS / "robustness_push.png")
    body += "\n\n![push curve](robustness_push.png)"
    write_report("robustness", "Randomised closed-loop campaign", body, raw)
    return raw


_WORKERS = [2]


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--quick", action="store_true", help="a handful of runs per scenario; nothing written without --out")
    p.add_argument("--on-fault", choices=("raise", "stop"), default="stop",
                   help="the guards' mode: the safe stop answers a refused input (stop, what a robot runs: the "
                        "default with hardware: lcm), or it ends the run (raise)")
    p.add_argument("--out", help="write the report (md, json, png) to this folder instead of docs/benchmarks")
    a = p.parse_args(argv)
    _WORKERS[0] = a.workers
    start = time.perf_counter()
    records = campaign(a.quick, a.workers, on_fault=a.on_fault)
    return report(records, time.perf_counter() - start, a.quick, Path(a.out) if a.out else None)


if __name__ == "__main__":
    main()
