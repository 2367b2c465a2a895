"""The station: the simulated world of a scenario, as a Diagram with exported, named ports.

``build_station(scenario, skill)`` builds the bundled Panda (1 kHz MultibodyPlant) on the
table with what the scenario puts in the world (cylinders, a soft toy, a camera, a push, a
safety region's moving spheres) and returns a :class:`Station`. Its ``diagram`` exports

- ``plant_state`` ([q; v], 18), ``tcp_pose`` (X_WE, abstract ``RigidTransform``) and
  ``tcp_position`` (p_WE, 3): what controllers and skills measure;
- ``actuation`` (9): the torque input;
- ``camera_image`` (``ImageRgba8U``) with a camera; ``obstacles`` (3·K, world centres [m])
  with a safety region's spheres.

The skill places the scene (a planar skill's box on the table, an obstacle on its
demonstration) and gives the start, by inverse kinematics to the TCP pose of its start
state. A user adds ``station.diagram`` to a builder and wires a controller to its ports, as
``chain.add_skill_chain`` does. Without a skill (``skill=None``, for recording
demonstrations) the skill coordinates are metres about the space's centre and the TCP
starts there (the arm's home posture in a joint space).
"""

from dataclasses import dataclass, field

import numpy as np
from pydrake.geometry import Cylinder as CylinderShape
from pydrake.geometry import MeshcatVisualizer, MeshcatVisualizerParams, Role
from pydrake.math import RigidTransform, RollPitchYaw, RotationMatrix
from pydrake.multibody.inverse_kinematics import InverseKinematics
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import AddMultibodyPlantSceneGraph, CoulombFriction, DiscreteContactApproximation
from pydrake.solvers import Solve
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource, TrajectorySource
from pydrake.trajectories import PiecewisePolynomial

from ncds_drake.errors import NCDSError
from ncds_drake.systems.image_swap import ImageSwap
from ncds_drake.systems.joint import N_ARM
from ncds_drake.systems.perturbation import PushSource
from ncds_drake.systems.pose import POSE_UNITS, R_HOME, PoseMap
from ncds_drake.systems.stations.panda import ARM_JOINTS, HOME_Q, TCP_FRAME, add_panda, add_table
from ncds_drake.systems.stations.scenario import Joint, Planar, Pose, Scenario, load_scenario
from ncds_drake.systems.stations.vision_scene import (
    OBJECT_POSITIONS_W,
    SceneVariation,
    add_camera,
    add_camera_scene,
    add_soft_object,
    render_snapshot,
    sample_variation,
)
from ncds_drake.systems.table_map import TableMap
from ncds_drake.systems.tcp import TcpPose

START_JITTER = 0.02       # vision runs: the start position is perturbed by up to this [m]
R_DRAWING = RotationMatrix(RollPitchYaw(np.pi, 0.0, 0.0))   # a planar skill's hand: pointing down


@dataclass
class Spheres:
    """A safety region's obstacles in the world: centres at t = 0 (K, 3), radii and weights (K,),
    and the schedule [(t, (K, 3) centres)]."""

    centres: np.ndarray
    radii: np.ndarray
    weights: np.ndarray
    schedule: list


@dataclass
class Station:
    """A built station (module docstring): the Diagram and what a chain and a run need."""

    diagram: object
    plant: object
    scene_graph: object
    scenario: Scenario
    skill_map: object              # TableMap (planar), PoseMap (pose) or None (joint)
    x_start: np.ndarray            # the skill state the run starts at
    start_demo: int                # the demo the start comes from (or is nearest to); -1 without a skill
    q0: np.ndarray                 # the plant's start positions (9)
    cylinders: list = field(default_factory=list)   # (xy [m], radius, height, margin) on the table
    spheres: Spheres | None = None
    variation: SceneVariation | None = None          # the vision scene
    swap: tuple | None = None                        # (time, SceneVariation seen from then on)
    meshcat: object = None
    camera_plant: object = None                      # the vision scene's posed copy (add_camera_scene)


def solve_start(plant, X_WE: RigidTransform, q_guess=HOME_Q, tolerance: float = 1e-4) -> np.ndarray:
    """q with the TCP at X_WE (position within ``tolerance`` m, orientation within 1e-3 rad)."""
    ik = InverseKinematics(plant)
    frame = plant.GetFrameByName(TCP_FRAME)
    ik.AddPositionConstraint(frame, np.zeros(3), plant.world_frame(), X_WE.translation() - tolerance,
                             X_WE.translation() + tolerance)
    ik.AddOrientationConstraint(frame, RotationMatrix(), plant.world_frame(), X_WE.rotation(), 1e-3)
    q = ik.q()
    ik.prog().AddQuadraticErrorCost(np.eye(len(q)), q_guess, q)
    ik.prog().SetInitialGuess(q, q_guess)
    result = Solve(ik.prog())
    if not result.is_success():
        p = np.round(X_WE.translation(), 3)
        raise NCDSError(f"the start pose (TCP at {p.tolist()} m) is out of the Panda's reach; move the skill "
                        "(scenario space.centre/width/height) or start elsewhere")
    return result.GetSolution(q)


