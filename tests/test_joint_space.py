"""The Panda V-shape joint-space dataset and the joint_space Drake scenario (real Drake, real
data, a really trained small skill)."""

import base64
import re
import zipfile

import numpy as np
import pytest
import torch
from pydrake.geometry import Meshcat
from pydrake.multibody.plant import AddMultibodyPlantSceneGraph, MultibodyPlant
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource, VectorLogSink

from ncds_drake.data.dataset import Dataset
from ncds_drake.data.robot import default_path, load_panda_v, panda_v_tcp, read_panda_v
from ncds_drake.errors import NCDSError
from ncds_drake.fields.config import FieldConfig
from ncds_drake.skills import SkillBase
from ncds_drake.systems import load_scenario, simulate
from ncds_drake.systems.generators.panda_v import PandaIK, main, make_panda_v
from ncds_drake.systems.joint_control import JointVelocityController, JointVelocityGains
from ncds_drake.systems.stations.panda import HOME_Q, add_panda, add_table
from ncds_drake.systems.stations.scenario import Joint, Scenario
from ncds_drake.training.loop import TrainConfig
from ncds_drake.training.plain import train_skill

DT = 1e-3


@pytest.fixture(scope="module")
def data():
    return load_panda_v()


@pytest.fixture(scope="module")
def raw():
    return read_panda_v()


@pytest.fixture(scope="module")
def ik():
    return PandaIK()


@pytest.fixture(scope="module")
def joint_skill(data):
    """The brief's small skill: 32×32, 30 epochs (about a second here)."""
    return train_skill(data, FieldConfig(dim=7, hidden=(32, 32)),
                       TrainConfig(epochs=30, subsample=5, progress=False, max_time=20))


class LinearJointSkill(SkillBase):
    """A skill kind of the test's own (the contract is all it needs): q̇ = −k (q − q*) with the
    dataset's target. Not registered (no ``kind=``), so it is never read from a file."""

    kind = "plain"

    def __init__(self, dataset, k=1.5):
        self.dataset, self.k, self.metadata = dataset, k, {"dataset": dataset.name}

    dim = property(lambda self: self.dataset.dim)
    target = property(lambda self: self.dataset.target.copy())
    dtype = property(lambda self: torch.float64)

    def field_at(self, condition, batch):
        self.check_no_condition(condition)
        target = torch.from_numpy(self.target)
        return lambda x: -self.k * (x - target)

    def to(self, dtype):
        return self

    def payload(self):
        return {}

    @classmethod
    def from_payload(cls, d, path):
        raise NotImplementedError


# The dataset -----------------------------------------------------------------------------

def test_shipped_dataset_loads(data):
    assert isinstance(data, Dataset)
    assert data.name == "panda-v" and data.units == "rad" and data.dim == 7
    assert data.n_demos == 7 and all(150 <= len(p) <= 250 for p in data.positions)
    tcp = panda_v_tcp()
    assert len(tcp) == 7 and all(p.shape == (len(q), 3) for p, q in zip(tcp, data.positions))
    assert default_path().stat().st_size < 1_000_000
    starts = np.array([p[0] for p in tcp])
    assert np.ptp(starts[:, :2], axis=0).max() > 0.03           # the demos start at different points


def test_demos_end_at_one_target_at_rest(data):
    for q, v in zip(data.positions, data.velocities):
        np.testing.assert_array_equal(q[-1], data.target)
        np.testing.assert_array_equal(v[-1], np.zeros(7))
        assert np.linalg.norm(v[:-1], axis=1).min() > 1e-4      # only the target is at rest


def test_fk_of_stored_joints_reproduces_the_tcp_path(data, raw, ik):
    p_fk, yaw_fk = ik.tcp(np.concatenate(data.positions))
    assert np.abs(p_fk - raw["tcp"]).max() < 1e-3                               # < 1 mm
    assert np.abs(p_fk[:, 2] - float(raw["drawing_height"])).max() < 1e-4        # drawing height
    assert 0.02 <= float(raw["drawing_height"]) <= 0.04
    assert np.abs(np.angle(np.exp(1j * (yaw_fk - raw["yaw"])))).max() < 1e-3   # stored yaw
    context = ik.plant.CreateDefaultContext()
    for q in np.concatenate(data.positions)[::25]:                              # the hand points down
        ik.plant.SetPositions(context, np.r_[q, 0.0, 0.0])
        z_E = ik.frame.CalcPoseInWorld(context).rotation().matrix()[:, 2]
        assert z_E[2] < -np.cos(1e-3)
    target_tcp, _ = ik.tcp(data.target)
    for p in panda_v_tcp():
        np.testing.assert_allclose(p[-1], target_tcp[0], atol=1e-5)             # one common end point


