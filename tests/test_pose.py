"""The synthetic R³ × SO(3) dataset and the full_pose Drake scenario, with a really trained skill."""

import numpy as np
import pytest
import torch
from pydrake.common.eigen_geometry import AngleAxis
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import MultibodyPlant

from ncds_drake.data import load_lasa, load_lasa_stacked
from ncds_drake.data.pose import MAX_ANGLE, TILT, _log_of_lift, load_pose, pose_to_transform, transform_to_pose
from ncds_drake.errors import NCDSError
from ncds_drake.fields.config import FieldConfig
from ncds_drake.latent.lie import check_rotation, matrix_to_quat, so3_exp
from ncds_drake.systems import TcpPose, load_scenario, simulate
from ncds_drake.systems.pose import R_HOME, PoseCommand, PoseMap, PoseState
from ncds_drake.systems.stations.panda import HOME_Q, add_panda
from ncds_drake.systems.stations.scenario import Pose, Scenario
from ncds_drake.training.loop import TrainConfig
from ncds_drake.training.plain import train_skill


@pytest.fixture(scope="module", autouse=True)
def one_torch_thread():
    """The field is evaluated one state at a time: a second thread only adds synchronisation
    (10× slower on a busy 2-core machine). Restored after this module."""
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


@pytest.fixture(scope="module")
def pose_data():
    return load_pose()


@pytest.fixture(scope="module")
def pose_skill(pose_data):
    return train_skill(pose_data, FieldConfig(dim=6, hidden=(32, 32)),
                       TrainConfig(epochs=30, subsample=10, progress=False, max_time=20))


# ---------------------------------------------------------------------------- dataset
def test_pose_dataset_shapes_units_and_target(pose_data):
    d = pose_data
    assert d.name == "pose:Angle,Sine" and d.units == "m, rad" and d.dim == 6
    assert d.n_demos == 7 and d.orientation == (3,)
    np.testing.assert_array_equal(d.target, np.zeros(6))
    for x, v in zip(d.positions, d.velocities):
        np.testing.assert_array_equal(x[-1], np.zeros(6))       # one common target
        np.testing.assert_array_equal(v[-1], np.zeros(6))
    lo, hi = d.bounds()
    assert np.max(hi[:2] - lo[:2]) == pytest.approx(0.2)          # the shape spans 0.2 m
    assert 0.03 < hi[2] - lo[2] < 0.06                            # tilted plane: ~5 cm of height
    x, _ = d.stacked()
    np.testing.assert_allclose(x[:, 2], TILT * x[:, 0], atol=1e-15)


def test_pose_orientations_are_rotations_in_the_first_cover(pose_data):
    x, _ = pose_data.stacked()
    angles = np.linalg.norm(x[:, 3:], axis=1)
    assert angles.max() == pytest.approx(MAX_ANGLE) and angles.max() < np.pi
    _, R = pose_to_transform(x)
    check_rotation(R, tol=1e-12)


def test_pose_follows_the_lasa_shapes(pose_data):
    """Position demo i is Angle's demo i, and the orientation's gnomonic coordinates
    q_vec/q_w are Sine's demo i, up to one scale, on the plane m_z = TILT · m_x."""
    angle, sine = load_lasa("Angle"), load_lasa("Sine")
    for i in (0, 3):
        x = pose_data.positions[i]
        T = len(x)
        u = angle.positions[i][-T:] - angle.target
        s = np.linalg.norm(x[:, :2]) / np.linalg.norm(u)
        np.testing.assert_allclose(x[:, :2], s * u, atol=1e-12)
        q = matrix_to_quat(so3_exp(x[:, 3:]))
        m = q[:, 1:] / q[:, :1]
        np.testing.assert_allclose(m[:, 2], TILT * m[:, 0], atol=1e-12)
        np.testing.assert_allclose(_log_of_lift(m)[0], x[:, 3:], atol=1e-12)   # the chain rule's h(m)
        w = sine.positions[i][-T:] - sine.target
        k = np.linalg.norm(m[:, :2]) / np.linalg.norm(w)
        np.testing.assert_allclose(m[:, :2], k * w, atol=1e-12)


