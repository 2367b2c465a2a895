"""The Cartesian impedance controller and the push source on the bundled Panda (real Drake)."""

import numpy as np
import pytest
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform, RollPitchYaw
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import AddMultibodyPlantSceneGraph, MultibodyPlant
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantValueSource, ConstantVectorSource, VectorLogSink

from ncds_drake.systems.controller import CartesianImpedanceController, ImpedanceGains
from ncds_drake.systems.perturbation import PushSource
from ncds_drake.systems.stations.panda import HOME_Q, add_panda, add_table, models_dir

DT = 1e-3
FREE_XY = ImpedanceGains(translational_stiffness=(0.0, 0.0, 300.0))
DAMPING_ONLY = ImpedanceGains(translational_stiffness=(0.0, 0.0, 0.0),
                              rotational_stiffness=(0.0, 0.0, 0.0), null_stiffness=0.0)


def _panda_plant():
    plant = MultibodyPlant(DT)
    add_panda(plant)
    plant.Finalize()
    return plant


def _X_WE(plant, q):
    context = plant.CreateDefaultContext()
    plant.SetPositions(context, q)
    return plant.CalcRelativeTransform(context, plant.world_frame(), plant.GetFrameByName("panda_tcp"))


@pytest.fixture(scope="module")
def plant():
    return _panda_plant()


@pytest.fixture(scope="module")
def X_WE_home(plant):
    return _X_WE(plant, HOME_Q)


def simulate(duration, gains=ImpedanceGains(), V_WE_des=np.zeros(6), X_WE_des=None, push=None, q0=HOME_Q):
    """Closed loop from rest at q0; returns sample times, TCP poses, torques and the saturated flag."""
    builder = DiagramBuilder()
    plant, _ = AddMultibodyPlantSceneGraph(builder, DT)
    add_panda(plant)
    plant.Finalize()
    if X_WE_des is None:
        X_WE_des = _X_WE(plant, q0)
    controller = builder.AddSystem(CartesianImpedanceController(plant, gains=gains))
    pose = builder.AddSystem(ConstantValueSource(AbstractValue.Make(X_WE_des)))
    velocity = builder.AddSystem(ConstantVectorSource(np.asarray(V_WE_des, dtype=float)))
    builder.Connect(plant.get_state_output_port(), controller.GetInputPort("plant_state"))
    builder.Connect(pose.get_output_port(), controller.GetInputPort("desired_pose"))
    builder.Connect(velocity.get_output_port(), controller.GetInputPort("desired_velocity"))
    builder.Connect(controller.GetOutputPort("torque"), plant.get_actuation_input_port())
    if push is not None:
        source = builder.AddSystem(PushSource(plant, **push))
        builder.Connect(source.GetOutputPort("spatial_forces"), plant.get_applied_spatial_force_input_port())
    state_log = builder.AddSystem(VectorLogSink(plant.num_multibody_states(), DT))
    torque_log = builder.AddSystem(VectorLogSink(plant.num_actuated_dofs(), DT))
    saturated_log = builder.AddSystem(VectorLogSink(1, DT))
    builder.Connect(plant.get_state_output_port(), state_log.get_input_port())
    builder.Connect(controller.GetOutputPort("torque"), torque_log.get_input_port())
    builder.Connect(controller.GetOutputPort("saturated"), saturated_log.get_input_port())
    diagram = builder.Build()

    simulator = Simulator(diagram)
    root = simulator.get_mutable_context()
    plant.SetPositions(plant.GetMyMutableContextFromRoot(root), q0)
    simulator.AdvanceTo(duration)

    states = state_log.FindLog(root)
    scratch = plant.CreateDefaultContext()
    tcp = plant.GetFrameByName("panda_tcp")
    poses = []
    for x in states.data().T:
        plant.SetPositionsAndVelocities(scratch, x)
        poses.append(plant.CalcRelativeTransform(scratch, plant.world_frame(), tcp))
    return (states.sample_times(), poses, torque_log.FindLog(root).data(),
            saturated_log.FindLog(root).data()[0], plant)


