"""The safe stop (ncds_drake.systems.fault): every input port of every guarding system, fed
NaN (and, where a port has a bound, a value beyond it), raises a clear error with
``on_fault="raise"`` and sends the safe value with ``fault`` = 1 with ``"stop"``; in a
closed loop on the Panda a fault stops the arm with finite, bounded torques."""

from pathlib import Path

import numpy as np
import pytest
from pydrake.math import RigidTransform
from pydrake.multibody.plant import MultibodyPlant
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import BasicVector, DiagramBuilder, LeafSystem
from pydrake.systems.primitives import VectorLogSink

from ncds_drake.errors import NCDSError
from ncds_drake.skills import load_skill
from ncds_drake.systems.controller import CARTESIAN_SPEED_LIMIT, CartesianImpedanceController
from ncds_drake.systems.end_effector import EndEffectorCommand, EndEffectorState
from ncds_drake.systems.fault import STOP_RATE
from ncds_drake.systems.joint_control import JointVelocityController
from ncds_drake.systems.modulation_system import ModulationSystem
from ncds_drake.systems.phase_switch import PhaseSwitch
from ncds_drake.systems.safety_system import RiemannianModulationSystem
from ncds_drake.systems.skill_system import skill_system
from ncds_drake.systems.stations.panda import HOME_Q, TCP_FRAME, add_panda
from ncds_drake.systems.stations.scenario import load_scenario
from ncds_drake.systems.stations.station import R_DRAWING, build_station

SKILLS = Path(__file__).resolve().parent.parent / "models" / "skills"
DT = 1e-3


@pytest.fixture(scope="module")
def plant():
    plant = MultibodyPlant(DT)
    add_panda(plant)
    plant.Finalize()
    return plant


def panda_state(plant):
    context = plant.CreateDefaultContext()
    plant.SetPositions(context, np.r_[HOME_Q, 0.02, 0.02][:plant.num_positions()])
    x = plant.GetPositionsAndVelocities(context).copy()
    x[plant.num_positions():] = np.linspace(-0.3, 0.3, plant.num_velocities())
    return x


def good_value(port, values):
    return values[port.get_name()]


def bad_values(port, value):
    """NaN in the first entry, and inf (a RigidTransform's translation for an abstract port)."""
    if isinstance(value, RigidTransform):
        return [RigidTransform(value.rotation(), [np.nan, 0.0, 0.0]), RigidTransform(value.rotation(), [np.inf, 0, 0])]
    nan, inf = np.array(value, dtype=float), np.array(value, dtype=float)
    nan[0], inf[-1] = np.nan, -np.inf
    return [nan, inf]


def fix(system, context, values, bad_port=None, bad=None):
    for i in range(system.num_input_ports()):
        port = system.get_input_port(i)
        value = bad if port.get_name() == bad_port else values[port.get_name()]
        port.FixValue(context, value)


# ---------------------------------------------------------------- skill systems (latched)

def skill_cases(pose_modulated, shape_conditional):
    angle, pose = load_skill(SKILLS / "angle.skill"), load_skill(SKILLS / "pose.skill")
    x_pose = pose.dataset.positions[0][5]
    x_mod = pose_modulated.field.skill.dataset.positions[0][5]
    return {
        "plain": (skill_system(angle, on_fault="stop"), skill_system(angle), {"state": np.array([-10.0, 20.0])}),
        "latent": (skill_system(pose, on_fault="stop"), skill_system(pose), {"state": x_pose}),
        "modulated": (skill_system(pose_modulated, on_fault="stop"), skill_system(pose_modulated),
                      {"state": x_mod, "obstacles": np.asarray(pose_modulated.field.obstacles[0].center, float),
                       "obstacle_velocities": np.array([0.05, 0.0, -0.02])}),
        "conditional": (skill_system(shape_conditional, on_fault="stop"), skill_system(shape_conditional),
                        {"state": np.array([-10.0, 20.0]), "condition": np.array([1.0])}),
    }


