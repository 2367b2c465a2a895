"""A user's own demonstrations: the three file layouts, the preparation steps against
hand-computed expectations, quaternions, Drake logs, and every bad input (one line, exit 1,
no skill file)."""

import subprocess
import sys

import h5py
import numpy as np
import pytest
from scipy.signal import savgol_filter

from ncds_drake.cli import main
from ncds_drake.data import (
    dataset_from_logs,
    load_dataset,
    load_demonstrations,
    load_lasa,
    write_demonstrations,
)
from ncds_drake.data.lasa import raw_demos
from ncds_drake.errors import NCDSError
from ncds_drake.latent.lie import quat_exp, quat_to_matrix, so3_left_jacobian, so3_log
from ncds_drake.skills import load_skill

SMALL = ["--hidden", "16,16", "--epochs", "3", "--subsample", "20", "--quiet"]
LASA_OPTIONS = dict(drop_first=10, end_speed=0.0)      # LASA's own preprocessing
quiet = dict(log=lambda line: None)


# ---------------------------------------------------------------------------- writers of the layouts
def write_csv(path, header, table):
    """A CSV file: the header, then one row of ``table`` per line, with full precision."""
    lines = [",".join(header)] + [",".join("%.17g" % c for c in row) for row in table]
    path.write_text("\n".join(lines) + "\n")
    return path


def write_csv_folder(folder, demos):
    """One CSV per demo (t, x, y, v_x, v_y)."""
    folder.mkdir(parents=True, exist_ok=True)
    for k, (x, v, t) in enumerate(demos):
        write_csv(folder / f"demo_{k:02d}.csv", ("t", "x", "y", "v_x", "v_y"), np.column_stack([t, x, v]))
    return folder


def write_h5(path, demos, key="pos", with_times=True, with_velocities=True):
    """robomimic's data/demo_k/obs/KEY, with our additions t and v/KEY."""
    with h5py.File(path, "w") as f:
        data = f.create_group("data")
        data.attrs["units"] = "mm"
        for k, (x, v, t) in enumerate(demos):
            g = data.create_group(f"demo_{k}")
            g.create_dataset(f"obs/{key}", data=x)
            g.create_dataset("obs/gripper", data=np.zeros(len(x)))
            if with_velocities:
                g.create_dataset(f"v/{key}", data=v)
            if with_times:
                g.create_dataset("t", data=t)
    return path


@pytest.fixture(scope="module")
def angle_raw():
    """The 7 LASA Angle demos as recorded (positions, velocities, times)."""
    return raw_demos("Angle")


@pytest.fixture(scope="module")
def angle():
    return load_lasa("Angle")


def assert_same_dataset(ds, ref):
    assert ds.n_demos == ref.n_demos and ds.dim == ref.dim
    np.testing.assert_array_equal(ds.target, ref.target)
    for a, b in zip(ds.positions + ds.velocities + ds.times, ref.positions + ref.velocities + ref.times):
        np.testing.assert_array_equal(a, b)


# ---------------------------------------------------------------------------- the layouts round-trip
def test_npz_round_trip_is_lasa_bit_for_bit(tmp_path, angle_raw, angle):
    path = write_demonstrations(tmp_path / "angle.npz", [d[0] for d in angle_raw], [d[2] for d in angle_raw],
                                velocities=[d[1] for d in angle_raw], columns=["x", "y"], units="mm")
    ds = load_demonstrations(path, **LASA_OPTIONS, **quiet)
    assert_same_dataset(ds, angle)
    assert ds.units == "mm" and ds.name == f"file:{path}"
    assert_same_dataset(load_dataset(f"file:{path}", drop_first=10, end_speed=0.0, **quiet), angle)


def test_csv_folder_round_trip_is_lasa_bit_for_bit(tmp_path, angle_raw, angle):
    folder = write_csv_folder(tmp_path / "angle", angle_raw)
    ds = load_demonstrations(folder, units="mm", **LASA_OPTIONS, **quiet)
    assert_same_dataset(ds, angle)


