"""The station over LCM (``hardware: lcm``): a real Panda behind drake-franka-driver, or the
stand-in ``ncds-drake sim-driver``, in place of the simulated plant.

``build_lcm_station(scenario, skill)`` returns the same :class:`Station` as ``build_station``,
with the same exported ports (``plant_state``, ``tcp_pose``, ``tcp_position``, ``actuation``
and, with a safety region, ``obstacles``), so ``add_skill_chain`` and its controller are
unchanged. Inside, the plant is replaced by Drake's LCM interface to a Franka driver::

    LcmInterfaceSystem
    LcmSubscriberSystem(PANDA_STATUS) → PandaStatusReceiver → MeasuredState → plant_state
    actuation → TorqueLink → lcmt_panda_command (torque mode) on PANDA_COMMAND

The bundled Panda model (a MultibodyPlant that is never simulated) serves only kinematics
and dynamics. The wire carries the 7 arm joints; ``plant_state`` holds the fingers at the
start posture (the hand has its own driver), and their torques are not sent.

Drake's ``PandaCommandSender`` stamps a command with the diagram's clock, while the driver
drops any command older than ``--expire_sec`` (0.1 s) by its own wall clock: ``TorqueLink``
instead stamps each command with the ``utime`` of the status it answers. It answers each
status once, sends nothing before the first, refuses a first status away from the start
posture, fails when none came within ``start_timeout``, and after ``stale_timeout`` without
a new status latches ``stopped`` and is silent for good: under FCI silence is safe (the
driver falls back to gravity compensation with damping), a zero torque is not (the arm
would float). Statuses are checked before Drake's receiver sees them (which would abort the
process on a wrong joint count or a message of another type).
"""

import logging
import math
import os
import struct
import time
from dataclasses import dataclass, replace

import numpy as np
from drake import lcmt_panda_command, lcmt_panda_status
from pydrake.geometry import Cylinder as CylinderShape
from pydrake.geometry import MeshcatVisualizer, MeshcatVisualizerParams, Role, SceneGraph
from pydrake.lcm import DrakeLcm
from pydrake.manipulation import PandaControlMode, PandaStatusReceiver, kPandaArmNumJoints
from pydrake.math import RigidTransform
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import MultibodyPlant
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder, EventStatus, LeafSystem

# The C++ serializer is what LcmSubscriberSystem.Make(..., use_cpp_serializer=True) uses; it
# gives the C++ message values that Drake's Panda receivers take.
from pydrake.systems.lcm import LcmInterfaceSystem, LcmSubscriberSystem, SerializerInterface, _Serializer_
from pydrake.systems.rendering import MultibodyPositionToGeometryPose

from ncds_drake.errors import NCDSError
from ncds_drake.systems.stations.panda import ARM_JOINTS, add_panda, add_table
from ncds_drake.systems.stations.scenario import load_scenario
from ncds_drake.systems.stations.station import Station, build_station, sphere_source
from ncds_drake.systems.tcp import TcpPose

log = logging.getLogger(__name__)

NO_STATUS = -1            # the utime of the placeholder status held until the first arrives
PROBE_MS = 300            # how long the URL probe waits for its own message [ms]


def describe_url(lcm) -> str:
    return lcm.get_lcm_url() or "LCM's default URL"


def open_lcm(url: str) -> DrakeLcm:
    """A DrakeLcm on ``url`` ("" for LCM's default), known to work.

    DrakeLcm only prints when it cannot open a URL and then quietly runs on an in-process
    queue, where a message published to oneself still comes back; so the probe is one
    instance publishing and another receiving on a channel of its own (memq:// is
    in-process by design and needs no probe)."""
    if url.startswith("memq://"):
        return DrakeLcm(url)
    sender, receiver = DrakeLcm(url), DrakeLcm(url)
    channel, got = f"NCDS_LCM_PROBE_{os.getpid()}_{id(receiver)}", []
    subscription = receiver.Subscribe(channel, got.append)
    sender.Publish(channel, b"probe")
    receiver.HandleSubscriptions(PROBE_MS)
    del subscription
    if not got:
        shown = url or f"LCM's default URL ({receiver.get_lcm_url()})"
        raise NCDSError(f"the LCM URL {shown} cannot be opened: a probe message published on it did not come back "
                        "(LCM's reason is printed above; a udpm:// URL needs a multicast route, e.g. "
                        "`ip route add 224.0.0.0/4 dev lo` for ttl=0)")
    return DrakeLcm(url)