def check_skill_for(scenario: Scenario, skill) -> None:
    """Refuse a skill the scenario's space cannot run, naming what it needs."""
    sp, D = scenario.space, skill.dim
    need = {Planar: (2, None, "a planar skill (D=2) drawn on the table"),
            Pose: (6, POSE_UNITS, "a 6-D pose skill x = [p (m); r (rad)] in units 'm, rad'"),
            Joint: (N_ARM, None, f"a skill over the Panda's {N_ARM} arm joints (D={N_ARM}, rad)")}[type(sp)]
    if D != need[0] or (need[1] is not None and skill.units != need[1]):
        raise NCDSError(f"scenario {scenario.name!r} needs {need[2]}; this {skill.kind} skill has D={D} in "
                        f"units {skill.units!r}")
    if isinstance(sp, Pose) and sp.obstacles and skill.kind not in ("latent", "modulated"):
        raise NCDSError(f"scenario {scenario.name!r} runs a latent skill inside its Riemannian safety region "
                        f"(safety regions live in a decoder's latent space); got a {skill.kind} skill")
    if scenario.vision is not None and not (skill.is_conditional and skill.condition_config.kind == "image"):
        raise NCDSError(f"scenario {scenario.name!r} conditions the skill on a camera image; got a {skill.kind} "
                        "skill (train one on 'vision-grasp:grasp')")
    if scenario.vision is None and skill.is_conditional and skill.kind != "modulated":
        raise NCDSError(f"scenario {scenario.name!r} gives no condition; this {skill.kind} skill needs one "
                        "(bind it first: skill.bind(condition))")


def start_state(scenario: Scenario, skill, rng: np.random.Generator | None = None) -> tuple[np.ndarray, int]:
    """(x_start, its demo): demo ``start_demo``'s first sample plus ``start_offset`` (vision:
    the seed's demo, jittered). With an offset the demo is the one starting nearest to it."""
    # a vision skill's tasks share their start postures: task 0's demos are its starts
    demos = skill.tasks[0].positions if scenario.vision is not None else skill.dataset.positions
    if scenario.vision is not None:
        k = scenario.vision.start_demo
        k = int(rng.integers(len(demos))) if k < 0 else k
    else:
        k = scenario.start_demo
    if not 0 <= k < len(demos):
        raise NCDSError(f"start_demo must be in 0..{len(demos) - 1} for this skill, got {k}")
    x = np.array(demos[k][0], dtype=np.float64)
    if scenario.vision is not None:
        x[:3] += rng.uniform(-START_JITTER, START_JITTER, 3)
    offset = np.asarray(scenario.start_offset, dtype=np.float64)
    if offset.size:
        if offset.shape != (skill.dim,):
            raise NCDSError(f"start_offset must have the skill's {skill.dim} entries, got {offset.size}")
        x = x + offset
        starts = np.stack([d[0] for d in demos])
        k = int(np.argmin(np.linalg.norm(starts - x, axis=1)))
    if isinstance(scenario.space, Pose):
        for name, pose in (("start", x), ("target", skill.target)):
            if np.linalg.norm(pose[3:]) >= np.pi:
                raise NCDSError(f"the skill's {name} orientation r has ‖r‖ = {np.linalg.norm(pose[3:]):.4g} ≥ π, "
                                "outside the first cover")
    return x, k


def home_state(scenario: Scenario) -> np.ndarray:
    """Where a station without a skill starts: the space's centre (the hand pointing down),
    or the arm's home posture in a joint space."""
    sp = scenario.space
    return np.array(HOME_Q[:N_ARM]) if isinstance(sp, Joint) else np.zeros(2 if isinstance(sp, Planar) else 6)


def table_map_for(space: Planar, skill) -> TableMap:
    """Where a planar skill lives on the table (``Planar.fit``): its demos' box fitted to
    ``width``, or its xy as metres about ``centre`` (also without a skill: a recording's)."""
    fit = space.fit if space.fit is not None else skill is not None and skill.units != "m"
    if skill is None or not fit:
        return TableMap(scale=1.0, origin=(float(space.centre[0]), float(space.centre[1])), yaw=space.yaw,
                        height=space.height)
    return TableMap.centred(*skill.dataset.bounds(), centre_W=space.centre, width=space.width, yaw=space.yaw,
                            height=space.height)