def test_h5_round_trip_is_lasa_bit_for_bit(tmp_path, angle_raw, angle):
    path = write_h5(tmp_path / "angle.hdf5", angle_raw)
    ds = load_demonstrations(path, obs="pos", **LASA_OPTIONS, **quiet)
    assert_same_dataset(ds, angle)
    assert ds.units == "mm"
    # the key's name stands for its columns pos[0], pos[1]
    assert_same_dataset(load_demonstrations(path, obs="pos,gripper", columns="pos", **LASA_OPTIONS, **quiet), angle)


def test_csv_columns_in_any_order_t_anywhere_and_one_file(tmp_path, angle_raw):
    x, v, t = angle_raw[0]
    a = write_csv_folder(tmp_path / "a", [angle_raw[0]])
    b = write_csv(tmp_path / "b.csv", ("v_y", "x", "t", "y", "v_x"), np.column_stack([v[:, 1], x[:, 0], t, x[:, 1],
                                                                                       v[:, 0]]))
    assert_same_dataset(load_demonstrations(b, **quiet), load_demonstrations(a, **quiet))


def test_times_from_dt_or_the_rate(tmp_path):
    x = np.linspace([1.0, 2.0], [0.0, 0.0], 50)
    np.savez(tmp_path / "dt.npz", demo_0=x, dt=0.1)
    np.savez(tmp_path / "none.npz", demo_0=x)
    opts = dict(still_speed=0.0, end_speed=0.0, **quiet)
    np.testing.assert_allclose(load_demonstrations(tmp_path / "dt.npz", **opts).times[0], 0.1 * np.arange(50))
    np.testing.assert_allclose(load_demonstrations(tmp_path / "none.npz", rate=20, **opts).times[0], np.arange(50) / 20)
    with pytest.raises(NCDSError, match=r"demo_0 has no times \(expected t_0 or a scalar dt\); give the sample rate"):
        load_demonstrations(tmp_path / "none.npz", **quiet)
    h5 = write_h5(tmp_path / "untimed.h5", [(x, x, None)], with_times=False, with_velocities=False)
    np.testing.assert_allclose(load_demonstrations(h5, obs="pos", rate=20, **opts).times[0], np.arange(50) / 20)
    with pytest.raises(NCDSError, match=r"data/demo_0 has no times \(expected a dataset data/demo_0/t or a dt "
                                        r"attribute on data/demo_0 or data\); give the sample rate \(--rate HZ\)"):
        load_demonstrations(h5, obs="pos", **quiet)
    with h5py.File(h5, "a") as f:
        f["data"].attrs["dt"] = 0.05
    np.testing.assert_allclose(load_demonstrations(h5, obs="pos", **opts).times[0], 0.05 * np.arange(50))


# ---------------------------------------------------------------------------- the steps, by hand
def line_demo(t, slope=2.0, offset=1.0):
    return np.column_stack([slope * t + offset])


def test_resampling_is_linear_on_a_grid_ending_at_the_last_sample(tmp_path):
    t = np.array([0.0, 0.3, 0.35, 0.7, 1.05])
    np.savez(tmp_path / "r.npz", demo_0=line_demo(t), t_0=t)
    ds = load_demonstrations(tmp_path / "r.npz", rate=10, still_speed=0, end_speed=0, **quiet)
    grid = np.array([0.05, 0.15, 0.25, 0.35, 0.45, 0.55, 0.65, 0.75, 0.85, 0.95, 1.05])
    np.testing.assert_allclose(ds.times[0], grid - 0.05, atol=1e-12)
    np.testing.assert_allclose(ds.positions[0][:, 0], 2 * grid + 1, atol=1e-12)
    # finite differences of a line are exact; only the target is at rest
    np.testing.assert_allclose(ds.velocities[0][:-1, 0], 2.0, atol=1e-9)
    assert ds.velocities[0][-1, 0] == 0.0


