"""The faster control chain computes what it computed before (benchmarks/bench_profile.py).

The reference law below is the Cartesian impedance controller as it was written before the
speed-up (two eigendecompositions, the null-space projector as a matrix), kept here so the
controller can be checked against it on random states.
"""

import dataclasses
from types import SimpleNamespace

import numpy as np
import pytest
from pydrake.math import RigidTransform, RollPitchYaw, RotationMatrix
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import DiscreteContactApproximation, MultibodyPlant
from pydrake.multibody.tree import JacobianWrtVariable

import ncds_drake.systems.controller as controller_module
from ncds_drake.latent.lie import so3_exp, so3_left_jacobian
from ncds_drake.systems.controller import CartesianImpedanceController, ImpedanceGains
from ncds_drake.systems.pose import R_HOME, PoseCommand, PoseMap, PoseState, left_jacobian_times
from ncds_drake.systems.stations.chain import DRAWING_GAINS, POSE_GAINS
from ncds_drake.systems.stations.panda import ARM_JOINTS, FINGER_JOINTS, HOME_Q, add_panda, add_table
from ncds_drake.systems.torque_command import JOINT_SPEED_SHARE, selected_rows

GAINS = {"default": ImpedanceGains(), "drawing": DRAWING_GAINS, "pose": POSE_GAINS}


def reference_tau(plant, x, X_WE_des, V_WE_des, gains: ImpedanceGains, q_nominal=HOME_Q, frame="panda_tcp"):
    """τ of the impedance law, computed as the controller computed it before the speed-up."""
    ctx = plant.CreateDefaultContext()
    E = plant.GetFrameByName(frame)
    arm = [plant.GetJointByName(name) for name in ARM_JOINTS]
    fingers = [plant.GetJointByName(name) for name in FINGER_JOINTS]
    arm_q, arm_v = np.array([j.position_start() for j in arm]), np.array([j.velocity_start() for j in arm])
    finger_q, finger_v = [j.position_start() for j in fingers], [j.velocity_start() for j in fingers]
    plant.SetPositionsAndVelocities(ctx, x)
    q, v = x[:plant.num_positions()], x[plant.num_positions():]
    world = plant.world_frame()
    X_WE = plant.CalcRelativeTransform(ctx, world, E)
    J = plant.CalcJacobianSpatialVelocity(ctx, JacobianWrtVariable.kV, E, np.zeros(3), world, world)[:, arm_v]
    M = plant.CalcMassMatrix(ctx)[np.ix_(arm_v, arm_v)]
    tau_g = -plant.CalcGravityGeneralizedForces(ctx)
    angle_axis = X_WE_des.rotation().multiply(X_WE.rotation().inverse()).ToAngleAxis()
    e = np.concatenate([angle_axis.angle() * angle_axis.axis(), X_WE_des.translation() - X_WE.translation()])
    v_arm = v[arm_v]
    Minv_JT = np.linalg.solve(M, J.T)
    eigenvalues, Q = np.linalg.eigh(0.5 * (J @ Minv_JT + (J @ Minv_JT).T))
    eigenvalues = np.maximum(eigenvalues, 1e-9 * max(eigenvalues.max(), 1e-12))
    Lambda = (Q / eigenvalues) @ Q.T
    Lambda_half = (Q / np.sqrt(eigenvalues)) @ Q.T
    Lambda_inv_half = (Q * np.sqrt(eigenvalues)) @ Q.T
    A = Lambda_inv_half @ np.diag(gains.damping_design_stiffness) @ Lambda_inv_half
    w, P = np.linalg.eigh(0.5 * (A + A.T))
    K_tilde_half = (P * np.sqrt(np.clip(w, 0.0, None))) @ P.T
    D = 2.0 * gains.damping_ratio * Lambda_half @ K_tilde_half @ Lambda_half
    F = np.diag(gains.task_stiffness) @ e + D @ (V_WE_des - J @ v_arm)
    tau0 = gains.null_stiffness * (np.asarray(q_nominal)[:7] - q[arm_q]) - gains.null_damping * v_arm
    N_T = np.eye(7) - J.T @ (Minv_JT @ Lambda).T
    tau = np.zeros(plant.num_velocities())
    tau[arm_v] = J.T @ F + N_T @ tau0 + tau_g[arm_v]
    tau[finger_v] = gains.finger_stiffness * (np.asarray(q_nominal)[7:] - q[finger_q]) \
        - gains.finger_damping * v[finger_v] + tau_g[finger_v]
    return tau


@pytest.fixture(scope="module")
def plant(panda_plant):
    return panda_plant


