"""SO(3) and S³ on the first cover, checked against Drake and scipy; the box-to-ball head."""

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from pydrake.common.eigen_geometry import AngleAxis, Quaternion
from pydrake.math import RotationMatrix
from scipy.spatial.transform import Rotation

from ncds_drake.errors import NCDSError
from ncds_drake.latent.lie import (
    ball_to_box,
    box_to_ball,
    check_rotation,
    check_unit_quaternion,
    hat,
    matrix_to_quat,
    orientation_head,
    orientation_head_inverse,
    quat_exp,
    quat_log,
    quat_to_matrix,
    so3_exp,
    so3_left_jacobian,
    so3_left_jacobian_inverse,
    so3_log,
    vee,
)

AXIS = np.array([0.3, -0.5, 0.8]) / np.linalg.norm([0.3, -0.5, 0.8])
ANGLES = [0.0, 1e-9, 1e-4, 0.5, 2.0, np.pi - 1e-3, np.pi - 1e-6, np.pi]


def random_vectors(n, max_angle=np.pi, seed=0):
    rng = np.random.default_rng(seed)
    r = rng.normal(size=(n, 3))
    return r / np.linalg.norm(r, axis=1, keepdims=True) * rng.uniform(0, max_angle, (n, 1))


def drake_R(r) -> np.ndarray:
    angle = np.linalg.norm(r)
    axis = r / angle if angle > 0 else np.array([1.0, 0.0, 0.0])
    return RotationMatrix(AngleAxis(angle, axis)).matrix()


vectors = st.lists(st.floats(-1, 1), min_size=3, max_size=3).map(np.array).filter(
    lambda a: np.linalg.norm(a) > 1e-3)


# ---------------------------------------------------------------------------- SO(3)
@settings(max_examples=200, deadline=None)
@given(direction=vectors, angle=st.floats(0.0, np.pi - 1e-9))
def test_log_inverts_exp_on_the_first_cover(direction, angle):
    r = angle * direction / np.linalg.norm(direction)
    np.testing.assert_allclose(so3_log(so3_exp(r)), r, atol=1e-9)


@pytest.mark.parametrize("angle", ANGLES)
def test_round_trips_at_special_angles(angle):
    r = angle * AXIS
    R = so3_exp(r)
    check_rotation(R, tol=1e-12)
    np.testing.assert_allclose(R, drake_R(r), atol=1e-14)
    np.testing.assert_allclose(R, Rotation.from_rotvec(r).as_matrix(), atol=1e-14)
    np.testing.assert_allclose(so3_log(R), r, atol=1e-12)      # AXIS's largest component is > 0
    np.testing.assert_allclose(so3_exp(so3_log(R)), R, atol=1e-14)
    q = quat_exp(r)
    np.testing.assert_allclose(quat_to_matrix(q), R, atol=1e-14)
    np.testing.assert_allclose(quat_log(q), r, atol=1e-12)
    np.testing.assert_allclose(matrix_to_quat(R), q, atol=1e-12)


@pytest.mark.parametrize("axis", [np.array([0.0, 0.0, 1.0]), -AXIS, np.array([-1.0, 1.0, 0.0]) / np.sqrt(2)])
def test_log_at_pi_picks_one_representative(axis):
    """r and −r (‖r‖ = π) are one rotation: the one with its largest component > 0 is returned."""
    R = so3_exp(np.pi * axis)
    np.testing.assert_allclose(so3_exp(-np.pi * axis), R, atol=1e-14)
    r = so3_log(R)
    j = np.argmax(np.abs(axis))
    np.testing.assert_allclose(r, np.pi * axis * np.sign(axis[j]), atol=1e-12)
    np.testing.assert_allclose(so3_log(so3_exp(-np.pi * axis)), r, atol=1e-12)
    np.testing.assert_allclose(quat_log(matrix_to_quat(R)), r, atol=1e-12)


def test_log_near_pi_keeps_the_sign_from_the_skew_part():
    for eps in (1e-3, 1e-6, 1e-8):
        for s in (1.0, -1.0):
            r = s * (np.pi - eps) * AXIS
            np.testing.assert_allclose(so3_log(so3_exp(r)), r, atol=1e-9)


def test_batches_agree_with_drake_and_scipy():
    r = random_vectors(300)
    R = so3_exp(r)
    assert R.shape == (300, 3, 3)
    for ri, Ri in zip(r[:50], R[:50]):
        np.testing.assert_allclose(Ri, drake_R(ri), atol=1e-14)
        aa = RotationMatrix(Ri).ToAngleAxis()
        np.testing.assert_allclose(so3_log(Ri), aa.angle() * aa.axis(), atol=1e-12)
    np.testing.assert_allclose(R, Rotation.from_rotvec(r).as_matrix(), atol=1e-14)
    np.testing.assert_allclose(so3_log(R), Rotation.from_matrix(R).as_rotvec(), atol=1e-12)
    np.testing.assert_allclose(so3_log(R), r, atol=1e-11)