def test_finite_differences_are_second_order_and_smoothing_keeps_a_quadratic(tmp_path):
    t = np.linspace(0.0, 2.0, 201)
    x = np.column_stack([(t - 2.0) ** 2, 3 * t])
    np.savez(tmp_path / "q.npz", demo_0=x, t_0=t)
    opts = dict(still_speed=0, end_speed=0, **quiet)
    expected = np.column_stack([2 * (t - 2.0), 3 + 0 * t])[:-1]
    for smooth in (None, 7):   # second-order differences and an order-3 filter are exact on a quadratic
        ds = load_demonstrations(tmp_path / "q.npz", smooth=smooth, **opts)
        np.testing.assert_allclose(ds.velocities[0][:-1], expected, atol=1e-9)
    noisy = x + 1e-3 * np.random.default_rng(0).standard_normal(x.shape)
    np.savez(tmp_path / "n.npz", demo_0=noisy, t_0=t)
    raw = load_demonstrations(tmp_path / "n.npz", **opts)
    smooth = load_demonstrations(tmp_path / "n.npz", smooth=21, **opts)
    filtered = savgol_filter(noisy, 21, 3, axis=0)        # the states are filtered, then differenced
    np.testing.assert_allclose(smooth.positions[0], filtered - filtered[-1] + smooth.target, atol=1e-12)
    rms = lambda ds: np.sqrt(np.mean((ds.velocities[0][:-1] - expected) ** 2))  # noqa: E731
    assert rms(smooth) < rms(raw) / 5                       # measured: 7x less noise


def test_trimming_the_still_start_and_end_keeps_the_arrival_sample(tmp_path):
    speed = np.array([0.0, 0.0, 0.005, 1.0, 2.0, 2.0, 1.0, 0.5, 0.01, 0.0, 0.0, 0.0])
    t = np.arange(len(speed)) * 0.1
    x = np.column_stack([np.cumsum(speed) * 0.1, np.zeros_like(t)])
    v = np.column_stack([speed, np.zeros_like(t)])
    np.savez(tmp_path / "s.npz", demo_0=x, v_0=v, t_0=t)
    lines = []
    ds = load_demonstrations(tmp_path / "s.npz", log=lines.append)   # 1% of the peak 2.0: below 0.02
    # start: samples 0-2 are still; end: 8-11 are still, 8 (where it arrived) is kept
    np.testing.assert_array_equal(ds.positions[0], x[3:9])
    np.testing.assert_array_equal(ds.velocities[0][:-1], v[3:8])
    np.testing.assert_allclose(ds.times[0], t[3:9] - t[3])
    assert ds.velocities[0][-1, 0] == 0.0
    assert "data: trimmed still start (speed < 1% of peak): 3 samples per demo" in lines
    assert "data: trimmed still end (speed < 1% of peak; the arrival sample kept): 3 samples per demo" in lines
    dropped = load_demonstrations(tmp_path / "s.npz", drop_first=4, **quiet)
    np.testing.assert_array_equal(dropped.positions[0], x[4:9])


def test_alignment_translates_each_demo_to_the_mean_end_point(tmp_path):
    t = np.linspace(0.0, 1.0, 11)
    ends = np.array([[0.0, 0.0], [0.02, 0.0], [-0.02, 0.03]])
    starts = np.array([[1.0, 1.0], [-1.0, 1.0], [0.0, -1.0]])
    demos = [np.outer(1 - t, a) + np.outer(t, b) for a, b in zip(starts, ends)]
    path = write_demonstrations(tmp_path / "a.npz", demos, [t] * 3)
    ds = load_demonstrations(path, still_speed=0, end_speed=0, **quiet)
    target = ends.mean(axis=0)
    np.testing.assert_allclose(ds.target, target)
    for p, x, end in zip(ds.positions, demos, ends):
        np.testing.assert_allclose(p, x + (target - end), atol=1e-15)
    # the extent is the diagonal 2√2 of the box [-1, 1]²; demo 2 ends farthest from the target
    far = float(np.linalg.norm(ends[2] - target))
    tol = far / (2 * np.sqrt(2)) * 0.99
    with pytest.raises(NCDSError, match=rf"demo_2: ends {far:.4g} unitless from the demos' mean end point, "
                                        rf"beyond the tolerance {tol * 2 * np.sqrt(2):.4g}"):
        load_demonstrations(path, still_speed=0, end_speed=0, align_tolerance=tol, **quiet)


