"""The stand-in driver (``ncds-drake sim-driver``): the simulated Panda behind the messages
of drake-franka-driver in torque mode, for tests and for users without a robot.

``build_sim_driver(world, lcm)`` wraps a simulated station (``build_station``, the same plant
the simulated scenarios run) in Drake's LCM systems for the driver's side::

    LcmSubscriberSystem(PANDA_COMMAND) → PandaCommandReceiver(kTorque) → DriverTorque → actuation
    plant_state → PandaStatusSender → LcmPublisherSystem(PANDA_STATUS, every plant step)

``DriverTorque`` does what drake-franka-driver does with a command (its source, torque
mode): a command older than ``expire_sec`` (0.1 s) by the driver's clock is dropped; without
one the arm gets gravity compensation and joint damping (the driver's gains,
``fault.STOP_DAMPING``); with gravity "subtract" the gravity that FCI adds is added back. A command in another mode or of another
size is an error, as the driver's checks are. The fingers are held by the controller's PD.

Its clock is its simulated time, paced to the wall clock when it serves a second process;
the status ``utime`` is that clock in µs, published half a step before each plant step, so a
command answering it can arrive in time for that step. In one process (``memq://``),
``Lockstep`` steps it and an LCM station in turn, one plant step each.
"""

import math
import time
from dataclasses import dataclass

import numpy as np
from drake import lcmt_panda_command, lcmt_panda_status
from pydrake.common.value import AbstractValue
from pydrake.manipulation import PandaCommandReceiver, PandaControlMode, PandaStatusSender, kPandaArmNumJoints
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder, LeafSystem, ValueProducer
from pydrake.systems.lcm import LcmInterfaceSystem, LcmPublisherSystem, LcmSubscriberSystem, _Serializer_
from pydrake.systems.primitives import LogVectorOutput, MatrixGain

from ncds_drake.errors import NCDSError
from ncds_drake.systems.controller import ImpedanceGains
from ncds_drake.systems.fault import STOP_DAMPING
from ncds_drake.systems.stations.lcm_station import NO_STATUS, CheckedSerializer, arm_indices, raise_if_stopped
from ncds_drake.systems.stations.panda import FINGER_JOINTS
from ncds_drake.systems.stations.station import Station
from ncds_drake.systems.torque_command import TorqueCommandSystem

EXPIRE_SEC = 0.1                                          # drake-franka-driver's --expire_sec default


def check_command(message) -> str | None:
    """What drake-franka-driver in torque mode would refuse (None: nothing)."""
    n = kPandaArmNumJoints
    if message.control_mode_expected != PandaControlMode.kTorque:
        return (f"the command expects control mode {message.control_mode_expected}, the driver runs in torque mode "
                f"({PandaControlMode.kTorque})")
    if message.num_joint_position or message.num_joint_velocity or message.num_joint_torque != n:
        return (f"a torque command carries {n} torques and no positions or velocities; this one has "
                f"{message.num_joint_torque}, {message.num_joint_position} and {message.num_joint_velocity}")
    if not np.all(np.isfinite(message.joint_torque)):
        return f"the command's torques hold NaN or inf: {message.joint_torque}"
    return None


def no_command() -> lcmt_panda_command:
    """The command held until the first arrives (utime NO_STATUS): none, so the fallback."""
    command = lcmt_panda_command()
    command.utime = NO_STATUS
    return command