def test_joint_limits_respected(data, raw, ik):
    q, v = data.stacked()
    np.testing.assert_array_equal(raw["q_lower"], ik.lower)     # made for this model's limits
    np.testing.assert_array_equal(raw["q_upper"], ik.upper)
    assert np.all(q >= ik.lower) and np.all(q <= ik.upper)
    assert np.all(np.abs(v) <= ik.velocity_limit)
    ik.check_limits(q, v, "shipped data")       # the generator's own check agrees


def test_hand_yaw_follows_the_direction_of_motion(data, raw, ik):
    blend = float(raw["yaw_blend"])
    checked = 0
    for q, p in zip(data.positions, panda_v_tcp()):
        _, yaw = ik.tcp(q)
        d = np.gradient(p[:, :2], axis=0)
        heading = np.arctan2(d[:, 1], d[:, 0])
        s = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(p, axis=0), axis=1))]
        s_vertex = s[np.argmin(p[:, 0])]                # the V's bottom: its point nearest the robot
        error = np.abs(np.angle(np.exp(1j * (yaw - heading))))
        straight = np.abs(s - s_vertex) > blend + 0.03   # outside the corner's yaw blend
        straight[-1] = False
        assert error[straight].max() < 5e-3
        checked += straight.sum()
        turn = np.abs(np.angle(np.exp(1j * (heading[0] - heading[-2]))))
        assert turn > np.deg2rad(60)                    # a real V, not a line
        assert np.abs(np.diff(np.unwrap(yaw))).max() < 0.05   # no jump through the corner
    assert checked > 0.4 * sum(len(q) for q in data.positions)


def test_velocities_are_the_derivative_of_the_positions(data, raw):
    for q, v, t in zip(data.positions, data.velocities, data.times):
        integrated = q[0] + np.concatenate([np.zeros((1, 7)),
                                            np.cumsum(0.5 * (v[1:] + v[:-1]) * np.diff(t)[:, None], axis=0)])
        assert np.abs(integrated - q).max() < 5e-3 * np.ptp(q, axis=0).max()
    tcp = panda_v_tcp()
    for p, t in zip(tcp, data.times):
        speed = np.linalg.norm(np.diff(p, axis=0), axis=1) / np.diff(t)
        assert abs(np.median(speed) - float(raw["speed"])) < 0.01 and speed.max() < 0.12   # ~0.1 m/s


def test_generator_matches_the_shipped_target_and_writes_a_loadable_file(raw, tmp_path, capsys):
    fresh = make_panda_v(n_demos=2, samples=40)
    np.testing.assert_allclose(fresh["q_target"], raw["q_target"], atol=1e-6)
    assert list(fresh["lengths"]) == [40, 40]
    out = tmp_path / "v.npz"
    assert main(["--out", str(out), "--demos", "1", "--samples", "25"]) == 0
    assert "wrote" in capsys.readouterr().out
    small = load_panda_v(out)
    assert small.n_demos == 1 and len(small.positions[0]) == 25


def test_failed_ik_is_a_clear_error(ik):
    with pytest.raises(NCDSError, match="inverse kinematics failed for far away"):
        ik.solve(np.array([1.5, 0.0, 0.03]), 0.0, np.asarray(HOME_Q[:7]), "far away")
    with pytest.raises(NCDSError, match="samples"):
        make_panda_v(samples=3)


def test_missing_or_corrupt_file(tmp_path):
    with pytest.raises(NCDSError, match=r"nope\.npz.*no such dataset file.*python -m ncds_drake.systems.generators.panda_v"):
        load_panda_v(tmp_path / "nope.npz")
    bad = tmp_path / "bad.npz"
    bad.write_bytes(default_path().read_bytes()[:5000])          # truncated
    with pytest.raises(NCDSError, match=r"bad\.npz.*not a readable npz.*regenerate"):
        load_panda_v(bad)
    foreign = tmp_path / "foreign.npz"
    np.savez(foreign, q=np.zeros((3, 7)))
    with pytest.raises(NCDSError, match="not a Panda V dataset"):
        panda_v_tcp(foreign)
    broken = tmp_path / "broken.npz"
    d = dict(read_panda_v())
    d["qdot"] = d["qdot"][:-1]
    np.savez(broken, **d)
    with pytest.raises(NCDSError, match="inconsistent shapes"):
        load_panda_v(broken)
    assert zipfile.is_zipfile(default_path())