def test_pose_velocities_are_the_time_derivative(pose_data):
    for x, v, t in zip(pose_data.positions, pose_data.velocities, pose_data.times):
        fd = np.gradient(x, t, axis=0)
        err = np.linalg.norm(fd - v, axis=1) / np.abs(v).max()
        assert np.median(err) < 0.01 and np.percentile(err, 90) < 0.02


def test_pose_round_trip_and_bad_input(pose_data):
    x, _ = pose_data.stacked()
    p, R = pose_to_transform(x)
    np.testing.assert_allclose(transform_to_pose(p, R), x, atol=1e-12)
    p1, R1 = pose_to_transform(x[100])
    np.testing.assert_allclose(transform_to_pose(p1, R1), x[100], atol=1e-12)
    with pytest.raises(NCDSError, match=r"\(6,\)"):
        pose_to_transform(np.zeros(7))
    with pytest.raises(NCDSError, match="det R"):
        transform_to_pose(np.zeros(3), np.diag([1.0, 1.0, -1.0]))
    with pytest.raises(NCDSError, match="p must have shape"):
        transform_to_pose(np.zeros(2), np.eye(3))


# ---------------------------------------------------------------------------- Drake systems
def panda_plant():
    plant = MultibodyPlant(time_step=1e-3)
    add_panda(plant, Parser(plant))
    plant.Finalize()
    return plant


def drake_state(pose_map: PoseMap, X_WE: RigidTransform) -> np.ndarray:
    aa = X_WE.rotation().multiply(pose_map.R_home.inverse()).ToAngleAxis()
    return np.concatenate([X_WE.translation() - np.asarray(pose_map.centre_W), aa.angle() * aa.axis()])


def test_pose_state_and_command_match_drake_kinematics():
    """PoseState is Drake's TCP pose in the skill's coordinates, and PoseCommand turns the
    state's time derivative along a joint motion into Drake's spatial velocity V_WE."""
    plant = panda_plant()
    pose_map = PoseMap((0.4, 0.1, 0.3), R_HOME)
    tcp, state_sys, cmd = TcpPose(plant), PoseState(pose_map), PoseCommand(np.zeros(6), pose_map)
    ctx_t, ctx_s, ctx_c = tcp.CreateDefaultContext(), state_sys.CreateDefaultContext(), cmd.CreateDefaultContext()
    plant_ctx = plant.CreateDefaultContext()
    frame = plant.GetFrameByName("panda_tcp")
    rng = np.random.default_rng(0)
    for _ in range(3):
        q = HOME_Q + np.r_[rng.uniform(-0.4, 0.4, 7), 0.0, 0.0]
        v = np.r_[rng.uniform(-0.5, 0.5, 7), 0.0, 0.0]
        plant.SetPositionsAndVelocities(plant_ctx, np.r_[q, v])
        X_WE = frame.CalcPoseInWorld(plant_ctx)

        def state_at(qq):
            tcp.get_input_port().FixValue(ctx_t, np.r_[qq, v])
            state_sys.get_input_port().FixValue(ctx_s, tcp.GetOutputPort("tcp_pose").Eval(ctx_t))
            return state_sys.GetOutputPort("state").Eval(ctx_s).copy()

        x = state_at(q)
        np.testing.assert_allclose(x, drake_state(pose_map, X_WE), atol=1e-12)
        tcp.get_input_port().FixValue(ctx_t, np.r_[q, v])
        np.testing.assert_allclose(tcp.GetOutputPort("tcp_position").Eval(ctx_t), X_WE.translation(), atol=1e-15)
        h = 1e-6
        x_dot = (state_at(q + h * v) - state_at(q - h * v)) / (2 * h)
        cmd.GetInputPort("state").FixValue(ctx_c, x)
        cmd.GetInputPort("velocity").FixValue(ctx_c, x_dot)
        V_WE = frame.CalcSpatialVelocityInWorld(plant_ctx).get_coeffs()     # [ω; v]
        np.testing.assert_allclose(cmd.GetOutputPort("desired_velocity").Eval(ctx_c), V_WE, atol=1e-7)
        # Without the left Jacobian (ω = ṙ) the command would be wrong by far more.
        assert np.linalg.norm(x_dot[3:] - V_WE[:3]) > 1e-3
    X_des = cmd.GetOutputPort("desired_pose").Eval(ctx_c)
    np.testing.assert_allclose(X_des.rotation().matrix(), R_HOME.matrix(), atol=1e-15)
    np.testing.assert_allclose(X_des.translation(), [0.4, 0.1, 0.3])
    X = RigidTransform(RotationMatrix(AngleAxis(0.7, [0.0, 0.6, 0.8])).multiply(R_HOME), [0.5, 0.0, 0.4])
    assert pose_map.to_transform(pose_map.to_state(X)).IsNearlyEqualTo(X, 1e-12)