class CheckedSerializer(SerializerInterface):
    """The C++ serializer of ``lcm_type``, refusing a message of another type or one that
    ``check`` (a function of the decoded Python message returning a complaint or None)
    rejects, with an NCDSError naming the channel. ``default`` is the value held before any
    message arrives."""

    def __init__(self, lcm_type, channel: str, check, default):
        SerializerInterface.__init__(self)
        self._type, self._channel, self._check = lcm_type, channel, check
        self._cpp = _Serializer_[lcm_type]()
        self._default = default.encode()
        self._fingerprint = struct.pack(">Q", lcm_type().get_hash())

    def CreateDefaultValue(self):
        value = self._cpp.CreateDefaultValue()
        self._cpp.Deserialize(self._default, value)
        return value

    def Deserialize(self, buffer, abstract_value):
        data = bytes(buffer)
        name = self._type.__name__
        if data[:8] != self._fingerprint:
            raise NCDSError(f"{self._channel} carried a message that is not an {name} (fingerprint "
                            f"{data[:8].hex() or 'none'}, expected {self._fingerprint.hex()}): another program "
                            "publishes on this channel")
        try:
            message = self._type.decode(data)
        except Exception as exc:  # noqa: BLE001 - any decode failure is the same bad message
            raise NCDSError(f"{self._channel}: a truncated or corrupt {name} ({exc})") from None
        if len(message.encode()) != len(data):     # Drake's C++ decoder aborts on trailing bytes
            raise NCDSError(f"{self._channel}: a {name} with {len(data) - len(message.encode())} bytes too many")
        complaint = self._check(message)
        if complaint:
            raise NCDSError(f"{self._channel}: {complaint}")
        self._cpp.Deserialize(data, abstract_value)

    def Serialize(self, abstract_value):
        return self._cpp.Serialize(abstract_value)

    def decode(self, abstract_value):
        """The Python message of a C++ value on this serializer's port."""
        return self._type.decode(self._cpp.Serialize(abstract_value))

    def utime(self, abstract_value) -> int:
        """Its ``utime``, the first field of both Panda messages, without decoding the rest."""
        return struct.unpack_from(">q", self._cpp.Serialize(abstract_value), 8)[0]


def check_status(message) -> str | None:
    """What is wrong with a status for the 7-joint arm (None: nothing)."""
    n = kPandaArmNumJoints
    if message.num_joints != n:
        return f"the status has {message.num_joints} joints, the Panda arm has {n}"
    for name in ("joint_position", "joint_velocity"):
        if not np.all(np.isfinite(getattr(message, name))):
            return f"the status's {name} holds NaN or inf: {getattr(message, name)}"
    return None


def placeholder_status(q_arm) -> lcmt_panda_status:
    """The status held until the first arrives: the start posture at rest, utime NO_STATUS,
    so that everything downstream computes at the start (and nothing is sent)."""
    message = lcmt_panda_status()
    n = kPandaArmNumJoints
    message.utime, message.num_joints = NO_STATUS, n
    message.joint_position = [float(v) for v in q_arm]
    for name in ("joint_position_desired", "joint_velocity", "joint_velocity_desired", "joint_acceleration_desired",
                 "joint_torque", "joint_torque_desired", "joint_torque_external"):
        setattr(message, name, [0.0] * n)
    return message


def status_serializer(channel: str, q_arm) -> CheckedSerializer:
    return CheckedSerializer(lcmt_panda_status, channel, check_status, placeholder_status(q_arm))


def arm_indices(plant):
    """(positions, velocities, actuators) of the arm joints in the plant, in joint order."""
    joints = [plant.GetJointByName(name) for name in ARM_JOINTS]
    actuator_of = {plant.get_joint_actuator(i).joint().index(): k
                   for k, i in enumerate(plant.GetJointActuatorIndices())}
    return (np.array([j.position_start() for j in joints]), np.array([j.velocity_start() for j in joints]),
            np.array([actuator_of[j.index()] for j in joints]))