def test_every_step_prints_one_data_line(tmp_path, angle_raw):
    path = write_demonstrations(tmp_path / "a.npz", [d[0] for d in angle_raw], [d[2] for d in angle_raw],
                                columns=["x", "y"], units="mm")
    lines = []
    load_demonstrations(path, rate=100, smooth=9, drop_first=2, log=lines.append)
    assert all(line.startswith("data: ") and "\n" not in line for line in lines)
    for start in ("data: 7 demos from", "data: state x,y (D=2)", "data: resampled to 100 Hz",
                  "data: velocities by second-order finite differences of the states smoothed by Savitzky–Golay "
                  "(window 9, order 3)", "data: dropped the first 2 samples", "data: trimmed still start",
                  "data: trimmed still end", "data: end points aligned", "data: 7 demos,"):
        assert sum(line.startswith(start) for line in lines) == 1, start


# ---------------------------------------------------------------------------- orientations
def smooth_rotations(n=60, seed=1):
    """Rotation vectors along a smooth path inside the π-ball, and their rates."""
    s = np.linspace(0, 1, n)[:, None]
    r = np.hstack([0.3 + 0.8 * s, -0.5 * np.sin(3 * s), 1.2 * s ** 2])
    r_dot = np.hstack([0.8 + 0 * s, -1.5 * np.cos(3 * s), 2.4 * s])
    return s[:, 0], r, r_dot


def test_quaternion_sign_flips_give_the_same_rotation_vectors(tmp_path):
    t, r, _ = smooth_rotations()
    q = quat_exp(r)
    flips = np.random.default_rng(3).choice([-1.0, 1.0], size=(len(q), 1))
    for name, quats in (("plain", q), ("flipped", q * flips), ("negated", -q)):
        np.savez(tmp_path / f"{name}.npz", demo_0=quats, t_0=t, columns=np.array(["qw", "qx", "qy", "qz"]))
    opts = dict(quaternion_columns="qw,qx,qy,qz", quaternion_order="wxyz", still_speed=0, end_speed=0, **quiet)
    plain = load_demonstrations(tmp_path / "plain.npz", **opts)
    assert plain.orientation == (0,)
    np.testing.assert_allclose(plain.positions[0], r, atol=1e-12)
    for name in ("flipped", "negated"):
        other = load_demonstrations(tmp_path / f"{name}.npz", **opts)
        np.testing.assert_allclose(other.positions[0], plain.positions[0], atol=1e-15)
        np.testing.assert_allclose(other.velocities[0], plain.velocities[0], atol=1e-12)


def quaternion_rates(r, r_dot):
    """q̇ = ½ ω ⊗ q (spatial ω = J_l(r) ṙ), the rates a recorder would log."""
    q = quat_exp(r)
    omega = np.einsum("nij,nj->ni", so3_left_jacobian(r), r_dot)
    w, u = q[:, :1], q[:, 1:]
    return q, 0.5 * np.hstack([-np.sum(omega * u, axis=1, keepdims=True), w * omega + np.cross(omega, u)])