def test_every_skill_system_port_raises_or_latches_a_zero_velocity(pose_modulated, shape_conditional):
    for kind, (stopping, raising, values) in skill_cases(pose_modulated, shape_conditional).items():
        for i in range(stopping.num_input_ports()):
            name = stopping.get_input_port(i).get_name()
            for bad in bad_values(stopping.get_input_port(i), values[name]):
                simulator = Simulator(raising)
                fix(raising, simulator.get_mutable_context(), values, name, bad)
                with pytest.raises(RuntimeError, match=rf"{type(raising).__name__} at t=0.000 s: input port '{name}' "
                                                       "holds NaN or inf"):
                    simulator.Initialize()

                simulator = Simulator(stopping)
                context = simulator.get_mutable_context()
                fix(stopping, context, values)
                simulator.Initialize()
                assert np.any(stopping.GetOutputPort("velocity").Eval(context) != 0), kind
                assert stopping.GetOutputPort("fault").Eval(context)[0] == 0.0
                fix(stopping, context, values, name, bad)
                simulator.AdvanceTo(0.05)
                assert stopping.GetOutputPort("fault").Eval(context)[0] == 1.0, (kind, name)
                np.testing.assert_array_equal(stopping.GetOutputPort("velocity").Eval(context), 0.0)
                fix(stopping, context, values)          # the input recovers; the stop holds
                simulator.AdvanceTo(0.1)
                assert stopping.GetOutputPort("fault").Eval(context)[0] == 1.0
                np.testing.assert_array_equal(stopping.GetOutputPort("velocity").Eval(context), 0.0)


def test_on_fault_takes_raise_or_stop_only(plant):
    with pytest.raises(NCDSError, match="on_fault must be one of raise, stop, got 'ignore'"):
        skill_system(load_skill(SKILLS / "angle.skill"), on_fault="ignore")
    with pytest.raises(NCDSError, match="on_fault must be one of"):
        JointVelocityController(plant, on_fault="clip")


# ------------------------------------------------------ stateless guards (flag per evaluation)

def stateless_cases(pose_modulated):
    z = np.array([0.1, -0.2])
    centre = np.asarray(pose_modulated.field.obstacles[0].center, float)
    from ncds_drake.safety.modulation import Cylinder
    cylinder = [Cylinder(center=(5.0, 5.0), radius=1.0, margin=0.5)]
    return [
        (lambda mode: ModulationSystem(cylinder, 2, on_fault=mode), "velocity",
         {"state": np.array([-10.0, 20.0]), "velocity": np.array([1.0, -2.0]), "obstacles": cylinder,
          "obstacle_velocities": np.array([0.1, 0.0])}),
        (lambda mode: RiemannianModulationSystem(pose_modulated.field, on_fault=mode), "modulated_velocity",
         {"latent_state": z, "latent_velocity": -z, "obstacles": centre}),
        (lambda mode: PhaseSwitch(6, 0.01, on_fault=mode), "velocity",
         {"state": np.ones(6), "grasp_velocity": np.full(6, 0.5), "grasp_equilibrium": np.zeros(6),
          "drop_velocity": np.full(6, -0.5)}),
    ]


def test_every_modulation_and_switch_port_raises_or_sends_zero(pose_modulated):
    for make, out, values in stateless_cases(pose_modulated):
        stopping, raising = make("stop"), make("raise")
        for i in range(stopping.num_input_ports()):
            port = stopping.get_input_port(i)
            if port.get_name() == "obstacles" and isinstance(values["obstacles"], list):
                continue                              # a list of shapes, checked when built
            for bad in bad_values(port, values[port.get_name()]):
                context = raising.CreateDefaultContext()
                fix(raising, context, values, port.get_name(), bad)
                with pytest.raises(RuntimeError, match=rf"input port '{port.get_name()}' holds NaN or inf"):
                    raising.GetOutputPort(out).Eval(context)
                context = stopping.CreateDefaultContext()
                fix(stopping, context, values)
                assert np.any(stopping.GetOutputPort(out).Eval(context) != 0)
                assert stopping.GetOutputPort("fault").Eval(context)[0] == 0.0
                fix(stopping, context, values, port.get_name(), bad)
                np.testing.assert_array_equal(stopping.GetOutputPort(out).Eval(context), 0.0)
                assert stopping.GetOutputPort("fault").Eval(context)[0] == 1.0, (type(stopping).__name__, port)


# ------------------------------------------------------------------ controllers (safe torques)

def controller_cases(plant):
    x = panda_state(plant)
    context = plant.CreateDefaultContext()
    plant.SetPositionsAndVelocities(context, x)
    X_WE = plant.CalcRelativeTransform(context, plant.world_frame(), plant.GetFrameByName(TCP_FRAME))
    twist = np.array([0.1, 0.0, -0.1, 0.05, 0.02, 0.0])
    return [
        (lambda mode: CartesianImpedanceController(plant, on_fault=mode),
         {"plant_state": x, "desired_pose": X_WE, "desired_velocity": twist}, CARTESIAN_SPEED_LIMIT),
        (lambda mode: JointVelocityController(plant, on_fault=mode),
         {"plant_state": x, "desired_velocity": np.full(7, 0.2)}, plant.GetVelocityUpperLimits()[:7]),
    ]