def torque(controller, x, X_WE_des, V_WE_des):
    context = controller.CreateDefaultContext()
    controller.GetInputPort("plant_state").FixValue(context, x)
    controller.GetInputPort("desired_pose").FixValue(context, X_WE_des)
    controller.GetInputPort("desired_velocity").FixValue(context, V_WE_des)
    return controller._tau(context, x, V_WE_des)[0], controller.GetOutputPort("torque").Eval(context), \
        controller.GetOutputPort("saturated").Eval(context)[0]


def joint_scaled(controller, plant, x, V_WE_des):
    """The twist the controller follows: scaled down where the joints would need more than
    JOINT_SPEED_SHARE of their velocity limits (tests/test_fault.py checks that scaling)."""
    context = plant.CreateDefaultContext()
    plant.SetPositionsAndVelocities(context, x)
    J = plant.CalcJacobianSpatialVelocity(context, JacobianWrtVariable.kV, plant.GetFrameByName("panda_tcp"),
                                          np.zeros(3), plant.world_frame(), plant.world_frame())[:, :7]
    return V_WE_des / max(1.0, controller.joint_speed_ratio(J, V_WE_des) / JOINT_SPEED_SHARE)


def random_targets(rng):
    return RigidTransform(RollPitchYaw(rng.normal(0, 1, 3)), rng.normal([0.4, 0, 0.4], 0.2)), rng.normal(0, 0.3, 6)


def controller_of(plant, native: bool, **kwargs) -> CartesianImpedanceController:
    """A controller whose law runs in numpy (native=False) or in the native library (True)."""
    controller = CartesianImpedanceController(plant, native=native, **kwargs)
    assert controller.native == native
    return controller


@pytest.mark.parametrize("native", [False, True], ids=["numpy", "native"])
@pytest.mark.parametrize("name", list(GAINS))
def test_controller_equals_the_reference_law_on_random_states(plant, name, native):
    """Anywhere in the joint limits, at any speed: equal to rounding (the reference law's own
    change under a 1e-15 relative change of the state is of the same size)."""
    gains, rng = GAINS[name], np.random.default_rng(7)
    controller = controller_of(plant, native, gains=gains)
    lo, hi = plant.GetPositionLowerLimits(), plant.GetPositionUpperLimits()
    limits = controller._effort_limit
    for _ in range(60):
        x = np.concatenate([rng.uniform(lo, hi), rng.normal(0, 1, 9)])
        X_des, V_des = random_targets(rng)
        tau, u, saturated = torque(controller, x, X_des, V_des)
        expected = reference_tau(plant, x, X_des, joint_scaled(controller, plant, x, V_des), gains)
        assert np.max(np.abs(tau - expected)) <= 1e-10 * max(1.0, np.max(np.abs(expected)))
        clipped = np.clip(expected, -limits, limits)
        np.testing.assert_allclose(u, clipped, rtol=0, atol=1e-10 * max(1.0, np.max(np.abs(expected))))
        assert saturated == float(np.any(np.abs(expected) > limits))


@pytest.mark.parametrize("native", [False, True], ids=["numpy", "native"])
@pytest.mark.parametrize("name", list(GAINS))
def test_controller_equals_the_reference_law_where_the_scenarios_run(plant, name, native):
    """Near the postures the scenarios hold, at their speeds: within 1e-10 N·m."""
    gains, rng = GAINS[name], np.random.default_rng(3)
    controller = controller_of(plant, native, gains=gains)
    for _ in range(40):
        x = np.concatenate([HOME_Q + np.r_[rng.uniform(-0.4, 0.4, 7), 0.0, 0.0], np.r_[rng.normal(0, 0.2, 7), 0, 0]])
        X_des, V_des = random_targets(rng)
        tau, _, _ = torque(controller, x, X_des, V_des)
        np.testing.assert_allclose(tau, reference_tau(plant, x, X_des, joint_scaled(controller, plant, x, V_des), gains),
                                   rtol=0, atol=1e-10)


def outputs(controller, x, X_WE_des, V_WE_des) -> dict:
    context = controller.CreateDefaultContext()
    controller.GetInputPort("plant_state").FixValue(context, x)
    controller.GetInputPort("desired_pose").FixValue(context, X_WE_des)
    controller.GetInputPort("desired_velocity").FixValue(context, V_WE_des)
    return {name: controller.GetOutputPort(name).Eval(context).copy()
            for name in ("torque", "saturated", "limited", "fault")}