def test_the_pose_set_as_xyzw_quaternions_with_random_signs_is_the_bundled_set(tmp_path, pose_data):
    rng = np.random.default_rng(0)
    states, rates, times = [], [], []
    for p, v, t in zip(pose_data.positions, pose_data.velocities, pose_data.times):
        q, q_dot = quaternion_rates(p[:, 3:], v[:, 3:])
        sign = rng.choice([-1.0, 1.0], size=(len(q), 1))
        states.append(np.hstack([p[:, :3], (sign * q)[:, [1, 2, 3, 0]]]))
        rates.append(np.hstack([v[:, :3], (sign * q_dot)[:, [1, 2, 3, 0]]]))
        times.append(t)
    folder = tmp_path / "pose"
    folder.mkdir()
    header = ["t", "x", "y", "z", "qx", "qy", "qz", "qw", "v_x", "v_y", "v_z", "v_qx", "v_qy", "v_qz", "v_qw"]
    for k, (x, v, t) in enumerate(zip(states, rates, times)):
        write_csv(folder / f"{k}.csv", header, np.column_stack([t, x, v]))
    ds = load_demonstrations(folder, quaternion_columns="qx,qy,qz,qw", quaternion_order="xyzw", units="m, rad",
                             still_speed=0, end_speed=0, **quiet)
    assert ds.orientation == pose_data.orientation == (3,) and ds.dim == 6
    np.testing.assert_array_equal(ds.target, pose_data.target)
    for a, b in zip(ds.positions, pose_data.positions):
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-12)
    for a, b in zip(ds.velocities, pose_data.velocities):      # ṙ = J_l(r)⁻¹ ω from the quaternion rates
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-12)


def test_quaternion_through_a_rotation_by_pi_is_refused(tmp_path):
    angle = np.linspace(2.6, 3.6, 30)                  # about x, through π
    q = np.column_stack([np.cos(angle / 2), np.sin(angle / 2), 0 * angle, 0 * angle])
    np.savez(tmp_path / "pi.npz", demo_0=q, dt=0.1)
    with pytest.raises(NCDSError, match=r"demo_0 row 16: the orientation x0,x1,x2,x3 passes through a rotation by π"):
        load_demonstrations(tmp_path / "pi.npz", quaternion_columns="x0,x1,x2,x3", quaternion_order="wxyz", **quiet)
    # the same rotations as matrices: so3_log is the first-cover chart the quaternion path must agree with
    r = so3_log(quat_to_matrix(q[:15]))
    np.savez(tmp_path / "half.npz", demo_0=q[:15], dt=0.1)
    ds = load_demonstrations(tmp_path / "half.npz", quaternion_columns="x0,x1,x2,x3", quaternion_order="wxyz",
                             still_speed=0, end_speed=0, align_tolerance=None, **quiet)
    np.testing.assert_allclose(ds.positions[0], r, atol=1e-12)


def test_rotation_columns_are_marked_and_checked(tmp_path):
    t, r, r_dot = smooth_rotations()
    x = np.hstack([np.outer(1 - t, [1.0, 2.0]), r])
    path = write_demonstrations(tmp_path / "r.npz", [x], [t], columns=["a", "b", "rx", "ry", "rz"],
                                rotation_columns=[2])
    assert load_demonstrations(path, **quiet).orientation == (2,)
    assert load_demonstrations(path, columns="rx,ry,rz,a", **quiet).orientation == (0,)
    plain = write_demonstrations(tmp_path / "p.npz", [x], [t], columns=["a", "b", "rx", "ry", "rz"])
    assert load_demonstrations(plain, rotation_columns="rx,ry,rz", columns="a", **quiet).orientation == (1,)


