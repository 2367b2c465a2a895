"""Metrics on hand-computed cases."""

import numpy as np
import pytest

from ncds_drake.errors import NCDSError
from ncds_drake.evaluation.metrics import (
    DemoRegion,
    contraction_rate,
    contraction_spread,
    dtw_distance,
    enlarge,
    grid_points,
    nearby_distance,
    paper_dtwd,
    time_inside,
)


def test_paper_dtwd_hand_computed():
    a = np.array([[0.0, 0.0], [1.0, 0.0]])
    b = np.array([[0.0, 1.0], [1.0, 1.0], [2.0, 1.0]])
    # a→b: each point of a is 1 away from b; b→a: 1, 1, √2
    expected = 1.0 + (1.0 + 1.0 + np.sqrt(2.0)) / 3.0
    assert paper_dtwd(a, b) == pytest.approx(expected)
    assert paper_dtwd(a, b) == pytest.approx(paper_dtwd(b, a))
    assert paper_dtwd(a, a) == 0.0


def test_paper_dtwd_ignores_timing_dtw_sums_over_the_warping_path():
    path = np.stack([np.linspace(0, 1, 11), np.zeros(11)], axis=1)
    slow = np.concatenate([path[:1].repeat(5, axis=0), path])
    assert paper_dtwd(path, slow) == 0.0 and dtw_distance(path, slow) == 0.0   # a wait at the start
    shifted, slow_shifted = path + np.array([0.0, 0.5]), slow + np.array([0.0, 0.5])
    # Offset by 0.5: the Chamfer sum of both means stays 2 × 0.5 however long the wait; DTW sums one 0.5 per
    # matched pair, so the 5 waiting samples add 5 × 0.5.
    assert paper_dtwd(path, shifted) == pytest.approx(1.0) == paper_dtwd(path, slow_shifted)
    assert dtw_distance(path, shifted) == pytest.approx(11 * 0.5)
    assert dtw_distance(path, slow_shifted) == pytest.approx(16 * 0.5)


def test_dtw_hand_computed():
    a = np.array([[0.0], [1.0], [2.0]])
    b = np.array([[0.0], [2.0]])
    # best path: (0,0)=0, (1,0 or 1)=1, (2,1)=0 → 1
    assert dtw_distance(a, b) == pytest.approx(1.0)


def test_dimension_mismatch_is_an_error():
    with pytest.raises(NCDSError, match="dimension"):
        paper_dtwd(np.zeros((3, 2)), np.zeros((3, 3)))
    with pytest.raises(NCDSError, match=r"shape \(T, D\)"):
        paper_dtwd(np.zeros(3), np.zeros((3, 1)))


def test_time_inside_square_region():
    square = [np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])]
    region = DemoRegion.from_demos(square, margin=0.0)
    curves = np.array([[[0.5, 0.5], [0.2, 0.8], [2.0, 2.0]],
                       [[3.0, 3.0], [-1.0, 0.5], [0.5, 0.1]]])
    np.testing.assert_array_equal(time_inside(curves, region), [2, 1])
    grown = DemoRegion.from_demos(square, margin=0.6)
    assert grown.contains(np.array([1.5, 0.5]))


def test_region_of_stacked_states_needs_every_pair_inside():
    unit = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
    region = DemoRegion.from_demos([np.hstack([unit, unit + 10])], margin=0.0)
    assert region.contains(np.array([0.5, 0.5, 10.5, 10.5]))
    assert not region.contains(np.array([0.5, 0.5, 0.5, 0.5]))
    with pytest.raises(NCDSError, match="coordinate pairs"):
        DemoRegion.from_demos([np.zeros((4, 3))], margin=0.0)


def test_contraction_rate_and_spread_of_known_matrices():
    J = np.array([[[-1.0, 0.0], [0.0, -3.0]],
                  [[-1.0, 2.0], [-2.0, -1.0]],    # skew part does not count
                  [[0.5, 0.0], [0.0, -1.0]]])
    np.testing.assert_allclose(contraction_rate(J), [-1.0, -1.0, 0.5])
    np.testing.assert_allclose(contraction_spread(J), [2.0, 0.0, 1.5])


def test_nearby_distance():
    a = np.zeros((2, 3, 2))
    b = a.copy()
    b[0, :, 0] = [1.0, 0.5, 0.25]
    b[1, :, 1] = [3.0, 1.0, 0.0]
    np.testing.assert_allclose(nearby_distance(a, b), [2.0, 0.75, 0.125])


def test_grid_points_and_enlarge():
    lo, hi = enlarge([0.0, 0.0], [2.0, 4.0], 0.5)
    np.testing.assert_allclose(lo, [-0.5, -1.0])
    np.testing.assert_allclose(hi, [2.5, 5.0])
    g = grid_points(lo, hi, 100)
    assert g.shape == (100, 2)
    np.testing.assert_allclose(g.min(axis=0), lo)
    np.testing.assert_allclose(g.max(axis=0), hi)
    r = grid_points(np.zeros(5), np.ones(5), 50)
    assert r.shape == (50, 5) and (r >= 0).all() and (r <= 1).all()