def demo_for_placement(scenario: Scenario, skill, k: int, what: str) -> np.ndarray:
    """Demo ``k``, on which ``what`` is placed; without a skill there is none to place it on."""
    if skill is None:
        raise NCDSError(f"scenario {scenario.name!r}: {what} is placed on a demonstration (on_demo); without a "
                        "skill give it world coordinates (xy, or centre)")
    return skill.dataset.positions[k]


def cylinders_on_table(scenario: Scenario, skill, table_map: TableMap) -> list:
    """World (xy, radius, height, margin) of each of the planar space's cylinders."""
    out = []
    for k, spec in enumerate(scenario.space.obstacles):
        if spec.on_demo >= 0:
            demo = demo_for_placement(scenario, skill, scenario.start_demo, f"obstacle {k}")
            xy = table_map.to_world(demo[int(round(spec.on_demo * (len(demo) - 1)))])[:2]
        else:
            xy = np.asarray(spec.xy, dtype=float)
        out.append((xy, spec.radius, spec.height, spec.margin))
    return out


def safety_spheres(scenario: Scenario, skill, centre_W) -> Spheres:
    """The pose space's spheres in the world, with their schedule."""
    obstacles = scenario.space.obstacles
    centres = []
    for k, o in enumerate(obstacles):
        if o.centre:
            centres.append(o.centre)
            continue
        demo = demo_for_placement(scenario, skill, 0, f"obstacle {k}")
        centres.append(demo[min(int(o.on_demo * len(demo)), len(demo) - 1), :3] + np.asarray(centre_W))
    centres = np.array(centres, dtype=np.float64)
    times = [step[0] for step in obstacles[0].schedule] if obstacles else []
    schedule = [(t, np.array([o.schedule[i][1:] for o in obstacles], dtype=np.float64)) for i, t in enumerate(times)]
    return Spheres(centres, np.array([o.radius for o in obstacles]), np.array([o.weight for o in obstacles]),
                   schedule)


def check_spheres_clear(spheres: Spheres, skill, x_start, centre_W) -> None:
    """Refuse a sphere that covers the target (at any scheduled time) or, at t = 0, the start."""
    c = np.asarray(centre_W)
    target = [("target", skill.target)] if skill is not None else []
    for when, centres, checks in [("at t=0", spheres.centres, target + [("start", x_start)])] + \
            [(f"at t={t:g} s", where, target) for t, where in spheres.schedule]:
        for k, (o, r) in enumerate(zip(centres, spheres.radii)):
            for what, x in checks:
                p = np.asarray(x)[:3] + c
                gap = float(np.linalg.norm(p - o))
                if gap <= r:
                    why = "the target would be unreachable" if what == "target" else "the robot would start inside it"
                    raise NCDSError(f"obstacle {k} {when} (centre {np.round(o, 4).tolist()} m world, radius {r:g} m) "
                                    f"covers the {what} (TCP at {np.round(p, 4).tolist()} m, {gap:.3f} m from its "
                                    f"centre): {why}; move the obstacle or the {what}")


def sphere_source(spheres: Spheres):
    """The world centres (3·K), constant or piecewise constant along the schedule."""
    if not spheres.schedule:
        return ConstantVectorSource(spheres.centres.ravel())
    breaks = [0.0] + [t for t, _ in spheres.schedule]
    samples = [spheres.centres.ravel()] + [where.ravel() for _, where in spheres.schedule]
    breaks.append(breaks[-1] + 1.0)          # the last sample holds from its time on
    samples.append(samples[-1])
    return TrajectorySource(PiecewisePolynomial.ZeroOrderHold(breaks, np.column_stack(samples)))