class MeasuredState(LeafSystem):
    """The plant's [q; v] from the measured arm joints, the fingers held at ``q0``'s (at rest).

    .. pydrake_system::

        name: MeasuredState
        input_ports:
        - position_measured
        - velocity_measured
        output_ports:
        - plant_state
    """

    def __init__(self, plant, q0):
        super().__init__()
        self._q_arm, self._v_arm, _ = arm_indices(plant)
        self._q0 = np.array(q0, dtype=np.float64)
        self._nv = plant.num_velocities()
        n = kPandaArmNumJoints
        self._q = self.DeclareVectorInputPort("position_measured", n)
        self._v = self.DeclareVectorInputPort("velocity_measured", n)
        self.DeclareVectorOutputPort("plant_state", plant.num_multibody_states(), self._calc,
                                     prerequisites_of_calc={self._q.ticket(), self._v.ticket()})

    def _calc(self, context, output):
        q, v = self._q0.copy(), np.zeros(self._nv)
        q[self._q_arm] = self._q.Eval(context)
        v[self._v_arm] = self._v.Eval(context)
        output.SetFromVector(np.concatenate([q, v]))


@dataclass(frozen=True)
class LinkState:
    """What the link remembers: the utime of the last status it took in (NO_STATUS: none
    yet), when that came, how many came, when the first came and when the link stopped
    (None: it did not). In the Context it is the discrete vector ``LinkState.vector``."""

    answered: int = NO_STATUS
    status_time: float = math.nan
    statuses: int = 0
    linked_at: float | None = None
    stopped_at: float | None = None

    @staticmethod
    def from_vector(v) -> "LinkState":
        def when(x):
            return None if math.isnan(x) else float(x)
        return LinkState(int(v[0]), float(v[1]), int(v[2]), when(v[3]), when(v[4]))

    def vector(self) -> np.ndarray:
        def value(x):
            return math.nan if x is None else x
        return np.array([self.answered, self.status_time, self.statuses, value(self.linked_at),
                         value(self.stopped_at)], dtype=np.float64)