def _positions(poses):
    return np.array([X.translation() for X in poses])


def _angle(R_a, R_b):
    return R_a.multiply(R_b.inverse()).ToAngleAxis().angle()


def _assert_within_effort_limits(plant, torques):
    limits = np.array([plant.get_joint_actuator(i).effort_limit() for i in plant.GetJointActuatorIndices()])
    assert np.all(np.abs(torques) <= limits[:, None] + 1e-9)


# ----------------------------------------------------------------------------- the model

def test_models_dir_and_table_top_at_world_z0():
    assert (models_dir() / "package.xml").is_file()
    plant = MultibodyPlant(DT)
    parser = Parser(plant)
    add_panda(plant, parser)
    add_table(plant, parser)
    plant.Finalize()
    context = plant.CreateDefaultContext()
    X_WT = plant.EvalBodyPoseInWorld(context, plant.GetBodyByName("table_top"))
    np.testing.assert_allclose(X_WT.GetAsMatrix4(), np.eye(4), atol=1e-12)
    assert len(HOME_Q) == 9 and plant.num_positions() == 9


def test_home_tcp_pose(X_WE_home):
    np.testing.assert_allclose(X_WE_home.translation(), [0.307, 0.0, 0.487], atol=1e-3)
    np.testing.assert_allclose(X_WE_home.rotation().col(2), [0, 0, -1], atol=1e-9)


# ----------------------------------------------------------------------------- ports

def test_port_names_sizes_and_feedthrough(plant):
    controller = CartesianImpedanceController(plant)
    nx = plant.num_positions() + plant.num_velocities()
    assert controller.GetInputPort("plant_state").size() == nx == 18
    assert controller.GetInputPort("desired_velocity").size() == 6
    assert isinstance(controller.GetInputPort("desired_pose").Allocate().get_value(), RigidTransform)
    assert controller.GetOutputPort("torque").size() == plant.num_actuated_dofs() == 9
    assert controller.GetOutputPort("saturated").size() == 1
    assert controller.GetOutputPort("fault").size() == 1
    assert controller.GetOutputPort("limited").size() == 1
    assert controller.num_input_ports() == 3 and controller.num_output_ports() == 4
    # Outputs depend on the inputs (and nothing else): feedthrough from each, no state.
    for output in ("torque", "saturated", "fault", "limited"):
        for name in ("plant_state", "desired_pose", "desired_velocity"):
            assert controller.HasDirectFeedthrough(controller.GetInputPort(name).get_index(),
                                                   controller.GetOutputPort(output).get_index())
    assert controller.CreateDefaultContext().num_total_states() == 0
    push = PushSource(plant)
    assert push.num_input_ports() == 0
    assert push.GetOutputPort("spatial_forces").Allocate().get_value()[0].body_index is not None


def _fixed_context(controller, plant, x, X_WE_des, V_WE_des):
    context = controller.CreateDefaultContext()
    controller.GetInputPort("plant_state").FixValue(context, x)
    controller.GetInputPort("desired_pose").FixValue(context, X_WE_des)
    controller.GetInputPort("desired_velocity").FixValue(context, V_WE_des)
    return context


def test_gravity_torque_at_rest_on_target(plant, X_WE_home):
    controller = CartesianImpedanceController(plant)
    x = np.concatenate([HOME_Q, np.zeros(9)])
    context = _fixed_context(controller, plant, x, X_WE_home, np.zeros(6))
    scratch = plant.CreateDefaultContext()
    plant.SetPositions(scratch, HOME_Q)
    tau_g = -plant.CalcGravityGeneralizedForces(scratch)
    np.testing.assert_allclose(controller.GetOutputPort("torque").Eval(context), tau_g, atol=1e-9)
    assert controller.GetOutputPort("saturated").Eval(context)[0] == 0.0


