"""The ``joint_space`` scenario: the Panda's 7 arm joints follow a joint-space skill q̇ = f(q).

The chain is JointState (measured q of the arm) → VelocityFieldSystem (zero-order hold at
``field_rate``) → JointVelocityController (inverse dynamics, q̈ = K_v (f(q) − q̇)) → plant
(bundled Panda + table, 1 kHz). The field is evaluated at the *measured* joints, so a
disturbance is answered by the field. The robot starts at the start demo's first q (plus
an optional offset); results are measured in joint space and, through forward kinematics,
at the tool centre point (TCP).

A skill is any object with ``dim`` (7), ``velocity(x)``, ``target`` (7,) and ``dataset``
(whose ``positions`` are the demonstrations' joint paths), e.g. a ``Skill`` trained on
``ncds_drake.data.robot.load_panda_v()``.
"""

from dataclasses import dataclass, field

import numpy as np
from pydrake.geometry import MeshcatVisualizer, MeshcatVisualizerParams, Rgba, Role, Sphere
from pydrake.math import RigidTransform
from pydrake.systems.framework import DiagramBuilder, LeafSystem
from pydrake.systems.primitives import LogVectorOutput

from ncds_drake.errors import NCDSError
from ncds_drake.metrics import paper_dtwd
from ncds_drake.systems.field_system import skill_field_system
from ncds_drake.systems.latent_system import log_manifold_distance, manifold_report
from ncds_drake.systems.joint_control import JointVelocityController, JointVelocityGains
from ncds_drake.systems.panda import ARM_JOINTS, HOME_Q, TCP_FRAME, add_panda_on_table
from ncds_drake.systems.run_loop import advance, publish_replay
from ncds_drake.systems.visualization import ROOT

N_ARM = len(ARM_JOINTS)


class JointState(LeafSystem):
    """The measured arm joints as the skill's state, and the TCP position for logging.

    .. pydrake_system::

        name: JointState
        input_ports:
        - plant_state
        output_ports:
        - state
        - position

    ``plant_state`` is the plant's [q; v]; ``state`` (7) the arm's q [rad]; ``position``
    (3) the TCP's p_WE [m] by forward kinematics.
    """

    def __init__(self, plant, frame_name: str = TCP_FRAME):
        super().__init__()
        self._plant = plant
        self._plant_context = plant.CreateDefaultContext()
        self._frame_E = plant.GetFrameByName(frame_name)
        self._arm_q = np.array([plant.GetJointByName(name).position_start() for name in ARM_JOINTS])
        self._x = self.DeclareVectorInputPort("plant_state", plant.num_multibody_states())
        self.DeclareVectorOutputPort("state", N_ARM, self._calc_state, prerequisites_of_calc={self._x.ticket()})
        self.DeclareVectorOutputPort("position", 3, self._calc_position, prerequisites_of_calc={self._x.ticket()})

    def _calc_state(self, context, output):
        output.SetFromVector(self._x.Eval(context)[self._arm_q])

    def _calc_position(self, context, output):
        self._plant.SetPositionsAndVelocities(self._plant_context, self._x.Eval(context))
        output.SetFromVector(self._frame_E.CalcPoseInWorld(self._plant_context).translation())


@dataclass
class JointStation:
    """A built joint_space station: the diagram and what a caller needs to run and read it."""

    diagram: object
    plant: object
    scene_graph: object
    skill: object
    q0: np.ndarray            # the plant's full start q (arm + fingers)
    start_demo: int
    duration: float
    loggers: dict = field(default_factory=dict)
    meshcat: object = None

    def tcp(self, q_arm) -> np.ndarray:
        """Forward kinematics: TCP positions (T, 3) [m] of arm configurations (T, 7) or (7,)."""
        q_arm = np.atleast_2d(np.asarray(q_arm, dtype=np.float64))
        context = self.plant.CreateDefaultContext()
        frame = self.plant.GetFrameByName(TCP_FRAME)
        q = np.array(self.q0, dtype=np.float64)
        out = np.zeros((len(q_arm), 3))
        for i, qa in enumerate(q_arm):
            q[:N_ARM] = qa
            self.plant.SetPositions(context, q)
            out[i] = frame.CalcPoseInWorld(context).translation()
        return out


