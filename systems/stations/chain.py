"""The skill chain on top of a station: state → skill → command → controller → torques.

``add_skill_chain(builder, station, skill)`` wires, by the scenario's space,

- planar: ``EndEffectorState`` (tcp_pose → x) → skill → [``ModulationSystem`` around the
  cylinders] → ``EndEffectorCommand`` → ``CartesianImpedanceController`` (in-plane stiffness
  0: the field alone steers; height and orientation held);
- pose: ``PoseState`` → skill → ``PoseCommand`` → ``CartesianImpedanceController`` (all
  stiffness 0, a stiff velocity-tracking damping). With a safety region the skill is the
  latent skill modulated by its ``SafetyField`` and reads the station's ``obstacles`` (world
  centres − c_W) and, where the station exports them, their ``obstacle_velocities`` (the
  modulation then bends the velocity relative to their motion); with a camera it reads the
  ``camera_image`` (and a drop skill follows once the grasp is reached, through ``PhaseSwitch``);
- joint: ``JointState`` → skill → ``JointVelocityController`` (inverse dynamics).

The skill is always evaluated at the *measured* state, so a push is answered by the field.
Every guarding system is built with the scenario's ``fault_mode`` (``ncds_drake.systems.fault``);
with "stop" their ``fault`` outputs are in ``Chain.ports`` as ``fault:NAME``.
"""

import logging
from dataclasses import dataclass, field

import numpy as np
from pydrake.systems.primitives import AffineSystem

from ncds_drake.compiled import is_cached
from ncds_drake.errors import NCDSError
from ncds_drake.export.source import check_exportable
from ncds_drake.safety.field import SafetyConfig, SafetyField
from ncds_drake.safety.modulation import Cylinder, check_free
from ncds_drake.safety.riemann import GaussianObstacle, fit_decoder_variance
from ncds_drake.skills.modulated import ModulatedSkill
from ncds_drake.systems.controller import CartesianImpedanceController, ImpedanceGains
from ncds_drake.systems.end_effector import EndEffectorCommand, EndEffectorState
from ncds_drake.systems.joint import JointState
from ncds_drake.systems.joint_control import JointVelocityController, JointVelocityGains
from ncds_drake.systems.modulation_system import ModulationSystem
from ncds_drake.systems.phase_switch import PhaseSwitch
from ncds_drake.systems.pose import PoseCommand, PoseState
from ncds_drake.systems.skill_system import skill_system
from ncds_drake.systems.stations.panda import TCP_FRAME
from ncds_drake.systems.stations.scenario import Planar, Pose
from ncds_drake.systems.stations.station import R_DRAWING, Station

# In-plane stiffness 0: the field alone steers in the table plane, through a stiff
# velocity-tracking damping (designed as for 3000 N/m); height and orientation are held
# by Franka's usual 300 N/m and 20 N·m/rad.
DRAWING_GAINS = ImpedanceGains(translational_stiffness=(0.0, 0.0, 300.0), damping_reference_translational=3000.0)
# Zero stiffness on all six axes: the field alone steers. The damping is designed as for a
# 3000 N/m and 300 N·m/rad spring, so that the hand tracks the field's velocity within a
# few tens of milliseconds.
POSE_GAINS = ImpedanceGains(translational_stiffness=(0.0, 0.0, 0.0), rotational_stiffness=(0.0, 0.0, 0.0),
                            damping_reference_translational=3000.0, damping_reference_rotational=300.0)

log = logging.getLogger(__name__)
_WARNED = False          # the numpy fallback of compile: auto is said once per process


@dataclass
class Chain:
    """What ``add_skill_chain`` added: the skill it runs (for a safety region: the modulated
    one), its systems by name, and the output ports worth logging."""

    skill: object
    systems: dict = field(default_factory=dict)
    ports: dict = field(default_factory=dict)


