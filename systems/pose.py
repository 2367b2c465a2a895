"""The ``full_pose`` scenario: the Panda's tool centre point follows a 6-D pose skill.

Conventions. E is the ``panda_tcp`` frame, c_W a workspace centre and R_home the hand-down
orientation RollPitchYaw(π, 0, 0). The skill state is

    x = [p_WE − c_W (m); r (rad)],  r = Log(R_WE R_homeᵀ)  (first cover, ``ncds_drake.lie``),

so R_WE = Exp(r) R_home, and a skill velocity ẋ = [ṗ; ṙ] is the spatial velocity
V_WE = [ω; v] = [J_l(r) ṙ; ṗ] in W (J_l the left Jacobian of SO(3)). The chain is
PoseState → VelocityFieldSystem (zero-order hold) → PoseCommand →
CartesianImpedanceController (zero translational and rotational stiffness: the field
alone steers, through a stiff velocity-tracking damping) → plant.
"""

from dataclasses import dataclass, field

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.geometry import MeshcatVisualizer, MeshcatVisualizerParams, Rgba, Role, Sphere
from pydrake.math import RigidTransform, RollPitchYaw, RotationMatrix
from pydrake.systems.framework import DiagramBuilder, LeafSystem
from pydrake.systems.primitives import LogVectorOutput

from ncds_drake.errors import NCDSError
from ncds_drake.lie import so3_exp, so3_left_jacobian, so3_log
from ncds_drake.metrics import paper_dtwd
from ncds_drake.systems.controller import CartesianImpedanceController, ImpedanceGains
from ncds_drake.systems.field_system import skill_field_system
from ncds_drake.systems.latent_system import log_manifold_distance, manifold_report
from ncds_drake.systems.panda import add_panda_on_table
from ncds_drake.systems.station import TCP, solve_start
from ncds_drake.systems.run_loop import advance, publish_replay
from ncds_drake.systems.visualization import ROOT

POSE_UNITS = "m, rad"
POSE_CENTRE = (0.45, 0.0, 0.35)                      # c_W [m]
R_HOME = RotationMatrix(RollPitchYaw(np.pi, 0.0, 0.0))  # hand pointing down

# Zero stiffness on all six axes: the field alone steers. The damping is designed as for a
# 3000 N/m and 300 N·m/rad spring, so that the hand tracks the field's velocity within a
# few tens of milliseconds.
POSE_GAINS = ImpedanceGains(translational_stiffness=(0.0, 0.0, 0.0), rotational_stiffness=(0.0, 0.0, 0.0),
                            damping_reference_translational=3000.0, damping_reference_rotational=300.0)


@dataclass(frozen=True)
class PoseMap:
    """x = [p_WE − c_W; Log(R_WE R_homeᵀ)] ↔ X_WE."""

    centre_W: tuple = POSE_CENTRE
    R_home: RotationMatrix = R_HOME

    def to_state(self, X_WE: RigidTransform) -> np.ndarray:
        R = X_WE.rotation().matrix() @ self.R_home.matrix().T
        return np.concatenate([X_WE.translation() - np.asarray(self.centre_W), so3_log(R)])

    def to_transform(self, x) -> RigidTransform:
        x = np.asarray(x, dtype=np.float64)
        R = so3_exp(x[3:]) @ self.R_home.matrix()
        return RigidTransform(RotationMatrix(R), x[:3] + np.asarray(self.centre_W))

    def to_world_positions(self, x) -> np.ndarray:
        return np.asarray(x)[..., :3] + np.asarray(self.centre_W)

    @staticmethod
    def spatial_velocity(x, x_dot) -> np.ndarray:
        """V_WE = [ω; v] = [J_l(r) ṙ; ṗ]."""
        return np.concatenate([so3_left_jacobian(x[3:]) @ x_dot[3:], x_dot[:3]])


class PoseState(LeafSystem):
    """The measured TCP pose as the skill state.

    .. pydrake_system::

        name: PoseState
        input_ports:
        - plant_state
        output_ports:
        - state
        - position

    ``state`` (6) is x = [p_WE − c_W; Log(R_WE R_homeᵀ)]; ``position`` (3) is p_WE [m].
    """

    def __init__(self, plant, pose_map: PoseMap = PoseMap(), frame_name: str = TCP):
        super().__init__()
        self._plant = plant
        self._plant_context = plant.CreateDefaultContext()
        self._frame_E = plant.GetFrameByName(frame_name)
        self.pose_map = pose_map
        self._x = self.DeclareVectorInputPort("plant_state", plant.num_multibody_states())
        self.DeclareVectorOutputPort("state", 6, self._calc_state, prerequisites_of_calc={self._x.ticket()})
        self.DeclareVectorOutputPort("position", 3, self._calc_position,
                                     prerequisites_of_calc={self._x.ticket()})

    def _X_WE(self, context) -> RigidTransform:
        self._plant.SetPositionsAndVelocities(self._plant_context, self._x.Eval(context))
        return self._frame_E.CalcPoseInWorld(self._plant_context)

    def _calc_state(self, context, output):
        output.SetFromVector(self.pose_map.to_state(self._X_WE(context)))

    def _calc_position(self, context, output):
        output.SetFromVector(self._X_WE(context).translation())