def check_joint_skill(skill) -> None:
    """A joint-space skill has ``dim`` 7, ``velocity(x)``, a (7,) ``target`` and 7-D demonstrations."""
    for name in ("dim", "velocity", "target", "dataset"):
        if not hasattr(skill, name):
            raise NCDSError(f"a joint-space skill needs dim, velocity(x), target and dataset; "
                            f"this {type(skill).__name__} has no {name!r}")
    if not callable(skill.velocity):
        raise NCDSError("the skill's velocity must be callable: velocity(q) -> q̇ (7,)")
    if skill.dim != N_ARM:
        raise NCDSError(f"the joint_space scenario needs a skill over the Panda's {N_ARM} arm joints (D={N_ARM}); "
                        f"this skill has D={skill.dim}")
    target = np.asarray(skill.target, dtype=np.float64)
    if target.shape != (N_ARM,) or not np.all(np.isfinite(target)):
        raise NCDSError(f"the skill's target must be {N_ARM} finite joint angles [rad], got {target}")
    positions = getattr(skill.dataset, "positions", None)
    if not positions or any(np.shape(p)[1:] != (N_ARM,) for p in positions):
        raise NCDSError(f"the skill's dataset must hold joint-space demonstrations of shape (T, {N_ARM})")


def _add_joint_visualization(builder, scene_graph, meshcat, demos_W: list, target_W: np.ndarray):
    MeshcatVisualizer.AddToBuilder(builder, scene_graph, meshcat,
                                   MeshcatVisualizerParams(role=Role.kIllustration, publish_period=1 / 32))
    meshcat.Delete(ROOT)
    for i, path in enumerate(demos_W):
        meshcat.SetLine(f"{ROOT}/demos/{i}", np.ascontiguousarray(path.T), 2.0, Rgba(0.05, 0.05, 0.05, 1))
    meshcat.SetObject(f"{ROOT}/target", Sphere(0.006), Rgba(0.85, 0.1, 0.1, 1))
    meshcat.SetTransform(f"{ROOT}/target", RigidTransform(target_W))
    centre = np.mean(np.concatenate(demos_W), axis=0)
    meshcat.SetCameraPose(centre + np.array([0.6, -0.8, 0.5]), centre)