# ---------------------------------------------------------------------------- Drake logs
def simulate_logs(starts, target=(1.0, 2.0), k=2.0, duration=2.0, period=0.01, with_velocity=False):
    """A first-order LinearSystem ẋ = k (x* − x) driven by a constant source x*, logged by
    LogVectorOutput: one real VectorLog per start. With ``with_velocity`` it outputs [x; ẋ]."""
    from pydrake.all import ConstantVectorSource, DiagramBuilder, LinearSystem, LogVectorOutput, Simulator
    A, B = -k * np.eye(2), k * np.eye(2)
    C, D = np.eye(2), np.zeros((2, 2))
    if with_velocity:
        C, D = np.vstack([C, A]), np.vstack([D, B])
    logs = []
    for x0 in starts:
        builder = DiagramBuilder()
        plant = builder.AddSystem(LinearSystem(A, B, C, D))
        source = builder.AddSystem(ConstantVectorSource(np.asarray(target)))
        builder.Connect(source.get_output_port(), plant.get_input_port())
        logger = LogVectorOutput(plant.get_output_port(), builder, period)
        simulator = Simulator(builder.Build())
        plant.GetMyMutableContextFromRoot(simulator.get_mutable_context()).SetContinuousState(x0)
        simulator.AdvanceTo(duration)
        logs.append(logger.FindLog(simulator.get_context()))
    return logs


STARTS = [(3.0, 0.0), (-1.0, 4.0), (0.5, -1.5)]


def test_dataset_from_drake_vector_logs():
    logs = simulate_logs(STARTS)
    ds = dataset_from_logs(logs, columns="x,y", units="m", still_speed=0, end_speed=0, **quiet)
    assert ds.n_demos == 3 and ds.dim == 2 and ds.units == "m" and ds.name == "drake-logs"
    target = np.mean([log.data()[:, -1] for log in logs], axis=0)
    np.testing.assert_allclose(target, [1.0, 2.0], atol=0.02 * 3)
    for p, v, t, log, x0 in zip(ds.positions, ds.velocities, ds.times, logs, STARTS):
        x = log.data().T
        np.testing.assert_allclose(p, x + (target - x[-1]), atol=1e-12)
        np.testing.assert_allclose(t, log.sample_times())
        exact = 2.0 * (np.array([1.0, 2.0]) - x)          # ẋ = k (x* − x)
        assert np.abs(v[1:-1] - exact[1:-1]).max() < 1e-3 * np.abs(exact).max()
    pairs = dataset_from_logs([(log.sample_times(), log.data().T) for log in logs], columns="x,y", units="m",
                              still_speed=0, end_speed=0, **quiet)
    for a, b in zip(pairs.positions + pairs.velocities, ds.positions + ds.velocities):
        np.testing.assert_array_equal(a, b)


def test_logged_velocities_named_v_are_used_as_given():
    logs = simulate_logs(STARTS[:2], with_velocity=True)
    ds = dataset_from_logs(logs, columns="x,y,v_x,v_y", end_speed=0, **quiet)
    assert ds.dim == 2
    for v, log in zip(ds.velocities, logs):
        logged = log.data().T[:, 2:]
        start = len(logged) - len(v)
        np.testing.assert_array_equal(v[:-1], logged[start:-1])
    only_x = dataset_from_logs(logs, columns="x,y,v_x,v_y", select="x", end_speed=0, **quiet)
    assert only_x.dim == 1


# ---------------------------------------------------------------------------- bad input
def _npz(path, **arrays):
    np.savez(path, **arrays)
    return path


def _csv(path, text):
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)
    return path.parent


LINE = np.linspace([1.0, 1.0], [0.0, 0.0], 20)
T20 = np.linspace(0.0, 1.0, 20)