def assert_braking(plant, x, u, limit):
    """u (actuator order) brakes the arm: within the effort limits, and the arm's acceleration
    its rows ask for, M_arm⁻¹(τ − C q̇ + τ_g)_arm (the fingers' held), is −c q̇ with one
    0 < c ≤ STOP_RATE for all 7 joints (each joint slows, none is driven by another),
    c = STOP_RATE where the limits allow it; the fingers get τ_g − d q̇. Returns c."""
    assert np.all(np.isfinite(u)) and np.all(np.abs(u) <= limit)
    context = plant.CreateDefaultContext()
    plant.SetPositionsAndVelocities(context, x)
    tau_g = -plant.CalcGravityGeneralizedForces(context)
    tau = plant.MakeActuationMatrix() @ u
    v = x[plant.num_positions():]
    vdot = np.linalg.solve(plant.CalcMassMatrix(context)[:7, :7], (tau - plant.CalcBiasTerm(context) - tau_g)[:7])
    c = -float(vdot[:7] @ v[:7]) / float(v[:7] @ v[:7])
    np.testing.assert_allclose(vdot[:7], -c * v[:7], atol=1e-9 * max(1.0, np.abs(vdot[:7]).max()))
    assert 0.0 < c <= STOP_RATE * (1 + 1e-9)
    np.testing.assert_allclose(tau[7:], tau_g[7:] - 5.0 * v[7:], rtol=1e-12, atol=1e-12)
    return c


def test_the_safe_stop_brakes_every_joint_within_the_effort_limits(plant):
    """At a moderate speed the stop brakes at the full rate; at the joints' velocity limits,
    where that would need more than the effort limits, at a lower common rate (α < 1), never
    by clipping one actuator (which would let the others drive it)."""
    controller = JointVelocityController(plant, on_fault="stop")
    limit = np.array([plant.get_joint_actuator(i).effort_limit() for i in plant.GetJointActuatorIndices()])
    x = panda_state(plant)
    fast = x.copy()
    fast[plant.num_positions():plant.num_positions() + 7] = plant.GetVelocityUpperLimits()[:7] * np.r_[1, -1, 1, -1, 1, -1, 1]
    rates = []
    for state in (x, fast):
        context = controller.CreateDefaultContext()
        fix(controller, context, {"plant_state": state, "desired_velocity": np.full(7, np.nan)})
        assert controller.GetOutputPort("fault").Eval(context)[0] == 1.0
        rates.append(assert_braking(plant, state, controller.GetOutputPort("torque").Eval(context), limit))
    assert rates[0] == pytest.approx(STOP_RATE, rel=1e-9) and rates[1] < 0.99 * STOP_RATE


def test_every_controller_port_raises_or_brakes_the_arm(plant):
    limit = np.array([plant.get_joint_actuator(i).effort_limit() for i in plant.GetJointActuatorIndices()])
    for make, values, bound in controller_cases(plant):
        stopping, raising = make("stop"), make("raise")
        over = bound * 2.02                    # beyond FAULT_FACTOR (2) × the limits
        for i in range(stopping.num_input_ports()):
            port = stopping.get_input_port(i)
            bads = bad_values(port, values[port.get_name()])
            if port.get_name() == "desired_velocity":
                bads.append(np.where(np.arange(len(over)) == 1, over, 0.0))   # one component beyond its bound
            for bad in bads:
                context = raising.CreateDefaultContext()
                fix(raising, context, values, port.get_name(), bad)
                with pytest.raises(RuntimeError, match=rf"{type(raising).__name__} at t=0.000 s: input port "
                                                       rf"'{port.get_name()}' (holds NaN or inf|is beyond its bound)"):
                    raising.GetOutputPort("torque").Eval(context)
                context = stopping.CreateDefaultContext()
                fix(stopping, context, values)
                assert stopping.GetOutputPort("fault").Eval(context)[0] == 0.0
                fix(stopping, context, values, port.get_name(), bad)
                tau = stopping.GetOutputPort("torque").Eval(context)
                assert stopping.GetOutputPort("fault").Eval(context)[0] == 1.0
                assert np.all(np.isfinite(tau)) and np.all(np.abs(tau) <= limit)
                if port.get_name() == "plant_state":
                    np.testing.assert_array_equal(tau, 0.0)      # no state to compensate gravity with
                else:
                    assert_braking(plant, values["plant_state"], tau, limit)


# ------------------------------------------------------------------------- the closed loop