def build_joint_station(skill, duration: float = 10.0, field_rate: float = 200.0, start_demo: int = 0,
                        start_offset=None, meshcat=None, gains: JointVelocityGains | None = None,
                        time_step: float = 1e-3, compile: bool = False) -> JointStation:
    """The joint_space Diagram for a 7-D joint ``skill``, starting at demo ``start_demo``'s first
    q plus ``start_offset`` (7, rad). Raises NCDSError on bad input or a start outside the
    joint limits. A latent skill runs in a ``LatentSkillSystem`` (``compile``: through
    ``torch.compile``), any other in a ``VelocityFieldSystem``."""
    check_joint_skill(skill)
    n_demos = len(skill.dataset.positions)
    if not (isinstance(start_demo, (int, np.integer)) and 0 <= start_demo < n_demos):
        raise NCDSError(f"start_demo must be an integer in 0..{n_demos - 1}, got {start_demo!r}")
    if not (np.isfinite(duration) and duration > 0):
        raise NCDSError(f"duration must be a positive number of seconds, got {duration}")
    if not (np.isfinite(time_step) and 0 < time_step <= 0.01):
        raise NCDSError(f"time_step must be in (0, 0.01] s, got {time_step}")
    offset = np.zeros(N_ARM) if start_offset is None else np.asarray(start_offset, dtype=np.float64)
    if offset.shape != (N_ARM,) or not np.all(np.isfinite(offset)):
        raise NCDSError(f"start_offset must be {N_ARM} finite joint offsets [rad], got shape {offset.shape}")

    builder = DiagramBuilder()
    plant, scene_graph = add_panda_on_table(builder, time_step)

    q0 = np.array(HOME_Q, dtype=np.float64)
    q0[N_ARM:] = 0.0
    q0[:N_ARM] = np.asarray(skill.dataset.positions[start_demo][0], dtype=np.float64) + offset
    lower, upper = plant.GetPositionLowerLimits()[:N_ARM], plant.GetPositionUpperLimits()[:N_ARM]
    outside = np.flatnonzero((q0[:N_ARM] < lower) | (q0[:N_ARM] > upper))
    if outside.size:
        j = int(outside[0])
        raise NCDSError(f"the start q (demo {start_demo} + offset) puts {ARM_JOINTS[j]} at {q0[j]:.4f} rad, "
                        f"outside its limits [{lower[j]}, {upper[j]}]")

    state = builder.AddNamedSystem("joint_state", JointState(plant))
    fieldsys = builder.AddNamedSystem("velocity_field", skill_field_system(skill, field_rate, compile))
    ctrl = builder.AddNamedSystem("controller", JointVelocityController(plant, gains or JointVelocityGains()))
    builder.Connect(plant.get_state_output_port(), state.get_input_port())
    builder.Connect(plant.get_state_output_port(), ctrl.GetInputPort("plant_state"))
    builder.Connect(state.GetOutputPort("state"), fieldsys.GetInputPort("state"))
    builder.Connect(fieldsys.GetOutputPort("velocity"), ctrl.GetInputPort("desired_velocity"))
    builder.Connect(ctrl.GetOutputPort("torque"), plant.get_actuation_input_port())
    loggers = {"position": LogVectorOutput(state.GetOutputPort("position"), builder, 0.01),
               "state": LogVectorOutput(state.GetOutputPort("state"), builder, 0.01),
               "velocity": LogVectorOutput(fieldsys.GetOutputPort("velocity"), builder, 0.01),
               "saturated": LogVectorOutput(ctrl.GetOutputPort("saturated"), builder, time_step)}
    log_manifold_distance(builder, fieldsys, loggers)
    station = JointStation(None, plant, scene_graph, skill, q0, int(start_demo), float(duration), loggers, meshcat)
    if meshcat is not None:
        demos_W = [station.tcp(p) for p in skill.dataset.positions]
        _add_joint_visualization(builder, scene_graph, meshcat, demos_W, station.tcp(skill.target)[0])
    station.diagram = builder.Build()
    return station


def run_joint(station: JointStation, duration: float | None = None, html=None) -> dict:
    """Simulate and measure: the final joint error ‖q − q*‖ [rad], the final TCP error against
    FK(q*) [mm], the TCP path and its paper "DTWD" against the start demo's TCP path [mm],
    the real-time factor, wall seconds, the number of saturated control steps, and the logs."""
    duration = float(station.duration if duration is None else duration)
    context, wall = advance(station, duration)
    plant_context = station.plant.GetMyMutableContextFromRoot(context)

    skill = station.skill
    target = np.asarray(skill.target, dtype=np.float64)
    q_final = station.plant.GetPositions(plant_context)[:N_ARM]
    log_p = station.loggers["position"].FindLog(context)
    times, positions = log_p.sample_times(), log_p.data().T
    joints = station.loggers["state"].FindLog(context).data().T
    saturated = station.loggers["saturated"].FindLog(context).data().ravel()
    demo_W = station.tcp(skill.dataset.positions[station.start_demo])
    target_W = station.tcp(target)[0]
    result = {
        "scenario": "joint_space", "skill": getattr(skill.dataset, "name", None), "duration": duration,
        "wall_seconds": wall, "real_time_factor": duration / wall,
        "final_joint_error_rad": float(np.linalg.norm(q_final - target)),
        "final_tcp_error_mm": 1e3 * float(np.linalg.norm(station.tcp(q_final)[0] - target_W)),
        "path_paper_dtwd_mm": 1e3 * paper_dtwd(positions, demo_W),
        "saturated_steps": int(np.count_nonzero(saturated > 0)), "control_steps": int(saturated.size),
        "times": times.tolist(), "tcp_path": positions.tolist(), "joint_path": joints.tolist(),
        "joint_error": np.linalg.norm(joints - target, axis=1).tolist(),
        "demo_tcp_path": demo_W.tolist(), "target_tcp": target_W.tolist(),
    }
    result.update(manifold_report(station.loggers, context))
    result.update(publish_replay(station.meshcat, times, positions, html))
    return result