@pytest.mark.parametrize("port", ["desired_velocity", "plant_state", "desired_pose"])
def test_nan_input_raises_naming_the_port(plant, X_WE_home, port):
    controller = CartesianImpedanceController(plant)
    x = np.concatenate([HOME_Q, np.zeros(9)])
    V_WE_des = np.zeros(6)
    X_WE_des = X_WE_home
    if port == "desired_velocity":
        V_WE_des = np.array([0, 0, 0, np.nan, 0, 0])
    elif port == "plant_state":
        x = x.copy()
        x[10] = np.inf
    else:
        X_WE_des = RigidTransform(X_WE_home.rotation(), [np.nan, 0, 0])
    context = _fixed_context(controller, plant, x, X_WE_des, V_WE_des)
    with pytest.raises(RuntimeError, match=port):
        controller.GetOutputPort("torque").Eval(context)


def test_far_target_saturates_within_effort_limits(plant, X_WE_home):
    controller = CartesianImpedanceController(plant, gains=ImpedanceGains(translational_stiffness=(3000.0,) * 3))
    x = np.concatenate([HOME_Q, np.zeros(9)])
    X_far = RigidTransform(X_WE_home.rotation(), X_WE_home.translation() + [0.3, 0.3, -0.2])
    context = _fixed_context(controller, plant, x, X_far, np.zeros(6))
    torque = controller.GetOutputPort("torque").Eval(context)
    limits = np.array([plant.get_joint_actuator(i).effort_limit() for i in plant.GetJointActuatorIndices()])
    assert controller.GetOutputPort("saturated").Eval(context)[0] == 1.0
    assert np.all(np.abs(torque) <= limits) and np.any(np.isclose(np.abs(torque), limits))


def test_gains_and_push_source_validate():
    with pytest.raises(ValueError, match="translational_stiffness"):
        ImpedanceGains(translational_stiffness=(300.0, -1.0, 300.0))
    with pytest.raises(ValueError, match="3 entries"):
        ImpedanceGains(rotational_stiffness=(20.0, 20.0))
    plant = _panda_plant()
    with pytest.raises(ValueError, match="duration"):
        PushSource(plant, duration=0.0)
    with pytest.raises(ValueError, match="force_W"):
        PushSource(plant, force_W=(np.nan, 0.0, 0.0))
    with pytest.raises(ValueError, match="panda_hand"):  # the message lists the valid bodies
        PushSource(plant, body_name="panda_palm")


def test_push_source_window(plant):
    source = PushSource(plant, force_W=(20.0, 0.0, 5.0), start=1.0, duration=0.2)
    context = source.CreateDefaultContext()
    port = source.GetOutputPort("spatial_forces")
    for t, pushing in [(0.99, False), (1.0, True), (1.19, True), (1.2, False)]:
        context.SetTime(t)
        forces = port.Eval(context)
        assert len(forces) == int(pushing)
    context.SetTime(1.1)
    (force,) = port.Eval(context)
    assert force.body_index == plant.GetBodyByName("panda_hand").index()
    np.testing.assert_allclose(force.F_Bq_W.translational(), [20.0, 0.0, 5.0])
    np.testing.assert_allclose(force.F_Bq_W.rotational(), np.zeros(3))


# ----------------------------------------------------------------------------- closed loop

def test_hold_home_pose():
    _, poses, torques, saturated, plant = simulate(1.0)
    X_WE0 = poses[0]
    deviation = np.linalg.norm(_positions(poses) - X_WE0.translation(), axis=1)
    assert deviation.max() < 2e-3
    assert max(_angle(X.rotation(), X_WE0.rotation()) for X in poses) < 1e-2
    _assert_within_effort_limits(plant, torques)
    assert not saturated.any()