class NaNAfter(LeafSystem):
    """Passes a vector through until ``t_bad``, NaN after it (a sensor that fails)."""

    def __init__(self, size: int, t_bad: float):
        super().__init__()
        self._t_bad = t_bad
        self._in = self.DeclareVectorInputPort("in", size)
        self.DeclareVectorOutputPort("out", size, self._calc)

    def _calc(self, context, output: BasicVector):
        value = self._in.Eval(context)
        output.SetFromVector(value if context.get_time() < self._t_bad else np.full(len(value), np.nan))


@pytest.mark.parametrize("mode", ["stop", "raise"])
def test_a_failing_sensor_stops_the_drawing_arm(mode):
    """draw_lasa with angle.skill, its measured TCP state NaN from t = 0.3 s: with "stop" the
    skill latches a zero velocity, the controller sees a finite zero command and the arm comes
    to rest on finite, bounded torques; with "raise" the simulation ends at the fault."""
    skill = load_skill(SKILLS / "angle.skill")
    builder = DiagramBuilder()
    station = build_station(load_scenario("draw_lasa"), skill)
    builder.AddSystem(station.diagram)
    st = station.diagram
    state = builder.AddSystem(EndEffectorState(station.skill_map))
    sensor = builder.AddSystem(NaNAfter(2, 0.3))
    field = builder.AddSystem(skill_system(skill, 200.0, on_fault=mode))
    cmd = builder.AddSystem(EndEffectorCommand(station.skill_map, R_DRAWING))
    from ncds_drake.systems.stations.chain import DRAWING_GAINS
    ctrl = builder.AddSystem(CartesianImpedanceController(station.plant, TCP_FRAME, DRAWING_GAINS,
                                                          q_nominal=station.q0, on_fault=mode))
    builder.Connect(st.GetOutputPort("tcp_pose"), state.get_input_port())
    builder.Connect(state.GetOutputPort("state"), sensor.get_input_port())
    builder.Connect(sensor.get_output_port(), field.GetInputPort("state"))
    builder.Connect(field.GetOutputPort("velocity"), cmd.GetInputPort("velocity"))
    builder.Connect(cmd.GetOutputPort("desired_velocity"), ctrl.GetInputPort("desired_velocity"))
    builder.Connect(cmd.GetOutputPort("desired_pose"), ctrl.GetInputPort("desired_pose"))
    builder.Connect(st.GetOutputPort("plant_state"), ctrl.GetInputPort("plant_state"))
    builder.Connect(ctrl.GetOutputPort("torque"), st.GetInputPort("actuation"))
    logs = {}
    for name, port in (("torque", ctrl.GetOutputPort("torque")), ("fault", field.GetOutputPort("fault")),
                       ("state", st.GetOutputPort("plant_state"))):
        logs[name] = builder.AddSystem(VectorLogSink(port.size(), 0.005))
        builder.Connect(port, logs[name].get_input_port())
    diagram = builder.Build()
    simulator = Simulator(diagram)
    plant_context = station.plant.GetMyMutableContextFromRoot(simulator.get_mutable_context())
    station.plant.SetPositions(plant_context, station.q0)
    if mode == "raise":
        with pytest.raises(RuntimeError, match=r"VelocityFieldSystem at t=0.30\d s: input port 'state' holds NaN"):
            simulator.AdvanceTo(1.5)
        return
    simulator.AdvanceTo(1.5)
    context = simulator.get_context()
    log = {name: sink.GetLog(sink.GetMyContextFromRoot(context)) for name, sink in logs.items()}
    t = log["fault"].sample_times()
    limit = np.array([station.plant.get_joint_actuator(i).effort_limit()
                      for i in station.plant.GetJointActuatorIndices()])
    torque = log["torque"].data()
    assert np.all(np.isfinite(torque)) and np.all(np.abs(torque) <= limit[:, None] + 1e-9)
    fault = log["fault"].data()[0]
    assert np.all(fault[t < 0.295] == 0) and np.all(fault[t > 0.31] == 1)
    nq = station.plant.num_positions()
    v = log["state"].data()[nq:nq + 7]
    assert np.all(np.isfinite(log["state"].data()))
    assert np.abs(v[:, t < 0.3]).max() > 0.05                 # it was drawing
    assert np.abs(v[:, -1]).max() < 0.01                       # and it stopped