def test_quaternions_agree_with_drake_and_scipy():
    r = random_vectors(200, seed=1)
    q = quat_exp(r)
    np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-15)
    assert np.all(q[:, 0] >= 0)
    np.testing.assert_allclose(q, Rotation.from_rotvec(r).as_quat(canonical=True)[:, [3, 0, 1, 2]], atol=1e-14)
    for qi, ri in zip(q[:50], r[:50]):
        np.testing.assert_allclose(quat_to_matrix(qi), RotationMatrix(Quaternion(qi)).matrix(), atol=1e-14)
        dq = RotationMatrix(drake_R(ri)).ToQuaternion().wxyz()
        np.testing.assert_allclose(matrix_to_quat(drake_R(ri)), dq * np.sign(dq[0]), atol=1e-12)
    np.testing.assert_allclose(quat_log(q), r, atol=1e-11)
    np.testing.assert_allclose(quat_log(-q), r, atol=1e-11)          # the w ≥ 0 representative


def test_quaternion_exp_follows_the_paper():
    """Exp(v) = cos(‖v‖/2) + sin(‖v‖/2) v/‖v‖; Log(q) = 2 arccos(q0) q_vec/‖q_vec‖."""
    v = np.array([0.4, -0.2, 0.9])
    n = np.linalg.norm(v)
    q = quat_exp(v)
    np.testing.assert_allclose(q, np.r_[np.cos(n / 2), np.sin(n / 2) * v / n], atol=1e-15)
    np.testing.assert_allclose(quat_log(q), 2 * np.arccos(q[0]) * q[1:] / np.linalg.norm(q[1:]), atol=1e-12)


def test_exp_follows_the_paper_rodrigues_formula():
    r = np.array([0.7, 0.1, -1.3])
    z, K = np.linalg.norm(r), hat(r)
    expected = np.eye(3) + np.sin(z) / z * K + (1 - np.cos(z)) / z ** 2 * K @ K
    np.testing.assert_allclose(so3_exp(r), expected, atol=1e-15)
    np.testing.assert_allclose(vee(K), r)


@pytest.mark.parametrize("r", [np.zeros(3), 1e-9 * AXIS, 1e-4 * AXIS, 0.8 * AXIS, 2.5 * AXIS, (np.pi - 1e-3) * AXIS])
def test_left_jacobian_matches_finite_differences_of_exp(r):
    """d/dt Exp(r) = [J_l ṙ]× Exp(r): column k of J_l is vee(∂Exp/∂r_k Exp(r)ᵀ)."""
    h = 1e-6
    J_fd = np.zeros((3, 3))
    for k in range(3):
        d = np.zeros(3)
        d[k] = h
        dR = (so3_exp(r + d) - so3_exp(r - d)) / (2 * h)
        J_fd[:, k] = vee(dR @ so3_exp(r).T)
    J = so3_left_jacobian(r)
    np.testing.assert_allclose(J, J_fd, atol=1e-8)
    np.testing.assert_allclose(so3_left_jacobian_inverse(r) @ J, np.eye(3), atol=1e-12)


def test_left_jacobian_batches_and_zero():
    r = random_vectors(20, seed=2)
    J = so3_left_jacobian(r)
    assert J.shape == (20, 3, 3)
    np.testing.assert_allclose(so3_left_jacobian_inverse(r) @ J, np.broadcast_to(np.eye(3), J.shape), atol=1e-12)
    np.testing.assert_array_equal(so3_left_jacobian(np.zeros(3)), np.eye(3))
    with pytest.raises(NCDSError, match="2π"):
        so3_left_jacobian_inverse(2 * np.pi * AXIS)


# ---------------------------------------------------------------------------- bad input
def test_bad_rotations_raise_with_the_tolerance():
    reflection = np.diag([1.0, 1.0, -1.0])
    with pytest.raises(NCDSError, match=r"det R = -1.*tolerance 1e-06"):
        so3_log(reflection)
    with pytest.raises(NCDSError, match=r"RᵀR − I.*tolerance 1e-06"):
        so3_log(1.01 * np.eye(3))
    with pytest.raises(NCDSError, match=r"tolerance 1e-09"):
        check_rotation(so3_exp(AXIS) + 1e-7, tol=1e-9)
    check_rotation(so3_exp(AXIS) + 1e-9)                        # within the default tolerance
    with pytest.raises(NCDSError, match="NaN"):
        so3_log(np.full((3, 3), np.nan))
    with pytest.raises(NCDSError, match=r"shape \(3, 3\)"):
        so3_log(np.eye(4))
    with pytest.raises(NCDSError, match="matrix 1"):
        so3_log(np.stack([np.eye(3), reflection]))
    with pytest.raises(NCDSError, match="NaN"):
        so3_exp([np.nan, 0.0, 0.0])
    with pytest.raises(NCDSError, match=r"shape \(3,\)"):
        so3_exp(np.zeros(4))


