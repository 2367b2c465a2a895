"""The station: one function builds the Diagram for a planar skill and a scenario.

Panda (bundled model) + table in a MultibodyPlant at 1 kHz; the skill chain
EndEffectorState → VelocityFieldSystem → [ModulationSystem] → EndEffectorCommand →
CartesianImpedanceController → plant; optional push and Meshcat. The skill's plane is put
on the table by a :class:`TableMap`, and the robot starts, by inverse kinematics, with its
tool centre point at the skill's start.
"""

from dataclasses import dataclass, field

import numpy as np
from pydrake.geometry import Cylinder as CylinderShape
from pydrake.math import RigidTransform, RotationMatrix, RollPitchYaw
from pydrake.multibody.inverse_kinematics import InverseKinematics
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import AddMultibodyPlantSceneGraph, CoulombFriction
from pydrake.solvers import Solve
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import LogVectorOutput

from ncds_drake.errors import NCDSError
from ncds_drake.modulation import Cylinder, check_free
from ncds_drake.skill import Skill
from ncds_drake.systems.controller import CartesianImpedanceController, ImpedanceGains
from ncds_drake.systems.end_effector import EndEffectorCommand, EndEffectorState
from ncds_drake.systems.field_system import VelocityFieldSystem
from ncds_drake.systems.modulation_system import ModulationSystem
from ncds_drake.systems.panda import HOME_Q, add_panda, add_table
from ncds_drake.systems.perturbation import PushSource
from ncds_drake.systems.scenario import Scenario
from ncds_drake.systems.table_map import TableMap
from ncds_drake.systems.visualization import add_visualization

TCP = "panda_tcp"

# In-plane stiffness 0: the field alone steers in the table plane, through a stiff
# velocity-tracking damping (designed as for 3000 N/m); height and orientation are held
# by Franka's usual 300 N/m and 20 N·m/rad. With 300 N/m in the plane the hand lags the
# field enough to trace Angle 8.8 mm off the demonstration; with 3000 N/m, 3.3 mm.
DRAWING_GAINS = ImpedanceGains(translational_stiffness=(0.0, 0.0, 300.0), damping_reference_translational=3000.0)


@dataclass
class Station:
    """A built station: the diagram and the handles a caller needs to run and read it."""

    diagram: object
    plant: object
    scene_graph: object
    table_map: TableMap
    scenario: Scenario
    skill: Skill
    q0: np.ndarray
    x_start: np.ndarray                 # skill units
    obstacles_skill: list               # modulation obstacles, in skill units
    obstacles_world: list = field(default_factory=list)   # (centre xy [m], radius [m], height [m])
    loggers: dict = field(default_factory=dict)
    meshcat: object = None


def obstacle_positions(skill: Skill, scenario: Scenario, table_map: TableMap) -> list:
    """World (xy, radius, height, margin) of each scenario obstacle."""
    demo = skill.dataset.positions[scenario.start_demo]
    out = []
    for spec in scenario.obstacles:
        if spec.radius <= 0 or spec.height <= 0 or spec.margin < 0:
            raise NCDSError(f"obstacle radius and height must be > 0 and margin >= 0, got {spec}")
        if spec.on_demo >= 0:
            i = int(round(min(spec.on_demo, 1.0) * (len(demo) - 1)))
            xy = table_map.to_world(demo[i])[:2]
        else:
            xy = np.asarray(spec.xy, dtype=float)
        out.append((xy, spec.radius, spec.height, spec.margin))
    return out


def solve_start(plant, X_WE: RigidTransform, q_guess=HOME_Q, tolerance: float = 1e-4) -> np.ndarray:
    """q with the TCP at X_WE (position within ``tolerance`` m, orientation within 1e-3 rad)."""
    ik = InverseKinematics(plant)
    frame = plant.GetFrameByName(TCP)
    ik.AddPositionConstraint(frame, np.zeros(3), plant.world_frame(), X_WE.translation() - tolerance,
                             X_WE.translation() + tolerance)
    ik.AddOrientationConstraint(frame, RotationMatrix(), plant.world_frame(), X_WE.rotation(), 1e-3)
    q = ik.q()
    ik.prog().AddQuadraticErrorCost(np.eye(len(q)), q_guess, q)
    ik.prog().SetInitialGuess(q, q_guess)
    result = Solve(ik.prog())
    if not result.is_success():
        p = np.round(X_WE.translation(), 3)
        raise NCDSError(f"the start pose (TCP at {p.tolist()} m, hand down) is out of the Panda's reach; "
                        "move the drawing (scenario centre/width/height)")
    return result.GetSolution(q)