def test_the_scenario_picks_the_mode_and_a_clean_run_reports_no_fault():
    import dataclasses

    from ncds_drake.systems.stations.simulate import simulate
    scenario = load_scenario("draw_lasa")
    assert scenario.fault_mode == "raise"
    assert dataclasses.replace(scenario, hardware="lcm").fault_mode == "stop"
    with pytest.raises(NCDSError, match="on_fault must be 'auto', 'raise' or 'stop', got 'warn'"):
        dataclasses.replace(scenario, on_fault="warn")
    r = simulate(dataclasses.replace(scenario, on_fault="stop"), load_skill(SKILLS / "angle.skill"), 0.5)
    assert r["faults"] == {}
    assert "faults" not in simulate(scenario, load_skill(SKILLS / "angle.skill"), 0.2)


def test_a_desired_velocity_above_the_limits_is_scaled_to_them(plant):
    """Between the limits and twice them, the controller follows the same direction at the
    limits (``limited`` = 1, no fault): the torque is the law's at the scaled velocity."""
    for make, values, bound in controller_cases(plant):
        controller = make("stop")
        context = controller.CreateDefaultContext()
        fix(controller, context, values)
        assert controller.GetOutputPort("limited").Eval(context)[0] == 0.0
        fast = np.zeros(len(bound))
        fast[2], fast[-1] = 1.5 * bound[2], -0.9 * bound[-1]       # 1.5× on one entry
        controller.GetInputPort("desired_velocity").FixValue(context, fast)
        tau = controller.GetOutputPort("torque").Eval(context)
        assert controller.GetOutputPort("limited").Eval(context)[0] == 1.0
        assert controller.GetOutputPort("fault").Eval(context)[0] == 0.0
        x = values["plant_state"]
        ratio = float((np.abs(fast) / controller._scaled_limit).max())      # to the share of the limits
        law, *_ = controller._tau(context, x, fast / ratio)
        limit = np.array([plant.get_joint_actuator(i).effort_limit() for i in plant.GetJointActuatorIndices()])
        np.testing.assert_allclose(tau, np.clip(plant.MakeActuationMatrix().T @ law, -limit, limit), rtol=1e-12)


def test_a_twist_the_joints_cannot_follow_is_scaled_to_their_share(plant):
    """A twist within Franka's Cartesian limits whose least-norm joint velocity needs more than
    JOINT_SPEED_SHARE of a joint's limit is scaled down to that share (``limited`` = 1), and
    the torque is the law's at the scaled twist; a slow twist is left alone."""
    from pydrake.multibody.tree import JacobianWrtVariable

    from ncds_drake.systems.torque_command import JOINT_SPEED_SHARE
    controller = CartesianImpedanceController(plant)
    context = controller.CreateDefaultContext()
    x = np.zeros(plant.num_positions() + plant.num_velocities())
    x[:plant.num_positions()] = plant.GetPositions(plant.CreateDefaultContext())
    x[:7] = HOME_Q[:7]
    controller.GetInputPort("plant_state").FixValue(context, x)
    controller.GetInputPort("desired_pose").FixValue(context, RigidTransform())
    sub = plant.CreateDefaultContext()
    plant.SetPositionsAndVelocities(sub, x)
    J = plant.CalcJacobianSpatialVelocity(sub, JacobianWrtVariable.kV, plant.GetFrameByName(TCP_FRAME),
                                          np.zeros(3), plant.world_frame(), plant.world_frame())[:, :7]
    limit = plant.GetVelocityUpperLimits()[:7]
    effort = np.array([plant.get_joint_actuator(i).effort_limit() for i in plant.GetJointActuatorIndices()])
    for twist, scaled in ((np.r_[2.4, 0.0, 0.0, 0.0, 0.0, 1.6], True), (np.r_[0.0, 0.0, 0.1, 0.05, 0.0, 0.0], False)):
        assert np.all(np.abs(twist) <= CARTESIAN_SPEED_LIMIT)
        controller.GetInputPort("desired_velocity").FixValue(context, twist)
        ratio = controller.joint_speed_ratio(J, twist) / JOINT_SPEED_SHARE
        assert (ratio > 1.0) == scaled
        assert controller.GetOutputPort("limited").Eval(context)[0] == float(scaled)
        assert controller.GetOutputPort("fault").Eval(context)[0] == 0.0
        law, *_ = controller._tau(context, x, twist / max(ratio, 1.0))      # at the share: not scaled again
        np.testing.assert_allclose(controller.GetOutputPort("torque").Eval(context),
                                   np.clip(plant.MakeActuationMatrix().T @ law, -effort, effort), rtol=1e-12)
        if scaled:                   # the undamped least-norm velocity of the scaled twist: at the share
            q_dot = np.linalg.lstsq(J, twist / ratio, rcond=None)[0]
            assert np.abs(q_dot / limit).max() == pytest.approx(JOINT_SPEED_SHARE, rel=5e-3)   # δ: 0.2 %