class TorqueLink(LeafSystem):
    """The command side of the link: τ for the arm on ``command_channel``, once per status.

    .. pydrake_system::

        name: TorqueLink
        input_ports:
        - status
        - actuation
        - plant_state
        output_ports:
        - stopped

    ``status`` is the checked ``lcmt_panda_status`` (C++ value), ``actuation`` the chain's
    torques (all actuators), ``plant_state`` the measured [q; v]. Every ``period`` a periodic
    publish sends an ``lcmt_panda_command`` in torque mode (``PandaControlMode.kTorque``)
    answering a status not answered yet, stamped with that status's ``utime``; with
    ``gravity="subtract"`` its torques are τ − τ_g(q), since FCI adds gravity itself. The
    periodic update after it records the status as answered and watches the link (module
    docstring). ``stopped`` is 1 once the link stopped.
    """

    def __init__(self, plant, q0, lcm, serializer: CheckedSerializer, link, period: float):
        super().__init__()
        self._plant, self._plant_context = plant, plant.CreateDefaultContext()
        self._q_arm, self._v_arm, self._u_arm = arm_indices(plant)
        self._q0_arm = np.asarray(q0, dtype=np.float64)[self._q_arm]
        self._lcm, self._serializer, self._link = lcm, serializer, link
        self._status = self.DeclareAbstractInputPort("status", serializer.CreateDefaultValue())
        self._u = self.DeclareVectorInputPort("actuation", plant.num_actuated_dofs())
        self._x = self.DeclareVectorInputPort("plant_state", plant.num_multibody_states())
        self._state = self.DeclareDiscreteState(LinkState().vector())
        self.DeclarePeriodicPublishEvent(period, 0.0, self._send)
        self.DeclarePeriodicDiscreteUpdateEvent(period, 0.0, self._watch)
        self.DeclareVectorOutputPort("stopped", 1, self._calc_stopped, prerequisites_of_calc={self.xd_ticket()})

    def link_state(self, context) -> LinkState:
        return LinkState.from_vector(context.get_discrete_state(self._state).get_value())

    def _stale(self, state: LinkState, t: float) -> bool:
        return state.answered != NO_STATUS and t - state.status_time > self._link.stale_timeout

    def check_start(self, message) -> None:
        """Refuse a first status whose arm posture is not the start's (nothing is sent)."""
        gap = np.abs(np.asarray(message.joint_position) - self._q0_arm)
        j = int(np.argmax(gap))
        if gap[j] > self._link.start_tolerance:
            shown = np.array2string(self._q0_arm, precision=3, separator=", ")
            raise NCDSError(f"the robot's first status puts {ARM_JOINTS[j]} at {message.joint_position[j]:.3f} rad, "
                            f"{gap[j]:.3f} rad from the start posture (tolerance lcm.start_tolerance = "
                            f"{self._link.start_tolerance:g} rad); nothing was sent. Move the arm to q = {shown} "
                            "first")

    def _send(self, context):
        state = self.link_state(context)
        utime = self._serializer.utime(self._status.EvalAbstract(context))
        if state.stopped_at is not None or utime in (NO_STATUS, state.answered) or self._stale(state, context.get_time()):
            return EventStatus.DidNothing()
        if state.answered == NO_STATUS:
            self.check_start(self._serializer.decode(self._status.EvalAbstract(context)))
        self._lcm.Publish(self._link.command_channel, self.command(context, utime).encode())
        return EventStatus.Succeeded()

    def command(self, context, utime: int) -> lcmt_panda_command:
        """The command answering the status ``utime``: the arm's torques, gravity as configured."""
        tau = np.asarray(self._u.Eval(context))[self._u_arm]
        if self._link.gravity == "subtract":
            self._plant.SetPositionsAndVelocities(self._plant_context, self._x.Eval(context))
            tau = tau + self._plant.CalcGravityGeneralizedForces(self._plant_context)[self._v_arm]
        if not np.all(np.isfinite(tau)):
            raise NCDSError(f"the arm torque to send holds NaN or inf: {tau}; nothing was sent")
        command = lcmt_panda_command()
        command.utime = int(utime)
        command.num_joint_position = command.num_joint_velocity = 0
        command.joint_position, command.joint_velocity = [], []
        command.num_joint_torque = kPandaArmNumJoints
        command.joint_torque = [float(v) for v in tau]
        command.control_mode_expected = PandaControlMode.kTorque
        return command

    def _watch(self, context, discrete_state):
        old = self.link_state(context)
        t, link = context.get_time(), self._link
        if old.stopped_at is not None:
            return EventStatus.DidNothing()
        if self._stale(old, t):
            log.warning("LCM link stopped at t=%.3f s: no status on %s for %.0f ms (lcm.stale_timeout); "
                        "no command is sent any more", t, link.status_channel, 1e3 * (t - old.status_time))
            new = replace(old, stopped_at=t)
        else:
            utime = self._serializer.utime(self._status.EvalAbstract(context))
            if utime == NO_STATUS:
                if t >= link.start_timeout:
                    raise NCDSError(f"no lcmt_panda_status on {link.status_channel} ({describe_url(self._lcm)}) "
                                    f"within {link.start_timeout:g} s (lcm.start_timeout): is the driver running on "
                                    "this URL, with --control_mode=torque (drake-franka-driver) or as "
                                    "`ncds-drake sim-driver`?")
                return EventStatus.DidNothing()
            if utime == old.answered:
                return EventStatus.DidNothing()
            if old.answered == NO_STATUS:
                self.check_start(self._serializer.decode(self._status.EvalAbstract(context)))
            new = replace(old, answered=utime, status_time=t, statuses=old.statuses + 1,
                          linked_at=t if old.linked_at is None else old.linked_at)
        discrete_state.get_mutable_vector(self._state).SetFromVector(new.vector())
        return EventStatus.Succeeded()

    def _calc_stopped(self, context, output):
        output.SetAtIndex(0, 0.0 if self.link_state(context).stopped_at is None else 1.0)