def test_reaches_offset_pose(X_WE_home):
    X_WE_des = RigidTransform(RollPitchYaw(0.0, 0.0, 0.1).ToRotationMatrix().multiply(X_WE_home.rotation()),
                              X_WE_home.translation() + [0.03, -0.02, -0.03])
    _, poses, torques, _, plant = simulate(2.5, X_WE_des=X_WE_des)
    assert np.linalg.norm(poses[-1].translation() - X_WE_des.translation()) < 2e-3
    assert _angle(poses[-1].rotation(), X_WE_des.rotation()) < 0.01
    _assert_within_effort_limits(plant, torques)


def test_gravity_compensation_with_damping_only():
    # Away from home so the check does not rest on a symmetric posture.
    q0 = HOME_Q + np.array([0.3, 0.2, -0.2, 0.3, 0.2, -0.3, 0.2, 0.0, 0.0])
    _, poses, torques, _, plant = simulate(1.0, gains=DAMPING_ONLY, q0=q0)
    deviation = np.linalg.norm(_positions(poses) - poses[0].translation(), axis=1)
    assert deviation.max() < 1e-3
    _assert_within_effort_limits(plant, torques)


def test_velocity_tracking_in_plane_holds_height_and_orientation():
    v_x = 0.05
    times, poses, torques, _, plant = simulate(1.3, gains=FREE_XY, V_WE_des=[0, 0, 0, v_x, 0, 0])
    p = _positions(poses)
    i0, i1 = np.searchsorted(times, [0.3, 1.3 - DT / 2])
    measured = (p[i1, 0] - p[i0, 0]) / (times[i1] - times[i0])
    assert measured == pytest.approx(v_x, rel=0.15)
    assert np.abs(p[:, 1] - p[0, 1]).max() < 3e-3
    assert np.abs(p[:, 2] - p[0, 2]).max() < 3e-3
    assert max(_angle(X.rotation(), poses[0].rotation()) for X in poses) < 0.02
    _assert_within_effort_limits(plant, torques)


def test_push_displaces_and_recovers():
    push = dict(body_name="panda_hand", force_W=(20.0, 0.0, 0.0), start=0.1, duration=0.2)
    end = 0.1 + 0.2 + 1.5
    times, held, _, _, _ = simulate(end)
    times_p, pushed, torques, _, plant = simulate(end, push=push)
    p_held, p_pushed = _positions(held), _positions(pushed)
    displacement = np.linalg.norm(p_pushed - p_held, axis=1)
    assert displacement.max() > 1e-2  # the push really moves the hand
    assert p_pushed[np.searchsorted(times_p, 0.3), 0] > p_held[0, 0] + 5e-3  # along +x
    assert displacement[-1] < 3e-3
    _assert_within_effort_limits(plant, torques)


def test_state_layout_with_a_free_body_before_the_panda():
    # A free sphere parsed first shifts the Panda's indices and makes nq (16) != nv (15).
    plant = MultibodyPlant(DT)
    parser = Parser(plant)
    add_table(plant, parser)
    parser.AddModels(url="package://ncds_drake_models/scene/obstacles/sphere.sdf")
    add_panda(plant, parser)
    plant.Finalize()
    context = plant.CreateDefaultContext()
    panda = plant.GetModelInstanceByName("panda")
    plant.SetPositions(context, panda, HOME_Q)
    plant.SetFreeBodyPose(context, plant.GetBodyByName("sphere_obstacle"), RigidTransform([0.5, 0.0, 0.05]))
    x = plant.GetPositionsAndVelocities(context)
    assert plant.num_positions() == 16 and plant.num_velocities() == 15

    controller = CartesianImpedanceController(plant)
    X_WE = plant.CalcRelativeTransform(context, plant.world_frame(), plant.GetFrameByName("panda_tcp"))
    controller_context = _fixed_context(controller, plant, x, X_WE, np.zeros(6))
    torque = controller.GetOutputPort("torque").Eval(controller_context)
    tau_g = -plant.CalcGravityGeneralizedForces(context)
    np.testing.assert_allclose(torque, plant.GetVelocitiesFromArray(panda, tau_g), atol=1e-9)