# The controller --------------------------------------------------------------------------

def _closed_loop(q0, v_des, duration, gains=JointVelocityGains()):
    builder = DiagramBuilder()
    plant, _ = AddMultibodyPlantSceneGraph(builder, DT)
    add_panda(plant)
    add_table(plant)
    plant.Finalize()
    ctrl = builder.AddSystem(JointVelocityController(plant, gains))
    src = builder.AddSystem(ConstantVectorSource(np.asarray(v_des, dtype=float)))
    builder.Connect(plant.get_state_output_port(), ctrl.GetInputPort("plant_state"))
    builder.Connect(src.get_output_port(), ctrl.GetInputPort("desired_velocity"))
    builder.Connect(ctrl.GetOutputPort("torque"), plant.get_actuation_input_port())
    state_log = builder.AddSystem(VectorLogSink(plant.num_multibody_states(), DT))
    sat_log = builder.AddSystem(VectorLogSink(1, DT))
    builder.Connect(plant.get_state_output_port(), state_log.get_input_port())
    builder.Connect(ctrl.GetOutputPort("saturated"), sat_log.get_input_port())
    simulator = Simulator(builder.Build())
    root = simulator.get_mutable_context()
    q = np.zeros(plant.num_positions())
    q[:7] = q0
    plant.SetPositions(plant.GetMyMutableContextFromRoot(root), q)
    simulator.AdvanceTo(duration)
    log = state_log.FindLog(root)
    x = log.data().T
    return log.sample_times(), x[:, :9], x[:, 9:], sat_log.FindLog(root).data().ravel()


def test_controller_tracks_a_constant_joint_velocity(data):
    v_des = np.array([0.2, -0.15, 0.1, 0.25, -0.3, 0.2, 0.4])
    t, q, v, saturated = _closed_loop(data.target, v_des, 0.5)
    late = t > 0.15                                     # 1/K_v = 25 ms: six time constants
    assert np.abs(v[late, :7] - v_des).max() < 2e-3
    assert np.abs(v[0, :7]).max() < 1e-6 and not saturated.any()
    np.testing.assert_allclose(q[-1, :7] - q[0, :7], v_des * 0.5, atol=0.03)   # it really moved
    assert np.abs(q[:, 7:]).max() < 1e-3                # fingers held closed


def test_a_step_beyond_the_effort_limits_scales_every_joint_alike(data):
    """From rest, a step to 80 % of the velocity limits needs more than the wrist's 12 N·m:
    the accelerations are scaled down together (q̈ = α K_v (q̇_des − q̇)), so every joint is at
    the same share of its desired velocity at every step and none overshoots it (clipping the
    wrist alone let the others drive it past its limit)."""
    v_des = 0.8 * np.array([2.175] * 4 + [2.61] * 3) * np.r_[1, -1, 1, -1, 1, -1, 1]
    t, q, v, saturated = _closed_loop(data.target, v_des, 0.2)
    share = v[:, :7] / v_des
    assert saturated[:5].all() and not saturated[-20:].any()
    assert share.max() < 1.0 + 2e-3 and share[-1].min() > 0.99
    assert np.ptp(share, axis=1).max() < 0.02


def test_controller_holds_the_arm_still_against_gravity(data):
    for q0 in (data.target, data.positions[3][0]):
        t, q, v, saturated = _closed_loop(q0, np.zeros(7), 1.0)
        assert np.abs(q[:, :7] - q0).max() < 1e-4 and np.abs(v[:, :7]).max() < 1e-3
        assert not saturated.any()


def test_controller_rejects_bad_input(data):
    with pytest.raises(RuntimeError, match="'desired_velocity' holds NaN"):
        _closed_loop(data.target, np.r_[np.nan, np.zeros(6)], 0.01)
    plant = MultibodyPlant(DT)
    add_panda(plant)
    with pytest.raises(NCDSError, match="finalized"):
        JointVelocityController(plant)
    for bad in (dict(velocity_gain=0.0), dict(velocity_gain=(1.0, 2.0)), dict(velocity_gain=np.inf),
                dict(finger_damping=-1.0)):
        with pytest.raises(NCDSError, match="JointVelocityGains"):
            JointVelocityGains(**bad)
    assert JointVelocityGains(velocity_gain=20.0).K_v.shape == (7,)


# The station -----------------------------------------------------------------------------

def joint_scenario(**kw) -> Scenario:
    return Scenario(**{"name": "joint_space", "space": Joint(), **kw})