def bad_inputs(tmp):
    """(name, --data path, extra options, expected error text) for each bad input."""
    nan = LINE.copy()
    nan[5, 1] = np.nan
    t_back = T20.copy()
    t_back[7] = t_back[6]
    far = [LINE, LINE, LINE + [0.0, 0.5]]
    quats = np.column_stack([np.ones(20), np.zeros((20, 3))])
    quats[4] *= 1.2
    big = np.column_stack([np.linspace(3.3, 0.0, 20), np.zeros((20, 2))])
    yield "ragged csv", _csv(tmp / "ragged" / "a.csv", "t,x,y\n0,1,1\n0.1,0.5\n0.2,0,0\n"), [], \
        "a.csv line 3: 2 fields, the header names 3 (t,x,y)"
    yield "empty demo", _csv(tmp / "empty" / "a.csv", "t,x,y\n"), [], "a.csv has no sample(s)"
    yield "one sample", _npz(tmp / "one.npz", demo_0=LINE[:1], dt=0.1), [], \
        "one.npz: demo_0 has 1 sample(s); a demonstration needs at least 2"
    yield "nan", _npz(tmp / "nan.npz", demo_0=nan, t_0=T20), [], "nan.npz: demo_0 row 5, column x1: nan"
    yield "inf in csv", _csv(tmp / "inf" / "a.csv", "t,x\n0,1\n0.1,inf\n0.2,0\n"), [], "a.csv line 3, column x: inf"
    yield "times back", _npz(tmp / "back.npz", demo_0=LINE, t_0=t_back), [], \
        "back.npz: demo_0 row 7: time 0.315789474 does not increase from 0.315789474"
    yield "no such column", _npz(tmp / "col.npz", demo_0=LINE, dt=0.1), ["--columns", "x0,z"], \
        "col.npz: no column 'z' (in the columns); the state columns are: x0, x1"
    yield "not unit", _npz(tmp / "quat.npz", demo_0=quats, dt=0.1), \
        ["--quaternion-columns", "x0,x1,x2,x3", "--quaternion-order", "wxyz"], \
        "quat.npz: demo_0 row 4: the quaternion x0,x1,x2,x3 has norm 1.2, expected a unit quaternion"
    yield "no order", _npz(tmp / "order.npz", demo_0=quats, dt=0.1), ["--quaternion-columns", "x0,x1,x2,x3"], \
        "quaternion columns need their order stated"
    yield "ending far apart", _npz(tmp / "far.npz", demo_0=far[0], demo_1=far[1], demo_2=far[2], dt=0.1), [], \
        "far.npz', demo_2: ends 0.3333 unitless from the demos' mean end point, beyond the tolerance 0.09014 (5% of " \
        "their extent 1.803)"
    yield "h5 without the key", write_h5(tmp / "k.h5", [(LINE, LINE, T20)]), ["--obs", "eef_pos"], \
        "k.h5: data/demo_0/obs has no key 'eef_pos'; it has: gripper, pos"
    yield "h5 key not chosen", write_h5(tmp / "k2.h5", [(LINE, LINE, T20)]), [], \
        "choose the observation key (--obs KEY, comma-separated for several); data/demo_0/obs has: gripper, pos"
    yield "state sizes", _npz(tmp / "sizes.npz", demo_0=LINE, demo_1=np.hstack([LINE, LINE[:, :1]]), dt=0.1), [], \
        "sizes.npz: demo_1 has 3 columns, demo_0 has 2; every demonstration needs the same state size"
    _csv(tmp / "differ" / "a.csv", "t,x,y\n0,1,1\n0.1,0,0\n")
    yield "csv columns differ", _csv(tmp / "differ" / "b.csv", "t,x,z\n0,1,1\n0.1,0,0\n"), [], \
        "b.csv: columns t,x,z differ from a.csv's t,x,y"
    yield "unknown format", _csv(tmp / "fmt" / "demos.txt", "1 2 3") / "demos.txt", [], \
        "demos.txt: unknown demonstration format '.txt'; expected .npz, .h5 (robomimic), a .csv file"
    yield "missing file", tmp / "missing.npz", [], "missing.npz: no such file or folder"
    yield "rotation > pi", _npz(tmp / "rot.npz", demo_0=big, dt=0.1), ["--rotation-columns", "x0,x1,x2"], \
        "rot.npz: demo_0 row 0: the rotation vector x0,x1,x2 has norm 3.3 > π"
    yield "partial velocities", _csv(tmp / "vel" / "a.csv", "t,x,y,v_x\n0,1,1,1\n0.1,0,0,1\n"), [], \
        "velocities are given for x but not for y"
    yield "unknown npz array", _npz(tmp / "typo.npz", demo_0=LINE, t0=T20), [], \
        "typo.npz: unexpected array 't0'; expected demo_k, t_k, v_k"
    yield "numbers for a header", _csv(tmp / "nohead" / "a.csv", "0,1,1\n0.1,0,0\n"), [], \
        "a.csv: the first line must name the columns"
    yield "not a number", _csv(tmp / "text" / "a.csv", "t,x\n0,1\n0.1,abc\n"), [], \
        "a.csv line 3, column x: 'abc' is not a number"