@dataclass
class LcmStation(Station):
    """A Station over LCM: also its DrakeLcm, the link system, the simulated ``world`` the
    scenario describes (where the in-process stand-in's Panda lives) and, once run against
    it, the ``Lockstep`` (``sim_driver``)."""

    lcm: object = None
    link: TorqueLink | None = None
    world: Station | None = None
    lockstep: object = None
    ran: bool = False

    def claim(self) -> None:
        """Mark the station run; a second run would take in the first one's last messages,
        which Drake's LCM subscribers keep outside the Context."""
        if self.ran:
            raise NCDSError("this LCM station was run already; build a new one for another run")
        self.ran = True


def add_visual_panda(builder, scenario, cylinders, table_z: float):
    """The bundled Panda, table and cylinders as a MultibodyPlant that is never simulated,
    registered with a SceneGraph in ``builder`` (for Meshcat) and finalized."""
    scene_graph = builder.AddNamedSystem("scene_graph", SceneGraph())
    plant = MultibodyPlant(scenario.time_step)
    plant.RegisterAsSourceForSceneGraph(scene_graph)
    parser = Parser(plant)
    add_panda(plant, parser)
    add_table(plant, parser)
    for k, (xy, r, h, _m) in enumerate(cylinders):
        plant.RegisterVisualGeometry(plant.world_body(), RigidTransform([xy[0], xy[1], table_z + h / 2]),
                                     CylinderShape(r, h), f"obstacle_{k}", np.array([0.9, 0.45, 0.1, 1]))
    plant.Finalize()
    return plant, scene_graph


def build_lcm_station(scenario, skill, meshcat=None, lcm=None) -> LcmStation:
    """The Station of ``scenario`` over LCM (module docstring), placed for ``skill`` as
    ``build_station`` places it. ``lcm``: a DrakeLcm to use (default: ``scenario.lcm.url``
    opened and probed; NCDSError when it cannot be). With ``meshcat`` the measured robot is
    drawn there."""
    scenario = load_scenario(scenario)
    if scenario.vision is not None:
        raise NCDSError(f"scenario {scenario.name!r}: hardware 'lcm' has no camera; a vision scenario runs simulated")
    world = build_station(replace(scenario, hardware="sim"), skill)
    link = scenario.lcm
    lcm = open_lcm(link.url) if lcm is None else lcm

    builder = DiagramBuilder()
    if meshcat is not None:
        table_z = world.skill_map.table_z if world.cylinders else 0.0
        plant, scene_graph = add_visual_panda(builder, scenario, world.cylinders, table_z)
    else:
        plant, scene_graph = MultibodyPlant(scenario.time_step), None
        add_panda(plant)
        plant.Finalize()
    q_arm, _, _ = arm_indices(plant)
    builder.AddNamedSystem("lcm", LcmInterfaceSystem(lcm))
    serializer = status_serializer(link.status_channel, world.q0[q_arm])
    status = builder.AddNamedSystem("status_subscriber", LcmSubscriberSystem(link.status_channel, serializer, lcm))
    receiver = builder.AddNamedSystem("status_receiver", PandaStatusReceiver(kPandaArmNumJoints))
    builder.Connect(status.get_output_port(), receiver.get_input_port())
    measured = builder.AddNamedSystem("measured_state", MeasuredState(plant, world.q0))
    builder.Connect(receiver.GetOutputPort("position_measured"), measured.GetInputPort("position_measured"))
    builder.Connect(receiver.GetOutputPort("velocity_measured"), measured.GetInputPort("velocity_measured"))
    plant_state = measured.GetOutputPort("plant_state")
    torque_link = builder.AddNamedSystem("torque_link", TorqueLink(plant, world.q0, lcm, serializer, link,
                                                                   scenario.time_step))
    builder.Connect(status.get_output_port(), torque_link.GetInputPort("status"))
    builder.Connect(plant_state, torque_link.GetInputPort("plant_state"))
    tcp = builder.AddNamedSystem("tcp", TcpPose(plant))
    builder.Connect(plant_state, tcp.get_input_port())
    builder.ExportOutput(plant_state, "plant_state")
    builder.ExportOutput(tcp.GetOutputPort("tcp_pose"), "tcp_pose")
    builder.ExportOutput(tcp.GetOutputPort("tcp_position"), "tcp_position")
    builder.ExportInput(torque_link.GetInputPort("actuation"), "actuation")
    builder.ExportOutput(torque_link.GetOutputPort("stopped"), "stopped")
    if world.spheres is not None:
        source = builder.AddNamedSystem("obstacle_source", sphere_source(world.spheres))
        builder.ExportOutput(source.get_output_port(), "obstacles")
    if meshcat is not None:
        poses = builder.AddNamedSystem("measured_pose", MultibodyPositionToGeometryPose(plant, input_multibody_state=True))
        builder.Connect(plant_state, poses.get_input_port())
        builder.Connect(poses.get_output_port(), scene_graph.get_source_pose_port(plant.get_source_id()))
        MeshcatVisualizer.AddToBuilder(builder, scene_graph, meshcat,
                                       MeshcatVisualizerParams(role=Role.kIllustration, publish_period=1 / 32))
    diagram = builder.Build()
    diagram.set_name("lcm_station")
    return LcmStation(diagram, plant, scene_graph, scenario, world.skill_map, world.x_start, world.start_demo,
                      world.q0, world.cylinders, world.spheres, None, None, meshcat, lcm=lcm, link=torque_link,
                      world=world)


