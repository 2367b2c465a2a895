"""The synthetic ``reach`` dataset: demos of the TCP reaching down to a grasp pose."""

import numpy as np
import pytest

from ncds_drake.data import load_dataset
from ncds_drake.data.reach import GRASP_W, MIN_HEIGHT, POSE_CENTRE, SLAB_X, SLAB_Y, TARGET, load_reach
from ncds_drake.errors import NCDSError


@pytest.fixture(scope="module")
def reach():
    return load_reach()


def test_shapes_units_and_target(reach):
    d = reach
    assert d.name == "reach" and d.units == "m, rad" and d.dim == 6
    assert d.n_demos == 6 and d.orientation == (3,)
    np.testing.assert_array_equal(d.target, np.concatenate([GRASP_W - POSE_CENTRE, np.zeros(3)]))
    np.testing.assert_allclose(d.target, [0.10, 0.0, -0.23, 0.0, 0.0, 0.0], atol=1e-15)
    for x, v, t in zip(d.positions, d.velocities, d.times):
        assert x.shape == (400, 6) and t[0] == 0.0 and t[-1] == pytest.approx(4.0)
        np.testing.assert_array_equal(x[-1], d.target)        # exactly the grasp pose
        np.testing.assert_array_equal(v[-1], np.zeros(6))     # at rest there
        np.testing.assert_array_equal(v[0], np.zeros(6))      # and at rest at the start
    starts = np.array([x[0] for x in d.positions])
    assert np.min(np.linalg.norm(starts[:, None] - starts[None], axis=2) + np.eye(6)) > 0.05   # distinct starts
    angles = np.linalg.norm(starts[:, 3:], axis=1)
    assert np.all((angles >= 0.2) & (angles <= 0.5))
    assert len(np.unique(np.round(starts[:, 3:], 6), axis=0)) == 6          # six different orientations


def test_velocities_are_the_time_derivative(reach):
    # np.gradient is second order: it errs by about h²/6·|x'''| inside and h²/3·|x'''| at
    # the two ends (edge_order=2), with h = 4/399 s ≈ 0.01 s; on these paths |x'''| < 0.5
    # m/s³ (and rad/s³), so the error is < 2e-5 (1.6e-5 measured): a tolerance of 1e-4
    # leaves a 5× margin, while a wrong chain-rule factor (a missing ṡ, π or bulge term)
    # errs by a fraction of the peak speed, ~0.2 m/s.
    for x, v, t in zip(reach.positions, reach.velocities, reach.times):
        np.testing.assert_allclose(v, np.gradient(x, t, axis=0, edge_order=2), rtol=0, atol=1e-4)
        assert np.linalg.norm(v[:, :3], axis=1).max() > 0.1


def test_orientations_in_first_cover_and_hand_above_table(reach):
    x, _ = reach.stacked()
    assert np.linalg.norm(x[:, 3:], axis=1).max() < 0.5 < np.pi          # first cover, ‖r‖ < π
    world = x[:, :3] + POSE_CENTRE
    assert world[:, 2].min() >= MIN_HEIGHT == 0.08
    assert SLAB_X[0] <= world[:, 0].min() and world[:, 0].max() <= SLAB_X[1]
    assert SLAB_Y[0] <= world[:, 1].min() and world[:, 1].max() <= SLAB_Y[1]
    for p in reach.positions:                                           # descends onto the grasp point
        assert np.all(np.diff(p[:, 2]) <= 1e-12)
        down = p[-1, :3] - p[-20, :3]
        assert down[2] < -0.8 * np.linalg.norm(down)


def test_demos_pass_the_centre_and_do_not_cross_seen_from_above(reach):
    mids = np.array([p[len(p) // 2, :3] for p in reach.positions])
    centre = mids.mean(axis=0)
    for p in reach.positions:
        assert np.linalg.norm(p[:, :3] - centre, axis=1).min() < 0.08
    # Seen from above (x, y), no two polylines cross; they meet only at the target, whose
    # segments share an end point (a touch, not a strict crossing): the last one is left out.
    def crosses(a, b):
        def side(p, q, r):
            return np.sign((q[..., 0] - p[..., 0]) * (r[..., 1] - p[..., 1])
                           - (q[..., 1] - p[..., 1]) * (r[..., 0] - p[..., 0]))
        a0, a1 = a[:-1, None], a[1:, None]
        b0, b1 = b[None, :-1], b[None, 1:]
        return np.any((side(a0, a1, b0) * side(a0, a1, b1) < 0) & (side(b0, b1, a0) * side(b0, b1, a1) < 0))
    xy = [p[:-1, :2] for p in reach.positions]
    for i in range(len(xy)):
        for j in range(i + 1, len(xy)):
            assert not crosses(xy[i], xy[j]), (i, j)


def test_arguments_and_spec():
    d = load_dataset("reach")
    assert d.name == "reach" and d.n_demos == 6
    np.testing.assert_array_equal(d.positions[0], load_reach().positions[0])   # deterministic
    small = load_reach(n_demos=3, samples=50, duration=2.0)
    assert small.n_demos == 3 and small.positions[0].shape == (50, 6) and small.times[0][-1] == 2.0
    np.testing.assert_array_equal(small.target, TARGET)
    for kwargs, expected in [(dict(n_demos=1), "n_demos must be an integer >= 2"),
                             (dict(n_demos=2.5), "n_demos must be an integer >= 2"),
                             (dict(samples=9), "samples must be an integer >= 10"),
                             (dict(duration=0.0), "duration must be a positive"),
                             (dict(duration=-1.0), "duration must be a positive"),
                             (dict(duration=float("nan")), "duration must be a positive")]:
        with pytest.raises(NCDSError, match=expected):
            load_reach(**kwargs)
    with pytest.raises(NCDSError, match="unknown dataset 'reach:x'.*'reach'"):
        load_dataset("reach:x")