class DriverTorque(LeafSystem):
    """The torques the stand-in applies (module docstring).

    .. pydrake_system::

        name: DriverTorque
        input_ports:
        - command
        - torque
        - plant_state
        output_ports:
        - actuation
        - torque_commanded
        - command_info

    ``command`` is the checked ``lcmt_panda_command`` (C++ value), ``torque`` its torques
    from ``PandaCommandReceiver``, ``plant_state`` the plant's [q; v]. ``actuation`` goes to
    the plant (all actuators), ``torque_commanded`` (7) is what was taken from the wire (0
    without a command), ``command_info`` = [the command's utime (s), its age (s), 1 if it
    was applied] (NaN, NaN, 0 without one).
    """

    def __init__(self, plant, q0, serializer: CheckedSerializer, gravity: str, expire_sec: float = EXPIRE_SEC):
        super().__init__()
        if not (np.isfinite(expire_sec) and expire_sec >= 0):
            raise NCDSError(f"expire_sec must be a finite number >= 0, got {expire_sec}")
        self._plant, self._plant_context = plant, plant.CreateDefaultContext()
        self._serializer, self._gravity, self._expire = serializer, gravity, expire_sec
        self._q_arm, self._v_arm, self._u_arm = arm_indices(plant)
        fingers = [plant.GetJointByName(name) for name in FINGER_JOINTS]
        self._q_fingers = np.array([j.position_start() for j in fingers])
        self._v_fingers = np.array([j.velocity_start() for j in fingers])
        self._q0_fingers = np.asarray(q0, dtype=np.float64)[self._q_fingers]
        self._B = plant.MakeActuationMatrix()
        self._gains = ImpedanceGains()
        self._command = self.DeclareAbstractInputPort("command", serializer.CreateDefaultValue())
        self._torque = self.DeclareVectorInputPort("torque", kPandaArmNumJoints)
        self._x = self.DeclareVectorInputPort("plant_state", plant.num_multibody_states())
        deps = {self.time_ticket(), self.all_input_ports_ticket()}
        self._applied = self.DeclareCacheEntry(
            "applied torques", ValueProducer(allocate=lambda: AbstractValue.Make((np.zeros(0),) * 3),
                                             calc=self._calc_applied), prerequisites_of_calc=deps)
        for k, (name, size) in enumerate([("actuation", plant.num_actuated_dofs()),
                                          ("torque_commanded", kPandaArmNumJoints), ("command_info", 3)]):
            self.DeclareVectorOutputPort(name, size, lambda c, out, k=k: out.SetFromVector(self._applied.Eval(c)[k]),
                                         prerequisites_of_calc={self._applied.ticket()})

    def _calc_applied(self, context, value):
        x = self._x.Eval(context)
        nq = self._plant.num_positions()
        q, v = x[:nq], x[nq:]
        self._plant.SetPositionsAndVelocities(self._plant_context, x)
        tau_g = -self._plant.CalcGravityGeneralizedForces(self._plant_context)    # what gravity compensation adds
        utime = self._serializer.utime(self._command.EvalAbstract(context))
        age = context.get_time() - 1e-6 * utime
        tau = np.zeros(self._plant.num_velocities())
        wire = np.zeros(kPandaArmNumJoints)
        if utime != NO_STATUS and abs(age) <= self._expire:
            wire = np.asarray(self._torque.Eval(context))
            tau[self._v_arm] = wire + (tau_g[self._v_arm] if self._gravity == "subtract" else 0.0)
            info = [1e-6 * utime, age, 1.0]
        else:
            tau[self._v_arm] = tau_g[self._v_arm] - STOP_DAMPING * v[self._v_arm]
            info = [math.nan, math.nan, 0.0]
        tau[self._v_fingers] = TorqueCommandSystem.finger_torque(
            q, v, tau_g, self._q_fingers, self._v_fingers, self._q0_fingers, self._gains.finger_stiffness,
            self._gains.finger_damping)
        value.set_value((self._B.T @ tau, wire, np.array(info)))


@dataclass
class SimDriver:
    """A built stand-in: its Diagram, the simulated world inside, the LCM it serves on, the
    status publisher and the torque system; ``commands``: a log of ``command_info`` at
    every plant step."""

    diagram: object
    world: Station
    lcm: object
    publisher: object
    torque: DriverTorque
    commands: object

    def start(self, context, q=None) -> None:
        """Put the simulated arm at ``q`` (default: the world's start posture), at rest."""
        plant = self.world.plant
        plant.SetPositions(plant.GetMyMutableContextFromRoot(context), self.world.q0 if q is None else q)

    def publish_status(self, context) -> None:
        self.publisher.ForcedPublish(self.publisher.GetMyContextFromRoot(context))


def selection(plant, rows, offset: int) -> np.ndarray:
    """The matrix picking entries ``offset + rows`` of the plant's [q; v]."""
    S = np.zeros((len(rows), plant.num_multibody_states()))
    S[np.arange(len(rows)), offset + np.asarray(rows)] = 1.0
    return S