class PoseCommand(LeafSystem):
    """Skill velocity ẋ = [ṗ; ṙ] at the state x → the controller's desired velocity and pose.

    .. pydrake_system::

        name: PoseCommand
        input_ports:
        - velocity
        - state
        output_ports:
        - desired_velocity
        - desired_pose

    ``desired_velocity`` (6) is V_WE = [J_l(r) ṙ; ṗ] in W. ``desired_pose`` is the skill's
    target pose X_WE*; it is not used on axes whose stiffness is zero.
    """

    def __init__(self, target, pose_map: PoseMap = PoseMap()):
        super().__init__()
        self.pose_map = pose_map
        self.X_WE_target = pose_map.to_transform(target)
        self._v = self.DeclareVectorInputPort("velocity", 6)
        self._x = self.DeclareVectorInputPort("state", 6)
        self.DeclareVectorOutputPort("desired_velocity", 6, self._calc_velocity,
                                     prerequisites_of_calc={self._v.ticket(), self._x.ticket()})
        self.DeclareAbstractOutputPort("desired_pose", lambda: AbstractValue.Make(RigidTransform()),
                                       self._calc_pose, prerequisites_of_calc={self.nothing_ticket()})

    def _calc_velocity(self, context, output):
        output.SetFromVector(self.pose_map.spatial_velocity(self._x.Eval(context), self._v.Eval(context)))

    def _calc_pose(self, context, output):
        output.set_value(self.X_WE_target)


@dataclass
class PoseStation:
    """A built full-pose station: the diagram and what ``run_pose`` needs."""

    diagram: object
    plant: object
    scene_graph: object
    skill: object
    pose_map: PoseMap
    q0: np.ndarray
    x_start: np.ndarray
    start_demo: int
    duration: float
    loggers: dict = field(default_factory=dict)
    meshcat: object = None


def check_pose_skill(skill) -> None:
    """A pose skill has ``dim`` 6, a (6,) ``target`` and a dataset in ``m, rad``."""
    for name in ("dim", "velocity", "target", "dataset"):
        if not hasattr(skill, name):
            raise NCDSError(f"a pose skill needs dim, velocity(x), target and dataset; this one has no {name!r}")
    if skill.dim != 6:
        raise NCDSError(f"the full_pose scenario needs a 6-D pose skill x = [p (m); r (rad)] (D=6); "
                        f"this skill has D={skill.dim}")
    units = getattr(skill.dataset, "units", None)
    if units != POSE_UNITS:
        raise NCDSError(f"the full_pose scenario needs a skill in units {POSE_UNITS!r} "
                        f"(e.g. trained on load_pose()); this skill's dataset is in {units!r}")
    target = np.asarray(skill.target, dtype=np.float64)
    if target.shape != (6,) or not np.all(np.isfinite(target)):
        raise NCDSError(f"the skill's target must be 6 finite numbers, got {target}")


def _add_pose_visualization(builder, scene_graph, meshcat, skill, pose_map: PoseMap):
    MeshcatVisualizer.AddToBuilder(builder, scene_graph, meshcat,
                                   MeshcatVisualizerParams(role=Role.kIllustration, publish_period=1 / 32))
    meshcat.Delete(ROOT)
    for i, demo in enumerate(skill.dataset.positions):
        meshcat.SetLine(f"{ROOT}/demos/{i}", pose_map.to_world_positions(demo).T, 2.0, Rgba(0.05, 0.05, 0.05, 1))
    meshcat.SetObject(f"{ROOT}/target", Sphere(0.006), Rgba(0.85, 0.1, 0.1, 1))
    meshcat.SetTransform(f"{ROOT}/target", pose_map.to_transform(skill.target))
    centre = np.asarray(pose_map.centre_W)
    meshcat.SetCameraPose(centre + np.array([0.6, -0.8, 0.4]), centre)


def wire_pose_loop(builder, plant, field_system, target, pose_map: PoseMap, q0, gains=None,
                   also_state=()) -> dict:
    """PoseState → ``field_system`` (its ``state`` → ``velocity``) → PoseCommand →
    CartesianImpedanceController → plant, added to ``builder``; returns the loggers
    (position, state, saturated, and the manifold distance of a latent field system).
    The pose state also feeds the input ports ``also_state`` (e.g. systems upstream of
    ``field_system``)."""
    state = builder.AddNamedSystem("pose_state", PoseState(plant, pose_map))
    cmd = builder.AddNamedSystem("pose_command", PoseCommand(target, pose_map))
    ctrl = builder.AddNamedSystem("controller", CartesianImpedanceController(plant, TCP, gains or POSE_GAINS,
                                                                             q_nominal=q0))
    plant_state = plant.get_state_output_port()
    builder.Connect(plant_state, state.get_input_port())
    builder.Connect(plant_state, ctrl.GetInputPort("plant_state"))
    builder.Connect(state.GetOutputPort("state"), field_system.GetInputPort("state"))
    for port in also_state:
        builder.Connect(state.GetOutputPort("state"), port)
    builder.Connect(state.GetOutputPort("state"), cmd.GetInputPort("state"))
    builder.Connect(field_system.GetOutputPort("velocity"), cmd.GetInputPort("velocity"))
    builder.Connect(cmd.GetOutputPort("desired_velocity"), ctrl.GetInputPort("desired_velocity"))
    builder.Connect(cmd.GetOutputPort("desired_pose"), ctrl.GetInputPort("desired_pose"))
    builder.Connect(ctrl.GetOutputPort("torque"), plant.get_actuation_input_port())
    loggers = {"position": LogVectorOutput(state.GetOutputPort("position"), builder, 0.01),
               "state": LogVectorOutput(state.GetOutputPort("state"), builder, 0.01),
               "saturated": LogVectorOutput(ctrl.GetOutputPort("saturated"), builder, 0.01)}
    log_manifold_distance(builder, field_system, loggers)
    return loggers