@pytest.mark.parametrize("joint_share", [JOINT_SPEED_SHARE, 50.0], ids=["default", "cartesian-only"])
def test_the_native_call_checks_and_limits_as_the_python_path_does(plant, monkeypatch, joint_share):
    """The native law checks the inputs and holds the twist to the Cartesian limits in its own
    call (no Python checks on a good step): every output equals the numpy controller's, within
    the limits, between them and twice them, beyond them and on NaN (the safe stop). At the
    Panda's speeds the joints' share binds whenever the Cartesian limit does (and a twist's
    scale then drops out), so a second run lifts the share to see the Cartesian limit alone."""
    monkeypatch.setattr(controller_module, "JOINT_SPEED_SHARE", joint_share)
    rng = np.random.default_rng(11)
    native = controller_of(plant, True, on_fault="stop")
    numpy_law = controller_of(plant, False, on_fault="stop")
    lo, hi = plant.GetPositionLowerLimits(), plant.GetPositionUpperLimits()
    limit = controller_module.CARTESIAN_SPEED_LIMIT
    for trial in range(40):
        x = np.concatenate([rng.uniform(lo, hi), rng.normal(0, 0.5, 9)])
        X_des, V_des = random_targets(rng)
        share = (0.5, 1.5, 2.5, 1.0)[trial % 4]          # of the largest component's limit; 2.5 is a fault
        V_des = V_des / np.abs(V_des / limit).max() * share
        bad_state = trial % 10 == 9
        if bad_state:
            x[trial % 18] = np.nan
        a, b = outputs(native, x, X_des, V_des), outputs(numpy_law, x, X_des, V_des)
        for name in ("saturated", "limited", "fault"):
            assert a[name][0] == b[name][0], (trial, name)
        np.testing.assert_allclose(a["torque"], b["torque"], rtol=0, atol=1e-9 * max(1.0, np.abs(b["torque"]).max()))
        assert a["fault"][0] == float(bad_state or share > 2.0)
        if share == 1.5 and not bad_state:
            assert a["limited"][0] == 1.0
    good = np.concatenate([HOME_Q, np.zeros(9)])
    one_call = controller_of(plant, True)
    one_call._input_problem = lambda context: pytest.fail("a good step ran the Python checks")
    outputs(one_call, good, X_des, 0.5 * limit)
    with pytest.raises(RuntimeError, match="input port 'desired_velocity' is beyond its bound"):
        outputs(controller_of(plant, True), good, X_des, 2.5 * limit)
    with pytest.raises(RuntimeError, match="input port 'desired_pose' holds NaN"):
        outputs(controller_of(plant, True), good, RigidTransform(RotationMatrix(), [np.nan, 0.0, 0.0]), 0.0 * limit)


@pytest.mark.parametrize("native", [False, True], ids=["numpy", "native"])
def test_at_a_singularity_the_floored_route_gives_the_reference(plant, monkeypatch, native):
    """Arm straight up (q = 0: joints 1, 3, 5, 7 share an axis): Λ⁻¹ is singular, its
    eigenvalues are floored, and the controller takes the reference's own route there."""
    calls = []
    floored = controller_module.floored_inertia_and_damping
    monkeypatch.setattr(controller_module, "floored_inertia_and_damping",
                        lambda *args: calls.append(1) or floored(*args))
    controller = controller_of(plant, native)
    calls.clear()                         # (the native law's parity check at construction takes it too)

    def took_the_floor():
        return controller._law.floored if native else bool(calls)

    x = np.concatenate([np.zeros(9), np.r_[0.1 * np.ones(7), 0.0, 0.0]])
    X_des, V_des = random_targets(np.random.default_rng(1))
    tau, _, _ = torque(controller, x, X_des, V_des)
    assert took_the_floor()
    expected = reference_tau(plant, x, X_des, joint_scaled(controller, plant, x, V_des), ImpedanceGains())
    assert np.max(np.abs(tau - expected)) <= 1e-10 * max(1.0, np.max(np.abs(expected)))
    calls.clear()
    torque(controller, np.concatenate([HOME_Q, np.zeros(9)]), X_des, V_des)
    assert not took_the_floor()           # away from it, one eigendecomposition