def link_report(station: LcmStation, context) -> dict:
    """The link's side of a run's result: URL, statuses taken in, when it linked or stopped."""
    state = station.link.link_state(station.link.GetMyContextFromRoot(context))
    return {"hardware": "lcm", "lcm_url": describe_url(station.lcm), "statuses": state.statuses,
            "linked_at": state.linked_at, "stopped_at": state.stopped_at}


def raise_if_stopped(station: LcmStation, context) -> None:
    state = station.link.link_state(station.link.GetMyContextFromRoot(context))
    if state.stopped_at is not None:
        raise NCDSError(f"the LCM link stopped at t={state.stopped_at:.3f} s: no status on "
                        f"{station.scenario.lcm.status_channel} for {station.scenario.lcm.stale_timeout:g} s "
                        "(lcm.stale_timeout); it sent nothing since")


def stop_monitor(station: LcmStation):
    """A Simulator monitor ending the run once the link stopped."""
    def monitor(context):
        state = station.link.link_state(station.link.GetMyContextFromRoot(context))
        return EventStatus.ReachedTermination(station.link, "LCM link stopped") if state.stopped_at is not None \
            else EventStatus.DidNothing()
    return monitor


class MeasuredPlant:
    """The station's plant seen at a measured state: what ``results`` reads as the plant's
    context in a run over LCM, where the plant itself is never simulated."""

    def __init__(self, plant, x):
        self._plant, self._context = plant, plant.CreateDefaultContext()
        plant.SetPositionsAndVelocities(self._context, x)

    def GetMyContextFromRoot(self, _root_context):
        return self._context

    def __getattr__(self, name):
        return getattr(self._plant, name)


def measured_run(run, context):
    """``run`` with its station's plant at the last measured state (``MeasuredPlant``)."""
    station = run.station
    x = station.diagram.GetOutputPort("plant_state").Eval(station.diagram.GetMyContextFromRoot(context))
    return replace(run, station=replace(station, plant=MeasuredPlant(station.plant, x)))


def advance_paced(run, duration: float):
    """Run an LCM station's Diagram paced to the wall clock (its clock is the link's: the
    timeouts count in it) for ``duration`` seconds; returns (context, wall seconds)."""
    run.station.claim()
    simulator = Simulator(run.diagram)
    simulator.set_target_realtime_rate(1.0)
    simulator.set_monitor(stop_monitor(run.station))
    context = simulator.get_mutable_context()
    start = time.perf_counter()
    try:
        simulator.Initialize()
        simulator.AdvanceTo(duration)
    except (RuntimeError, NCDSError) as exc:
        raise NCDSError(f"simulation stopped at t={context.get_time():.3f} s: {exc}") from None
    raise_if_stopped(run.station, context)
    return context, time.perf_counter() - start