def build_pose_station(skill, duration: float = 10.0, field_rate: float = 200.0, start_demo: int = 0,
                       meshcat=None, centre_W=POSE_CENTRE, gains: ImpedanceGains | None = None,
                       time_step: float = 1e-3, compile: bool = False) -> PoseStation:
    """The full_pose Diagram for a 6-D pose ``skill``, starting at demo ``start_demo``'s first sample.

    A latent skill runs in a ``LatentSkillSystem`` (``compile``: through ``torch.compile``)."""
    check_pose_skill(skill)
    n_demos = skill.dataset.n_demos
    if not 0 <= start_demo < n_demos:
        raise NCDSError(f"start_demo must be in 0..{n_demos - 1}, got {start_demo}")
    if not (np.isfinite(duration) and duration > 0):
        raise NCDSError(f"duration must be a positive number of seconds, got {duration}")
    centre_W = tuple(float(c) for c in np.asarray(centre_W, dtype=np.float64).reshape(3))
    pose_map = PoseMap(centre_W, R_HOME)
    x_start = np.asarray(skill.dataset.positions[start_demo][0], dtype=np.float64)
    for name, x in (("start", x_start), ("target", np.asarray(skill.target))):
        if np.linalg.norm(x[3:]) >= np.pi:
            raise NCDSError(f"the skill's {name} orientation r has ‖r‖ = {np.linalg.norm(x[3:]):.4g} ≥ π, "
                            "outside the first cover")

    builder = DiagramBuilder()
    plant, scene_graph = add_panda_on_table(builder, time_step)
    q0 = solve_start(plant, pose_map.to_transform(x_start))

    fieldsys = builder.AddNamedSystem("velocity_field", skill_field_system(skill, field_rate, compile))
    loggers = wire_pose_loop(builder, plant, fieldsys, skill.target, pose_map, q0, gains)
    if meshcat is not None:
        _add_pose_visualization(builder, scene_graph, meshcat, skill, pose_map)
    diagram = builder.Build()
    return PoseStation(diagram, plant, scene_graph, skill, pose_map, q0, x_start, start_demo,
                       float(duration), loggers, meshcat)


def run_pose(station: PoseStation, duration: float | None = None, html=None) -> dict:
    """Simulate and measure: final position [mm] and orientation [deg] errors (from the plant's
    own TCP pose), the paper's "DTWD" of the TCP path against the start demo [mm], the
    real-time factor, wall seconds, the fraction of saturated control steps, and the logs."""
    duration = float(station.duration if duration is None else duration)
    context, wall = advance(station, duration)
    plant_context = station.plant.GetMyMutableContextFromRoot(context)

    pm, skill = station.pose_map, station.skill
    X_WE = station.plant.GetFrameByName(TCP).CalcPoseInWorld(plant_context)
    X_target = pm.to_transform(skill.target)
    R_err = X_WE.rotation().inverse().multiply(X_target.rotation())
    log_p = station.loggers["position"].FindLog(context)
    times, positions = log_p.sample_times(), log_p.data().T
    states = station.loggers["state"].FindLog(context).data().T
    saturated = station.loggers["saturated"].FindLog(context).data().ravel()
    demo_W = pm.to_world_positions(skill.dataset.positions[station.start_demo])
    result = {
        "scenario": "full_pose", "skill": getattr(skill.dataset, "name", None), "duration": duration,
        "wall_seconds": wall, "real_time_factor": duration / wall,
        "final_position_error_mm": 1e3 * float(np.linalg.norm(X_WE.translation() - X_target.translation())),
        "final_orientation_error_deg": float(np.degrees(R_err.ToAngleAxis().angle())),
        "path_paper_dtwd_mm": 1e3 * paper_dtwd(positions, demo_W),
        "saturated_fraction": float(np.mean(saturated > 0)) if saturated.size else 0.0,
        "times": times.tolist(), "tcp_path": positions.tolist(), "states": states.tolist(),
        "mapped_demo": demo_W.tolist(), "target_position": X_target.translation().tolist(),
    }
    result.update(manifold_report(station.loggers, context))
    result.update(publish_replay(station.meshcat, times, positions, html))
    return result