def build_station(scenario, skill, meshcat=None) -> Station:
    """The Station of ``scenario`` (a Scenario, a bundled name or a YAML path) placed for
    ``skill``, or for none (module docstring). Raises NCDSError on a skill the scenario
    cannot run, a start out of reach or an obstacle covering the start or the target."""
    scenario = load_scenario(scenario)
    sp, vision = scenario.space, scenario.vision
    rng = np.random.default_rng(vision.seed) if vision is not None else None
    variation = sample_variation(rng, vision.position) if vision is not None else None
    if skill is None:
        x_start, start_demo = home_state(scenario), -1
    else:
        check_skill_for(scenario, skill)
        x_start, start_demo = start_state(scenario, skill, rng)

    builder = DiagramBuilder()
    plant, scene_graph = AddMultibodyPlantSceneGraph(builder, time_step=scenario.time_step)
    # TAMSI, not SAP: the closed fingers rest on their joint limit, which SAP solves as a
    # constraint at every step (3× the step's cost); no scenario has contact, and the runs
    # land where they did (benchmarks/bench_profile.py --baseline).
    plant.set_discrete_contact_approximation(DiscreteContactApproximation.kTamsi)
    parser = Parser(plant)
    add_panda(plant, parser)
    add_table(plant, parser)
    cylinders, spheres = [], None
    if isinstance(sp, Planar):
        skill_map = table_map_for(sp, skill)
        cylinders = cylinders_on_table(scenario, skill, skill_map)
        for k, (xy, r, h, _m) in enumerate(cylinders):
            X_WO = RigidTransform([xy[0], xy[1], skill_map.table_z + h / 2])
            shape = CylinderShape(r, h)
            plant.RegisterVisualGeometry(plant.world_body(), X_WO, shape, f"obstacle_{k}", np.array([0.9, 0.45, 0.1, 1]))
            plant.RegisterCollisionGeometry(plant.world_body(), X_WO, shape, f"obstacle_{k}", CoulombFriction(0.5, 0.5))
    elif isinstance(sp, Pose):
        skill_map = PoseMap(tuple(float(c) for c in sp.centre), R_HOME)
        if sp.obstacles:
            spheres = safety_spheres(scenario, skill, skill_map.centre_W)
            check_spheres_clear(spheres, skill, x_start, skill_map.centre_W)
    else:
        skill_map = None
    if variation is not None:
        add_soft_object(plant, variation)
    plant.Finalize()

    if isinstance(sp, Joint):
        q0 = np.array(HOME_Q, dtype=np.float64)
        q0[N_ARM:] = 0.0
        q0[:N_ARM] = x_start
        lower, upper = plant.GetPositionLowerLimits()[:N_ARM], plant.GetPositionUpperLimits()[:N_ARM]
        outside = np.flatnonzero((q0[:N_ARM] < lower) | (q0[:N_ARM] > upper))
        if outside.size:
            j = int(outside[0])
            raise NCDSError(f"the start q (demo {start_demo} + offset) puts {ARM_JOINTS[j]} at {q0[j]:.4f} rad, "
                            f"outside its limits [{lower[j]}, {upper[j]}]")
    elif isinstance(sp, Planar):
        q0 = solve_start(plant, RigidTransform(R_DRAWING, skill_map.to_world(x_start)))
    else:
        q0 = solve_start(plant, skill_map.to_transform(x_start))

    tcp = builder.AddNamedSystem("tcp", TcpPose(plant))
    builder.Connect(plant.get_state_output_port(), tcp.get_input_port())
    builder.ExportOutput(plant.get_state_output_port(), "plant_state")
    builder.ExportOutput(tcp.GetOutputPort("tcp_pose"), "tcp_pose")
    builder.ExportOutput(tcp.GetOutputPort("tcp_position"), "tcp_position")
    builder.ExportInput(plant.get_actuation_input_port(), "actuation")
    if np.any(np.asarray(scenario.push.force) != 0):
        push = builder.AddNamedSystem("push", PushSource(plant, scenario.push.body, scenario.push.force,
                                                         scenario.push.start, scenario.push.duration))
        builder.Connect(push.get_output_port(), plant.get_applied_spatial_force_input_port())
    swap = camera_plant = None
    if variation is not None:
        camera_scene, camera_plant = add_camera_scene(builder, plant, variation)
        camera = add_camera(builder, camera_scene, variation)     # renders when the skill reads it
        image = camera.color_image_output_port()
        if vision.swap_time > 0:
            moved = sample_variation(rng, vision.swap_position)
            swapper = builder.AddNamedSystem("image_swap", ImageSwap(vision.swap_time, render_snapshot(moved, q0)))
            builder.Connect(image, swapper.get_input_port())
            image, swap = swapper.get_output_port(), (vision.swap_time, moved)
        builder.ExportOutput(image, "camera_image")
    if spheres is not None:
        source = builder.AddNamedSystem("obstacle_source", sphere_source(spheres))
        builder.ExportOutput(source.get_output_port(), "obstacles")
    if meshcat is not None:
        MeshcatVisualizer.AddToBuilder(builder, scene_graph, meshcat,
                                       MeshcatVisualizerParams(role=Role.kIllustration, publish_period=1 / 32))
    diagram = builder.Build()
    diagram.set_name("station")
    return Station(diagram, plant, scene_graph, scenario, skill_map, x_start, start_demo, q0, cylinders, spheres,
                   variation, swap, meshcat, camera_plant)


def object_positions_W(station: Station) -> np.ndarray:
    """The vision scene's three object centres (3, 2) world xy, the real one at its varied place."""
    objects = np.array(OBJECT_POSITIONS_W, dtype=np.float64)
    v = station.variation if station.swap is None else station.swap[1]
    objects[v.label] = v.object_xy
    return objects