def safety_skill(station: Station, skill) -> ModulatedSkill:
    """The latent skill inside the station's safety region (a ModulatedSkill as given, if it
    has as many obstacles), its obstacles in skill coordinates o_W − c_W."""
    spheres, c = station.spheres, np.asarray(station.skill_map.centre_W)
    if skill.kind == "modulated":
        if len(skill.field.obstacles) != len(spheres.centres):
            raise NCDSError(f"the modulated skill has {len(skill.field.obstacles)} obstacle(s), the scenario "
                            f"{len(spheres.centres)}")
        return skill.bind(spheres.centres - c)
    obstacles = [GaussianObstacle(tuple(o - c), float(r), float(w))
                 for o, r, w in zip(spheres.centres, spheres.radii, spheres.weights)]
    variance = skill.variance if skill.variance is not None else fit_decoder_variance(skill)
    config = SafetyConfig(tangential=station.scenario.space.tangential)
    return ModulatedSkill(SafetyField(skill, obstacles, config, variance=variance))


def compiled_query(setting, skill, moving_obstacles: bool = False) -> bool:
    """Whether ``skill``'s query runs compiled under the scenario's ``compile`` (Scenario).
    With "auto": a plain skill on the default model whose native library builds (about a
    second, once per machine; where no compiler builds it, the numpy query, said once), and a
    latent or modulated skill whose AOTInductor package is already in the compile cache (one
    takes minutes to build: ``compile: true`` builds it; a modulated skill among moving
    obstacles keeps numpy, the compiled query has no obstacle velocities)."""
    if setting is not True and setting != "auto":
        return False
    if setting is True:
        return skill.is_latent or skill.kind == "plain"
    if skill.kind in ("latent", "modulated"):
        return not (skill.kind == "modulated" and moving_obstacles) and is_cached(skill)
    if skill.kind != "plain" or getattr(skill, "compiled", None) is not None:
        return skill.kind == "plain"
    try:
        check_exportable(skill)
    except NCDSError:
        return False                     # another model: its numpy query is the only one
    try:
        skill.compile()
    except NCDSError as exc:
        global _WARNED
        if not _WARNED:
            log.warning("the skill's field runs its numpy query (compile: auto): %s", exc)
            _WARNED = True
        return False
    return True


def field_rate(scenario, skill) -> float:
    return scenario.latent_field_rate if skill.is_latent else scenario.field_rate