def build_sim_driver(world: Station, lcm, expire_sec: float = EXPIRE_SEC) -> SimDriver:
    """The stand-in driver around ``world`` (a simulated Station, e.g. ``build_station`` of
    the scenario) on ``lcm``, with the channels and gravity convention of the world's
    scenario (``lcm`` block)."""
    link, dt = world.scenario.lcm, world.scenario.time_step
    plant = world.plant
    builder = DiagramBuilder()
    builder.AddNamedSystem("world", world.diagram)
    builder.AddNamedSystem("lcm", LcmInterfaceSystem(lcm))
    serializer = CheckedSerializer(lcmt_panda_command, link.command_channel, check_command, no_command())
    command = builder.AddNamedSystem("command_subscriber", LcmSubscriberSystem(link.command_channel, serializer, lcm))
    receiver = builder.AddNamedSystem("command_receiver", PandaCommandReceiver(kPandaArmNumJoints,
                                                                               PandaControlMode.kTorque))
    q_arm, v_arm, _ = arm_indices(plant)
    state = world.diagram.GetOutputPort("plant_state")
    q = builder.AddNamedSystem("q_arm", MatrixGain(selection(plant, q_arm, 0)))
    v = builder.AddNamedSystem("v_arm", MatrixGain(selection(plant, v_arm, plant.num_positions())))
    builder.Connect(state, q.get_input_port())
    builder.Connect(state, v.get_input_port())
    builder.Connect(command.get_output_port(), receiver.GetInputPort("lcmt_panda_command"))
    builder.Connect(q.get_output_port(), receiver.GetInputPort("position_measured"))
    torque = builder.AddNamedSystem("driver_torque", DriverTorque(plant, world.q0, serializer, link.gravity,
                                                                  expire_sec))
    builder.Connect(command.get_output_port(), torque.GetInputPort("command"))
    builder.Connect(receiver.GetOutputPort("torque"), torque.GetInputPort("torque"))
    builder.Connect(state, torque.GetInputPort("plant_state"))
    builder.Connect(torque.GetOutputPort("actuation"), world.diagram.GetInputPort("actuation"))
    sender = builder.AddNamedSystem("status_sender", PandaStatusSender(kPandaArmNumJoints))
    builder.Connect(q.get_output_port(), sender.GetInputPort("position_measured"))
    builder.Connect(v.get_output_port(), sender.GetInputPort("velocity_measured"))
    builder.Connect(torque.GetOutputPort("torque_commanded"), sender.GetInputPort("torque_commanded"))
    publisher = builder.AddNamedSystem("status_publisher", LcmPublisherSystem(
        link.status_channel, _Serializer_[lcmt_panda_status](), lcm, publish_period=dt, publish_offset=dt / 2))
    builder.Connect(sender.get_output_port(), publisher.get_input_port())
    commands = LogVectorOutput(torque.GetOutputPort("command_info"), builder, dt)
    diagram = builder.Build()
    diagram.set_name("sim_driver")
    return SimDriver(diagram, world, lcm, publisher, torque, commands)


def steps_of(info: np.ndarray, previous: float = math.nan) -> tuple[np.ndarray, float]:
    """Each plant step of a ``command_info`` log (N, 3) as [a command applied, a fresh one
    (newer than the step before's), its age (s)], float32; and the last applied stamp, to
    carry into the next piece of the log (``previous``: the one before this piece)."""
    applied = info[:, 2] > 0
    stamps = np.where(applied, info[:, 0], math.nan)
    before = np.r_[previous, stamps[:-1]]
    fresh = applied & (stamps != before)
    last = stamps[applied][-1] if applied.any() else previous
    return np.stack([applied, fresh, np.where(applied, info[:, 1], 0.0)], axis=1).astype(np.float32), float(last)