def build_station(skill: Skill, scenario: Scenario, meshcat=None, gains: ImpedanceGains | None = None) -> Station:
    """Build the Diagram for ``skill`` in ``scenario`` (raises NCDSError on bad input)."""
    if skill.dim != 2:
        raise NCDSError(f"scenario {scenario.name!r} draws a planar skill on the table (D=2); "
                        f"this skill has D={skill.dim}")
    if not 0 <= scenario.start_demo < skill.dataset.n_demos:
        raise NCDSError(f"start_demo must be in 0..{skill.dataset.n_demos - 1}, got {scenario.start_demo}")
    table_map = TableMap.centred(*skill.dataset.bounds(), centre_W=scenario.centre, width=scenario.width,
                                 yaw=scenario.yaw, height=scenario.height)
    builder = DiagramBuilder()
    plant, scene_graph = AddMultibodyPlantSceneGraph(builder, time_step=scenario.time_step)
    parser = Parser(plant)
    add_panda(plant, parser)
    add_table(plant, parser)
    obstacles_world = obstacle_positions(skill, scenario, table_map)
    for k, (xy, r, h, _m) in enumerate(obstacles_world):
        X_WO = RigidTransform([xy[0], xy[1], table_map.table_z + h / 2])
        shape = CylinderShape(r, h)
        plant.RegisterVisualGeometry(plant.world_body(), X_WO, shape, f"obstacle_{k}", np.array([0.9, 0.45, 0.1, 1.0]))
        plant.RegisterCollisionGeometry(plant.world_body(), X_WO, shape, f"obstacle_{k}", CoulombFriction(0.5, 0.5))
    plant.Finalize()

    x_start = skill.dataset.positions[scenario.start_demo][0] + np.asarray(scenario.start_offset, dtype=float)
    obstacles_skill = [Cylinder(center=table_map.to_skill(np.r_[xy, 0.0]), radius=r / table_map.scale,
                                margin=m / table_map.scale)
                       for xy, r, _h, m in obstacles_world]
    check_free(obstacles_skill, np.stack([x_start, skill.target]), "start and target")

    R_WE = RotationMatrix(RollPitchYaw(np.pi, 0.0, 0.0))
    q0 = solve_start(plant, RigidTransform(R_WE, table_map.to_world(x_start)))

    ee = builder.AddNamedSystem("end_effector_state", EndEffectorState(plant, table_map, TCP))
    fieldsys = builder.AddNamedSystem("velocity_field", VelocityFieldSystem(skill, scenario.field_rate))
    cmd = builder.AddNamedSystem("end_effector_command", EndEffectorCommand(table_map, R_WE))
    gains = gains or DRAWING_GAINS
    ctrl = builder.AddNamedSystem("controller", CartesianImpedanceController(plant, TCP, gains, q_nominal=q0))
    state = plant.get_state_output_port()
    builder.Connect(state, ee.get_input_port())
    builder.Connect(state, ctrl.GetInputPort("plant_state"))
    builder.Connect(ee.GetOutputPort("state"), fieldsys.get_input_port())
    velocity = fieldsys.get_output_port()
    if obstacles_skill:
        mod = builder.AddNamedSystem("modulation", ModulationSystem(obstacles_skill, 2, scenario.reactivity))
        builder.Connect(ee.GetOutputPort("state"), mod.GetInputPort("state"))
        builder.Connect(velocity, mod.GetInputPort("velocity"))
        velocity = mod.GetOutputPort("velocity")
    builder.Connect(velocity, cmd.get_input_port())
    builder.Connect(cmd.GetOutputPort("desired_velocity"), ctrl.GetInputPort("desired_velocity"))
    builder.Connect(cmd.GetOutputPort("desired_pose"), ctrl.GetInputPort("desired_pose"))
    builder.Connect(ctrl.GetOutputPort("torque"), plant.get_actuation_input_port())
    if np.any(np.asarray(scenario.push_force) != 0):
        push = builder.AddNamedSystem("push", PushSource(plant, "panda_hand", scenario.push_force,
                                                         scenario.push_start, scenario.push_duration))
        builder.Connect(push.get_output_port(), plant.get_applied_spatial_force_input_port())
    loggers = {"position": LogVectorOutput(ee.GetOutputPort("position"), builder, 0.01),
               "state": LogVectorOutput(ee.GetOutputPort("state"), builder, 0.01)}
    if meshcat is not None:
        add_visualization(builder, scene_graph, meshcat, skill, table_map)
    diagram = builder.Build()
    return Station(diagram, plant, scene_graph, table_map, scenario, skill, q0, x_start, obstacles_skill,
                   obstacles_world, loggers, meshcat)