@pytest.mark.parametrize("native", [False, True], ids=["numpy", "native"])
def test_a_free_body_before_the_panda_scatters_its_indices(native):
    """The arm's velocities need not start at 0 (a free body parsed first): the controller
    then indexes with arrays, not slices, and still gives the reference law."""
    plant = MultibodyPlant(1e-3)
    parser = Parser(plant)
    add_table(plant, parser)
    parser.AddModels(url="package://ncds_drake_models/scene/obstacles/sphere.sdf")
    add_panda(plant, parser)
    plant.Finalize()
    controller = controller_of(plant, native)
    assert isinstance(controller._arm_v, slice)       # the Panda's own joints are still contiguous
    context = plant.CreateDefaultContext()
    panda = plant.GetModelInstanceByName("panda")
    plant.SetPositions(context, panda, HOME_Q + 0.1)
    x = plant.GetPositionsAndVelocities(context)
    X_des, V_des = random_targets(np.random.default_rng(2))
    tau, _, _ = torque(controller, x, X_des, V_des)
    expected = reference_tau(plant, x, X_des, V_des, ImpedanceGains())
    np.testing.assert_allclose(tau, expected, rtol=0, atol=1e-10)


def test_actuation_is_a_selection_and_a_non_selection_falls_back():
    B = np.zeros((4, 3))
    B[[2, 0, 3], [0, 1, 2]] = 1.0
    np.testing.assert_array_equal(selected_rows(B), [2, 0, 3])
    tau = np.array([1.0, -2.0, 3.0, 4.5])
    np.testing.assert_array_equal(tau[selected_rows(B)], B.T @ tau)
    B[1, 1] = 0.5
    assert selected_rows(B) is None


def rotations(rng):
    """Rotation vectors at every scale the Log map treats differently: Taylor (< 1e-4), general,
    and within 0.5 rad of π (the symmetric-part branch), π itself included."""
    for scale in (0.0, 1e-9, 5e-5, 2e-4, 0.3, 1.5, 2.5, 2.7, 3.0, np.pi - 1e-7, np.pi):
        for _ in range(4):
            r = rng.normal(size=3)
            yield scale * r / np.linalg.norm(r)


def test_pose_state_equals_the_validated_log_map():
    pose_map, rng = PoseMap((0.4, 0.1, 0.3), R_HOME), np.random.default_rng(0)
    system = PoseState(pose_map)
    context = system.CreateDefaultContext()
    for r in rotations(rng):
        X_WE = RigidTransform(RotationMatrix(so3_exp(r)).multiply(R_HOME), rng.normal(size=3))
        system.get_input_port().FixValue(context, X_WE)
        np.testing.assert_allclose(system.get_output_port().Eval(context), pose_map.to_state(X_WE), rtol=0,
                                   atol=1e-12)


def test_pose_command_equals_the_left_jacobian():
    pose_map, rng = PoseMap(), np.random.default_rng(1)
    command = PoseCommand(np.zeros(6), pose_map)
    context = command.CreateDefaultContext()
    for r in rotations(rng):
        x, x_dot = np.r_[rng.normal(size=3), r], rng.normal(size=6)
        np.testing.assert_allclose(left_jacobian_times(r, x_dot[3:]), so3_left_jacobian(r) @ x_dot[3:], rtol=0,
                                   atol=1e-14)
        command.GetInputPort("state").FixValue(context, x)
        command.GetInputPort("velocity").FixValue(context, x_dot)
        np.testing.assert_allclose(command.GetOutputPort("desired_velocity").Eval(context),
                                   np.r_[so3_left_jacobian(r) @ x_dot[3:], x_dot[:3]], rtol=0, atol=1e-14)


def test_the_station_steps_with_tamsi_and_lands_where_sap_did(line_skill, monkeypatch):
    """The closed fingers rest on their joint limit, a constraint SAP (Drake's default,
    lagged) solves at every step; the station's TAMSI plant follows the same path."""
    import ncds_drake.systems.stations.station as station_module
    from ncds_drake.systems import build_station, load_scenario, simulate

    scenario = dataclasses.replace(load_scenario("draw_lasa"), duration=0.5)
    approximation = lambda: build_station(scenario, line_skill).plant.get_discrete_contact_approximation()  # noqa: E731
    assert approximation() == DiscreteContactApproximation.kTamsi
    tamsi = simulate(scenario, line_skill)
    monkeypatch.setattr(station_module, "DiscreteContactApproximation",
                        SimpleNamespace(kTamsi=DiscreteContactApproximation.kLagged))
    assert approximation() == DiscreteContactApproximation.kLagged
    sap = simulate(scenario, line_skill)
    path = np.asarray(tamsi["tcp_path"])
    assert np.linalg.norm(path[-1] - path[0]) > 1e-3                                  # the hand moved
    assert np.linalg.norm(path - np.asarray(sap["tcp_path"]), axis=1).max() < 1e-5     # within 10 µm of SAP's