def test_bad_quaternions_raise_with_the_tolerance():
    with pytest.raises(NCDSError, match=r"‖q‖ − 1.*tolerance 1e-06"):
        quat_log([1.0, 0.1, 0.0, 0.0])
    with pytest.raises(NCDSError, match=r"tolerance 0.001"):
        check_unit_quaternion([0.5, 0.5, 0.5, 0.6], tol=1e-3)
    with pytest.raises(NCDSError, match="NaN"):
        quat_to_matrix([np.nan, 0.0, 0.0, 0.0])
    with pytest.raises(NCDSError, match=r"shape \(4,\)"):
        quat_log([1.0, 0.0, 0.0])


# ---------------------------------------------------------------------------- box → ball
def test_box_to_ball_is_a_bijection_of_the_box_onto_the_ball():
    g = torch.Generator().manual_seed(0)
    x = 2 * torch.rand(2000, 3, generator=g, dtype=torch.float64) - 1
    y = box_to_ball(x)
    # ‖b(x)‖₂ = ‖x‖∞: the box's faces go onto the unit sphere, its inside into the ball.
    torch.testing.assert_close(y.norm(dim=-1), x.abs().amax(dim=-1), atol=1e-15, rtol=0)
    assert (torch.nn.functional.cosine_similarity(x, y, dim=-1) > 1 - 1e-12).all()   # same ray
    assert (ball_to_box(y) - x).abs().max() < 1e-10
    u = torch.randn(2000, 3, generator=g, dtype=torch.float64)
    ball = u / u.norm(dim=-1, keepdim=True) * torch.rand(2000, 1, generator=g, dtype=torch.float64)
    box = ball_to_box(ball)
    assert box.abs().max() <= 1.0 + 1e-12
    assert (box_to_ball(box) - ball).abs().max() < 1e-10


def test_box_to_ball_is_safe_at_zero_and_at_kinks():
    for f in (box_to_ball, ball_to_box, orientation_head):
        z = torch.zeros(3, dtype=torch.float64, requires_grad=True)
        assert torch.equal(f(z).detach(), torch.zeros(3, dtype=torch.float64))
        J = torch.autograd.functional.jacobian(f, z)
        assert torch.isfinite(J).all()
    # Two largest |x_i| tie: ‖·‖∞ has a kink; the Jacobian stays finite (b is piecewise C¹).
    tie = torch.tensor([0.5, -0.5, 0.1], dtype=torch.float64)
    assert torch.isfinite(torch.autograd.functional.jacobian(box_to_ball, tie)).all()
    # Tiny inputs neither under- nor overflow.
    tiny = torch.tensor([1e-200, 2e-200, 0.0], dtype=torch.float64)
    torch.testing.assert_close(ball_to_box(box_to_ball(tiny)), tiny, rtol=1e-12, atol=0)
    # Away from kinks the autograd Jacobian is the true one.
    x = torch.tensor([0.3, -0.7, 0.2], dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(box_to_ball, (x,))
    assert torch.autograd.gradcheck(ball_to_box, (x,))


def test_orientation_head_lands_in_the_first_cover_and_inverts():
    g = torch.Generator().manual_seed(1)
    u = 4 * torch.randn(1000, 3, generator=g, dtype=torch.float64)
    r = orientation_head(u)
    assert (r.norm(dim=-1) < torch.pi).all()
    # atanh amplifies rounding by 1/(1 − tanh²u) ≈ e^{2|u|}/4: compare on the box, and on u where
    # that factor is modest.
    torch.testing.assert_close(torch.tanh(orientation_head_inverse(r)), torch.tanh(u), atol=1e-13, rtol=0)
    moderate = u.abs().amax(dim=-1) < 3
    assert (orientation_head_inverse(r[moderate]) - u[moderate]).abs().max() < 1e-10
    big = torch.full((1, 3), 30.0, dtype=torch.float64)              # tanh saturates to 1.0
    with pytest.raises(NCDSError, match="first cover"):
        orientation_head_inverse(orientation_head(big))


@pytest.mark.parametrize("r", [[np.pi, 0.0, 0.0], [2.0, 2.5, 0.0], [np.nan, 0.0, 0.0]])
def test_head_inverse_refuses_outside_the_first_cover(r):
    with pytest.raises(NCDSError, match=r"π|NaN"):
        orientation_head_inverse(torch.tensor([r], dtype=torch.float64))