def command_stats(steps: np.ndarray) -> dict:
    """The driver's view of a run from ``steps_of``, over the steps from the first applied
    command to the last (a stand-in idles before and after a run): the share of those steps
    with a command applied and with a fresh one, and the applied commands' age."""
    applied = steps[:, 0] > 0
    on = np.flatnonzero(applied)
    window = steps[on[0]:on[-1] + 1] if on.size else steps[:0]
    ages = window[window[:, 0] > 0, 2].astype(np.float64)
    n = len(window)
    return {"steps": int(len(steps)), "commanded_steps": int(n),
            "applied_share": float(window[:, 0].mean()) if n else 0.0,
            "fresh_share": float(window[:, 1].mean()) if n else 0.0,
            "command_age_mean_ms": 1e3 * float(ages.mean()) if ages.size else None,
            "command_age_p99_ms": 1e3 * float(np.percentile(ages, 99)) if ages.size else None}


class Lockstep:
    """The stand-in's and an LCM station's Simulators stepped in turn on one in-process LCM
    (``memq://``), a quarter step apart: the driver publishes the status of plant step k half
    a step before it, the station answers it at k, the driver applies that answer at k. So
    the loop has the timing of the all-in-one simulation."""

    def __init__(self, station_diagram, driver: SimDriver, q_start=None):
        self.driver, self.dt = driver, driver.world.scenario.time_step
        self.driver_simulator, self.station_simulator = Simulator(driver.diagram), Simulator(station_diagram)
        driver.start(self.driver_simulator.get_mutable_context(), q_start)
        # The status of step 0 reaches the station before it starts, its answer the driver
        # before the driver starts: both subscribers take in what arrived when initialized.
        driver.publish_status(self.driver_simulator.get_context())
        driver.lcm.HandleSubscriptions(0)
        self.station_simulator.Initialize()
        driver.lcm.HandleSubscriptions(0)
        self.driver_simulator.Initialize()
        self.steps = 0

    def advance_to(self, t: float) -> None:
        for k in range(self.steps + 1, int(round(t / self.dt)) + 1):
            self.driver_simulator.AdvanceTo((k - 0.25) * self.dt)
            self.station_simulator.AdvanceTo((k + 0.25) * self.dt)
            self.steps = k

    def command_stats(self) -> dict:
        return command_stats(steps_of(self.driver.commands.FindLog(self.driver_simulator.get_context()).data().T)[0])


def advance_lockstep(run, duration: float):
    """Simulate an LCM run against the in-process stand-in (``memq://``) for ``duration``
    seconds; returns (the station's context, wall seconds). The stand-in's command log is
    kept in ``run.station.lockstep``."""
    station = run.station
    station.claim()
    start = time.perf_counter()
    try:
        station.lockstep = Lockstep(run.diagram, build_sim_driver(station.world, station.lcm))
        station.lockstep.advance_to(duration)
    except (RuntimeError, NCDSError) as exc:
        t = station.lockstep.station_simulator.get_context().get_time() if station.lockstep else 0.0
        raise NCDSError(f"simulation stopped at t={t:.3f} s: {exc}") from None
    context = station.lockstep.station_simulator.get_context()
    raise_if_stopped(station, context)
    return context, time.perf_counter() - start


def serve(driver: SimDriver, duration: float | None = None, chunk: float = 1.0, on_ready=None) -> dict:
    """Run the stand-in paced to the wall clock for ``duration`` simulated seconds (None:
    until interrupted); returns ``command_stats`` of the whole run. The command log is read
    into 12 bytes a step and cleared every ``chunk`` seconds."""
    simulator = Simulator(driver.diagram)
    simulator.set_target_realtime_rate(1.0)
    context = simulator.get_mutable_context()
    driver.start(context)
    simulator.Initialize()
    if on_ready is not None:
        on_ready()
    parts, t, last = [], 0.0, math.nan

    def drain():
        nonlocal last
        log = driver.commands.FindMutableLog(context)
        steps, last = steps_of(log.data().T, last)
        parts.append(steps)
        log.Clear()
    try:
        while duration is None or t < duration:
            t = t + chunk if duration is None else min(t + chunk, duration)
            simulator.AdvanceTo(t)
            drain()
    except KeyboardInterrupt:
        drain()
    except RuntimeError as exc:
        raise NCDSError(f"the stand-in stopped at t={context.get_time():.3f} s: {exc}") from None
    steps = np.concatenate(parts) if parts else np.zeros((0, 3), dtype=np.float32)
    return {"seconds": float(context.get_time()), **command_stats(steps)}