# ---------------------------------------------------------------------------- the scenario
def test_full_pose_follows_the_skill_toward_its_target(pose_skill):
    result = simulate("full_pose", pose_skill, duration=2.0)
    states, path = np.array(result["states"]), np.array(result["tcp_path"])
    assert np.all(np.isfinite(states)) and np.all(np.isfinite(path)) and len(states) > 150
    np.testing.assert_allclose(states[0], pose_skill.dataset.positions[0][0], atol=2e-3)        # IK start
    target = pose_skill.target
    d_pos = np.linalg.norm(states[:, :3] - target[:3], axis=1)
    d_rot = np.linalg.norm(states[:, 3:] - target[3:], axis=1)
    assert d_pos[-1] < 0.8 * d_pos[0] and d_rot[-1] < 0.8 * d_rot[0]
    # The hand traces the skill's own integral curve from the measured start.
    dt = pose_skill.dataset.dt
    curve = pose_skill.rollout(states[0], int(round(2.0 / dt)), dt=dt)
    assert np.linalg.norm(states[-1, :3] - curve[-1, :3]) < 0.015
    assert np.linalg.norm(states[-1, 3:] - curve[-1, 3:]) < 0.03
    assert result["field_rate_hz"] == 200.0 and result["kind"] == "plain"
    assert result["final_position_error_mm"] == pytest.approx(1e3 * d_pos[-1], rel=0.05)
    assert result["final_orientation_error_deg"] == pytest.approx(np.degrees(d_rot[-1]), rel=0.1)
    assert result["saturated_fraction"] == 0.0
    from ncds_drake.evaluation.metrics import paper_dtwd
    assert result["path_paper_dtwd_mm"] == pytest.approx(1e3 * paper_dtwd(path, np.array(result["mapped_demo"])))


def test_full_pose_refuses_what_is_not_a_skill(pose_skill):
    from ncds_drake.systems import skill_system

    class Wrapped:                       # not a SkillBase: the Drake layer takes skills only
        dim, target, dataset, kind = 6, pose_skill.target, pose_skill.dataset, "plain"

    with pytest.raises(NCDSError, match="a skill .*SkillBase.*Wrapped"):
        skill_system(Wrapped())


def test_full_pose_refuses_wrong_skills(pose_skill):
    quick = TrainConfig(epochs=1, subsample=50, progress=False)
    planar = train_skill(load_lasa("Line"), FieldConfig(dim=2, hidden=(8,)), quick)
    with pytest.raises(NCDSError, match="D=2"):
        simulate("full_pose", planar, 0.1)
    mm6 = train_skill(load_lasa_stacked(["Line", "Sine", "Angle"]), FieldConfig(dim=6, hidden=(8,)), quick)
    with pytest.raises(NCDSError, match="units 'm, rad'"):
        simulate("full_pose", mm6, 0.1)
    with pytest.raises(NCDSError, match="start_demo"):
        simulate(Scenario(name="p", start_demo=7, space=Pose()), pose_skill, 0.1)
    with pytest.raises(NCDSError, match="out of the Panda's reach"):
        simulate(Scenario(name="p", space=Pose(centre=[1.5, 0.0, 0.35])), pose_skill, 0.1)


def test_full_pose_replay(pose_skill, tmp_path):
    from pydrake.geometry import Meshcat
    meshcat = Meshcat(port=0)
    result = simulate(load_scenario("full_pose"), pose_skill, 0.2, html=tmp_path / "pose.html", meshcat=meshcat)
    html = (tmp_path / "pose.html").read_text()
    assert result["html"].endswith("pose.html") and html.startswith("<!DOCTYPE html>")
    assert meshcat.HasPath("/ncds/demos/6") and meshcat.HasPath("/ncds/target")