@pytest.fixture(scope="module")
def bad_cases(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("bad")
    return {name: (path, extra, match) for name, path, extra, match in bad_inputs(tmp)}


BAD = ["ragged csv", "empty demo", "one sample", "nan", "inf in csv", "times back", "no such column", "not unit",
       "no order", "ending far apart", "h5 without the key", "h5 key not chosen", "state sizes", "csv columns differ",
       "unknown format", "missing file", "rotation > pi", "partial velocities", "unknown npz array",
       "numbers for a header", "not a number"]


def test_every_bad_input_is_tested(bad_cases):
    assert sorted(bad_cases) == sorted(BAD)


@pytest.mark.parametrize("name", BAD)
def test_bad_input_is_one_line_and_writes_no_skill(name, bad_cases, tmp_path, capsys):
    path, extra, match = bad_cases[name]
    out = tmp_path / "out.skill"
    assert main(["train", "--data", f"file:{path}", *extra, "--out", str(out), *SMALL]) == 1
    err = capsys.readouterr().err
    assert err.startswith("ncds-drake train: error: ") and err.count("\n") == 1, err
    assert match in err, err
    assert not out.exists()


def test_file_options_with_a_bundled_dataset(tmp_path, capsys):
    out = tmp_path / "out.skill"
    assert main(["train", "--data", "lasa:Angle", "--columns", "x", "--rate", "50", "--out", str(out), *SMALL]) == 1
    err = capsys.readouterr().err
    assert err == ("ncds-drake train: error: --columns, --rate: for --data file:PATH only, not for the bundled "
                   "dataset 'lasa:Angle'\n")
    assert not out.exists()
    with pytest.raises(NCDSError, match="the file options columns apply to file:PATH datasets"):
        load_dataset("lasa:Angle", columns="x")


def test_a_bad_file_exits_1_without_a_traceback(tmp_path):
    bad = _npz(tmp_path / "nan.npz", demo_0=np.full((5, 2), np.inf), dt=0.1)
    r = subprocess.run([sys.executable, "-m", "ncds_drake.cli", "train", "--data", f"file:{bad}",
                        "--out", str(tmp_path / "x.skill")], capture_output=True, text=True)
    assert r.returncode == 1 and "Traceback" not in r.stderr and r.stderr.count("\n") == 1
    assert "nan.npz: demo_0 row 0, column x0: inf (expected finite numbers)" in r.stderr
    assert not (tmp_path / "x.skill").exists()


def test_train_on_a_file_from_the_command_line(tmp_path, angle_raw, capsys):
    folder = write_csv_folder(tmp_path / "angle", angle_raw)
    out = tmp_path / "angle.skill"
    assert main(["train", "--data", f"file:{folder}", "--units", "mm", "--rate", "100", "--out", str(out),
                 *SMALL]) == 0
    stdout = capsys.readouterr().out
    assert "data: resampled to 100 Hz" in stdout and f"-> {out}" in stdout
    skill = load_skill(out)
    assert skill.dim == 2 and skill.units == "mm"
    assert skill.metadata["drop_first"] == 0 and skill.metadata["file_options"] == {"rate": 100.0, "units": "mm"}