def test_trained_skill_drives_the_arm_toward_the_target(joint_skill):
    result = simulate("joint_space", joint_skill, duration=2.0)
    joints, tcp = np.array(result["joint_path"]), np.array(result["tcp_path"])
    assert joints.shape == (len(result["times"]), 7) and tcp.shape == (len(result["times"]), 3)
    assert np.all(np.isfinite(joints)) and np.all(np.isfinite(tcp))
    error = np.array(result["joint_error"])
    assert error[-1] < 0.8 * error[0] and np.all(np.diff(error[::20]) < 0)        # shrinking
    mid = len(joints) // 2
    step, v = joints[-1] - joints[mid], joint_skill.velocity(joints[mid])
    assert step @ v / (np.linalg.norm(step) * np.linalg.norm(v)) > 0.8            # along the field
    np.testing.assert_allclose(result["final_joint_error_rad"], error[-1], rtol=0.05)
    assert result["final_tcp_error_mm"] > 0 and np.isfinite(result["path_paper_dtwd_mm"])
    assert result["control_steps"] == 2001 and result["saturated_steps"] == 0


def test_a_skill_kind_of_ones_own_runs_and_follows_its_ode(data):
    """A linear field q̇ = −k (q − q*): with the controller's q̈ = K_v (q̇_des − q̇) each joint
    error obeys e'' + K_v e' + K_v k e = 0 from rest, and so does its norm."""
    skill = LinearJointSkill(data, k=1.0)
    K_v = JointVelocityGains().K_v[0]
    result = simulate(joint_scenario(start_demo=2, duration=1.0), skill)
    e, t = np.array(result["joint_error"]), np.array(result["times"])
    slow, fast = sorted(np.roots([1.0, K_v, K_v * skill.k]), key=abs)
    expected = e[0] * (fast * np.exp(slow * t) - slow * np.exp(fast * t)) / (fast - slow)
    np.testing.assert_allclose(e, expected, rtol=0.01)
    # The field's step from rest briefly asks the wrist for more than its 12 N·m: reported.
    assert 0 < result["saturated_steps"] < 50 and result["final_tcp_error_mm"] > 10.0


def test_start_offset_moves_the_start(data):
    from ncds_drake.systems import build_station
    offset = np.r_[0.1, np.zeros(6)]
    station = build_station(joint_scenario(start_offset=offset.tolist()), LinearJointSkill(data))
    np.testing.assert_allclose(station.q0[:7], data.positions[0][0] + offset)
    np.testing.assert_allclose(station.q0[7:], 0.0)


@pytest.mark.parametrize("kwargs, match", [
    (dict(start_demo=7), "start_demo must be"),
    (dict(start_offset=[0.0, 0.0, 0.0]), "start_offset must have the skill's 7"),
    (dict(start_offset=[np.nan] + [0.0] * 6), "start_offset must be finite"),
    (dict(start_offset=[0, 0, 0, 5.0, 0, 0, 0]), "panda_joint4 .* outside its limits"),
    (dict(duration=0.0), "duration"),
    (dict(latent_field_rate=0.0), "latent_field_rate"),
])
def test_station_rejects_bad_arguments(data, kwargs, match):
    with pytest.raises(NCDSError, match=match):
        simulate(joint_scenario(**kwargs), LinearJointSkill(data), 0.1)


def test_station_rejects_what_is_not_a_joint_skill(data, line_skill):
    with pytest.raises(NCDSError, match="7 arm joints .* D=2"):
        simulate("joint_space", line_skill, 0.1)
    with pytest.raises(NCDSError, match="duration"):
        simulate("joint_space", LinearJointSkill(data), duration=-1.0)


def test_meshcat_replay(data, tmp_path):
    # k = 1 keeps q̇ = −k (q − q*) within the joints' velocity limits from the scenario's start
    # (k = 1.5 asks joint 7 for 2.85 rad/s, beyond its 2.61: the controller would scale it down).
    result = simulate(load_scenario("joint_space"), LinearJointSkill(data, k=1.0), 0.3, html=tmp_path / "joint.html",
                      meshcat=Meshcat(port=0))
    html = (tmp_path / "joint.html").read_text()
    blobs = re.findall(r"octet-binary;base64,([A-Za-z0-9+/=]+)\"", html)
    commands = b"".join(base64.b64decode(b) for b in blobs)
    assert b"set_animation" in commands and b"/ncds/demos/6" in commands and b"/ncds/trace/0" in commands
    assert result["html"].endswith("joint.html")