def add_skill_chain(builder, station: Station, skill, drop=None) -> Chain:
    """Add the chain for ``skill`` (and, in a vision scenario, the ``drop`` skill) on top of
    ``station`` (its diagram already in ``builder``); returns the :class:`Chain`."""
    sc, sp, st = station.scenario, station.scenario.space, station.diagram
    plant_state, tcp_pose = st.GetOutputPort("plant_state"), st.GetOutputPort("tcp_pose")
    if isinstance(sp, Pose) and sp.obstacles:
        skill = safety_skill(station, skill)
    compile = compiled_query(sc.compile, skill, st.HasOutputPort("obstacle_velocities"))
    chain = Chain(skill)
    add = lambda name, system: chain.systems.setdefault(name, builder.AddNamedSystem(name, system))  # noqa: E731
    if isinstance(sp, Planar):
        state = add("skill_state", EndEffectorState(station.skill_map)).GetOutputPort("state")
        builder.Connect(tcp_pose, chain.systems["skill_state"].get_input_port())
    elif isinstance(sp, Pose):
        state = add("skill_state", PoseState(station.skill_map)).GetOutputPort("state")
        builder.Connect(tcp_pose, chain.systems["skill_state"].get_input_port())
    else:
        state = add("skill_state", JointState(station.plant)).GetOutputPort("state")
        builder.Connect(plant_state, chain.systems["skill_state"].get_input_port())

    hold = sc.vision.hold if sc.vision is not None else "first"
    mode = sc.fault_mode
    frames = sc.vision.camera_rate if sc.vision is not None else None    # the camera renders once a frame
    fieldsys = add("skill", skill_system(skill, field_rate(sc, skill), hold=hold, compile=compile, on_fault=mode,
                                         condition_rate=frames))
    builder.Connect(state, fieldsys.GetInputPort("state"))
    velocity = fieldsys.GetOutputPort("velocity")
    if skill.kind == "modulated":
        n = skill.obstacle_size
        offset = np.tile(np.asarray(station.skill_map.centre_W), n // 3)
        to_skill = add("obstacles_in_skill_frame", AffineSystem(np.zeros((0, 0)), np.zeros((0, n)), np.zeros(0),
                                                                np.zeros((n, 0)), np.eye(n), -offset))
        builder.Connect(st.GetOutputPort("obstacles"), to_skill.get_input_port())
        builder.Connect(to_skill.get_output_port(), fieldsys.GetInputPort("obstacles"))
        if st.HasOutputPort("obstacle_velocities"):     # moving obstacles (the same in skill coordinates)
            builder.Connect(st.GetOutputPort("obstacle_velocities"), fieldsys.GetInputPort("obstacle_velocities"))
    if sc.vision is not None:
        builder.Connect(st.GetOutputPort("camera_image"), fieldsys.GetInputPort("condition"))
        if drop is not None:
            dropsys = add("drop_skill", skill_system(drop, sc.field_rate, hold="first", on_fault=mode))
            builder.Connect(st.GetOutputPort("camera_image"), dropsys.GetInputPort("condition"))
            builder.Connect(state, dropsys.GetInputPort("state"))
            switch = add("phase_switch", PhaseSwitch(6, 1.0 / sc.field_rate, on_fault=mode))
            builder.Connect(state, switch.GetInputPort("state"))
            builder.Connect(velocity, switch.GetInputPort("grasp_velocity"))
            builder.Connect(fieldsys.GetOutputPort("equilibrium"), switch.GetInputPort("grasp_equilibrium"))
            builder.Connect(dropsys.GetOutputPort("velocity"), switch.GetInputPort("drop_velocity"))
            velocity = switch.GetOutputPort("velocity")
            chain.ports["phase"] = switch.GetOutputPort("phase")
    if isinstance(sp, Planar) and sp.obstacles:
        tm = station.skill_map
        cylinders = [Cylinder(center=tm.to_skill(np.r_[xy, 0.0]), radius=r / tm.scale, margin=m / tm.scale)
                     for xy, r, _h, m in station.cylinders]
        check_free(cylinders, np.stack([station.x_start, skill.target]), "start and target")
        mod = add("modulation", ModulationSystem(cylinders, 2, sp.reactivity, on_fault=mode,
                                                 target=skill.target if sp.towards_target else None,
                                                 period=1.0 / field_rate(sc, skill)))
        builder.Connect(state, mod.GetInputPort("state"))
        builder.Connect(velocity, mod.GetInputPort("velocity"))
        velocity = mod.GetOutputPort("velocity")

    if isinstance(sp, Planar) or isinstance(sp, Pose):
        if isinstance(sp, Planar):
            cmd = add("command", EndEffectorCommand(station.skill_map, R_DRAWING))
            gains = DRAWING_GAINS
        else:
            target = skill.tasks[sc.vision.position].target if sc.vision is not None else skill.target
            cmd = add("command", PoseCommand(target, station.skill_map))
            builder.Connect(state, cmd.GetInputPort("state"))
            gains = POSE_GAINS
        ctrl = add("controller", CartesianImpedanceController(station.plant, TCP_FRAME, gains, q_nominal=station.q0,
                                                              on_fault=mode))
        builder.Connect(velocity, cmd.GetInputPort("velocity"))
        builder.Connect(cmd.GetOutputPort("desired_velocity"), ctrl.GetInputPort("desired_velocity"))
        builder.Connect(cmd.GetOutputPort("desired_pose"), ctrl.GetInputPort("desired_pose"))
    else:
        ctrl = add("controller", JointVelocityController(station.plant, JointVelocityGains(sp.velocity_gain),
                                                         on_fault=mode))
        builder.Connect(velocity, ctrl.GetInputPort("desired_velocity"))
    builder.Connect(plant_state, ctrl.GetInputPort("plant_state"))
    builder.Connect(ctrl.GetOutputPort("torque"), st.GetInputPort("actuation"))
    chain.ports.update({"state": state, "velocity": velocity, "saturated": ctrl.GetOutputPort("saturated"),
                        "limited": ctrl.GetOutputPort("limited"),
                        "update_seconds": fieldsys.GetOutputPort("update_seconds")})
    for name in ("manifold_distance", "latent_state", "safety", "task_probabilities", "equilibrium"):
        if fieldsys.HasOutputPort(name):
            chain.ports[name] = fieldsys.GetOutputPort(name)
    if mode == "stop":                                 # when the safe stop came, and from where
        for name in ("skill", "drop_skill", "phase_switch", "modulation", "controller"):
            if name in chain.systems:
                chain.ports[f"fault:{name}"] = chain.systems[name].GetOutputPort("fault")
    return chain
