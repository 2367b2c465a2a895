"""Orientations on the first cover: SO(3) and S³ Exp/Log, and the box-to-ball decoder head.

Paper, Sec. "Learning position and orientation dynamics":

* SO(3): Exp([r]×) = I + sin ζ/ζ [r]× + (1 − cos ζ)/ζ² [r]×², ζ = ‖r‖, and its inverse
  Log. Both are diffeomorphisms on the *first cover*, the open π-ball B_π ⊂ so(3) ≅ R³.
* S³ (unit quaternions q = (w, x, y, z), scalar first as Drake's ``Quaternion``):
  Exp(v) = (cos(‖v‖/2), sin(‖v‖/2) v/‖v‖), Log(q) = 2 arccos(w) (x, y, z)/‖(x, y, z)‖.
  With this convention v is the same rotation vector as r: quat_to_matrix(quat_exp(v)) =
  so3_exp(v). The first cover of su(2) is again ‖v‖ < π, i.e. the half-sphere w > 0.
* The decoder head h = π · b(tanh(·)) maps R^k into B_π, with b the box-to-ball map
  b(x) = (‖x‖∞/‖x‖₂) x.

The SO(3)/S³ functions are numpy float64 and take one element or a batch (leading axis);
the box-to-ball maps are torch, differentiable, for any leading shape (..., k).
"""

import numpy as np
import torch

from ncds_drake.errors import NCDSError

_SMALL = 1e-4       # below this angle the Taylor branches are used (their error is O(ζ⁶))
_NEAR_PI = 0.5      # within this of π the SO(3) log takes the axis from the symmetric part


# ---------------------------------------------------------------------------- checks
def _vectors(r, name: str, size: int = 3) -> tuple[np.ndarray, bool]:
    arr = np.asarray(r, dtype=np.float64)
    single = arr.ndim == 1
    arr = arr[None] if single else arr
    if arr.ndim != 2 or arr.shape[1] != size:
        raise NCDSError(f"{name} must have shape ({size},) or (N, {size}), got {np.shape(r)}")
    if not np.all(np.isfinite(arr)):
        raise NCDSError(f"{name} contains NaN or inf")
    return arr, single


def check_rotation(R, tol: float = 1e-6) -> np.ndarray:
    """Return R as float64 (3, 3) or (N, 3, 3) if it is a rotation matrix, else raise NCDSError.

    Checks: finite; ‖RᵀR − I‖_F ≤ ``tol`` and |det R − 1| ≤ ``tol`` for every matrix.
    """
    arr = np.asarray(R, dtype=np.float64)
    if arr.shape[-2:] != (3, 3) or arr.ndim not in (2, 3):
        raise NCDSError(f"a rotation matrix must have shape (3, 3) or (N, 3, 3), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise NCDSError("the rotation matrix contains NaN or inf")
    batch = arr.reshape(-1, 3, 3)
    orth = np.linalg.norm(np.swapaxes(batch, 1, 2) @ batch - np.eye(3), axis=(1, 2))
    if orth.max() > tol:
        i = int(orth.argmax())
        raise NCDSError(f"not a rotation matrix (matrix {i}): ‖RᵀR − I‖ = {orth[i]:.3g} exceeds "
                        f"the tolerance {tol:g}")
    det = np.linalg.det(batch)
    dev = np.abs(det - 1.0)
    if dev.max() > tol:
        i = int(dev.argmax())
        raise NCDSError(f"not a rotation matrix (matrix {i}): det R = {det[i]:.6g}, |det R − 1| = "
                        f"{dev[i]:.3g} exceeds the tolerance {tol:g}")
    return arr


def check_unit_quaternion(q, tol: float = 1e-6) -> np.ndarray:
    """Return q as float64 (4,) or (N, 4) if |‖q‖ − 1| ≤ ``tol`` for all, else raise NCDSError."""
    arr, single = _vectors(q, "a quaternion (w, x, y, z)", 4)
    dev = np.abs(np.linalg.norm(arr, axis=1) - 1.0)
    if dev.max() > tol:
        i = int(dev.argmax())
        raise NCDSError(f"not a unit quaternion (row {i}): |‖q‖ − 1| = {dev[i]:.3g} exceeds the "
                        f"tolerance {tol:g}")
    return arr[0] if single else arr


# ---------------------------------------------------------------------------- SO(3)
def hat(r: np.ndarray) -> np.ndarray:
    """[r]×: (..., 3) → (..., 3, 3) skew-symmetric, [r]× a = r × a."""
    r = np.asarray(r, dtype=np.float64)
    K = np.zeros(r.shape[:-1] + (3, 3))
    K[..., 0, 1], K[..., 0, 2] = -r[..., 2], r[..., 1]
    K[..., 1, 0], K[..., 1, 2] = r[..., 2], -r[..., 0]
    K[..., 2, 0], K[..., 2, 1] = -r[..., 1], r[..., 0]
    return K


def vee(K: np.ndarray) -> np.ndarray:
    """The inverse of :func:`hat` on the skew part: (..., 3, 3) → (..., 3)."""
    return 0.5 * np.stack([K[..., 2, 1] - K[..., 1, 2], K[..., 0, 2] - K[..., 2, 0],
                           K[..., 1, 0] - K[..., 0, 1]], axis=-1)


def _series(theta, exact, taylor):
    """exact(ζ) where ζ ≥ _SMALL, taylor(ζ²) below (no division by a small ζ anywhere)."""
    small = theta < _SMALL
    safe = np.where(small, 1.0, theta)
    return np.where(small, taylor(theta ** 2), exact(safe))


def so3_exp(r) -> np.ndarray:
    """Exp: so(3) → SO(3), Rodrigues' formula (paper eq. of Exp); r (3,) or (N, 3)."""
    r, single = _vectors(r, "the rotation vector r")
    theta = np.linalg.norm(r, axis=1)
    a = _series(theta, lambda t: np.sin(t) / t, lambda t2: 1 - t2 / 6 + t2 ** 2 / 120)
    b = _series(theta, lambda t: (1 - np.cos(t)) / t ** 2, lambda t2: 0.5 - t2 / 24 + t2 ** 2 / 720)
    K = hat(r)
    R = np.eye(3) + a[:, None, None] * K + b[:, None, None] * (K @ K)
    return R[0] if single else R


def so3_log(R, tol: float = 1e-6) -> np.ndarray:
    """Log: SO(3) → B̄_π ⊂ R³, the rotation vector r with ‖r‖ ≤ π (validated by check_rotation).

    ζ = atan2(‖vee(R − Rᵀ)‖, tr R − 1), accurate at every angle. Near 0 the Taylor series of
    ζ/sin ζ is used; within 0.5 rad of π the axis comes from the symmetric part
    (R + Rᵀ)/2 = cos ζ I + (1 − cos ζ) a aᵀ (the skew part vanishes there), its sign from
    the skew part. At ζ = π exactly (skew part below 1e-12) r and −r are the same rotation:
    we return the one whose largest-magnitude component is positive (the first on a tie).
    """
    R = check_rotation(R, tol)
    single = R.ndim == 2
    R = R[None] if single else R
    s = vee(R)                                       # sin ζ · a
    sin_t = np.linalg.norm(s, axis=1)
    cos_t = 0.5 * (np.trace(R, axis1=1, axis2=2) - 1.0)
    theta = np.arctan2(sin_t, cos_t)
    r = _series(theta, lambda t: t / np.sin(t), lambda t2: 1 + t2 / 6 + 7 * t2 ** 2 / 360)[:, None] * s
    near = theta > np.pi - _NEAR_PI
    if np.any(near):
        S = 0.5 * (R[near] + np.swapaxes(R[near], 1, 2))
        c = cos_t[near]
        aat = (S - c[:, None, None] * np.eye(3)) / (1.0 - c)[:, None, None]
        j = np.argmax(np.einsum("nii->ni", aat), axis=1)
        col = aat[np.arange(len(j)), :, j]           # a_j · a: its j-th entry a_j² > 0
        axis = col / np.linalg.norm(col, axis=1, keepdims=True)
        sign = np.sign(np.einsum("ni,ni->n", axis, s[near]))
        tie = sin_t[near] < 1e-12
        sign = np.where(tie, 1.0, sign)              # largest component (the j-th) positive
        r[near] = (sign * theta[near])[:, None] * axis
    return r[0] if single else r


def so3_left_jacobian(r) -> np.ndarray:
    """J_l(r) = I + (1 − cos ζ)/ζ² [r]× + (ζ − sin ζ)/ζ³ [r]×², so d/dt Exp(r) = [J_l ṙ]× Exp(r).

    Hence the spatial angular velocity of R = Exp(r) is ω = J_l(r) ṙ.
    """
    r, single = _vectors(r, "the rotation vector r")
    theta = np.linalg.norm(r, axis=1)
    a = _series(theta, lambda t: (1 - np.cos(t)) / t ** 2, lambda t2: 0.5 - t2 / 24 + t2 ** 2 / 720)
    b = _series(theta, lambda t: (t - np.sin(t)) / t ** 3, lambda t2: 1 / 6 - t2 / 120 + t2 ** 2 / 5040)
    K = hat(r)
    J = np.eye(3) + a[:, None, None] * K + b[:, None, None] * (K @ K)
    return J[0] if single else J


def so3_left_jacobian_inverse(r) -> np.ndarray:
    """J_l(r)⁻¹ = I − ½[r]× + (1/ζ² − cot(ζ/2)/(2ζ)) [r]×²; defined for ‖r‖ < 2π."""
    r, single = _vectors(r, "the rotation vector r")
    theta = np.linalg.norm(r, axis=1)
    if np.any(theta >= 2 * np.pi - 1e-9):
        raise NCDSError(f"J_l(r) is singular at ‖r‖ = 2π; got ‖r‖ = {theta.max():.6g} "
                        "(expected ‖r‖ < 2π, normally the first cover ‖r‖ < π)")
    c = _series(theta, lambda t: 1 / t ** 2 - np.cos(t / 2) / (2 * t * np.sin(t / 2)),
                lambda t2: 1 / 12 + t2 / 720 + t2 ** 2 / 30240)
    K = hat(r)
    J = np.eye(3) - 0.5 * K + c[:, None, None] * (K @ K)
    return J[0] if single else J


# ---------------------------------------------------------------------------- S³
def quat_exp(v) -> np.ndarray:
    """Exp: su(2) → S³, q = (cos(‖v‖/2), sin(‖v‖/2) v/‖v‖), scalar first; v (3,) or (N, 3)."""
    v, single = _vectors(v, "the rotation vector v")
    theta = np.linalg.norm(v, axis=1)
    k = _series(theta, lambda t: np.sin(t / 2) / t, lambda t2: 0.5 - t2 / 48 + t2 ** 2 / 3840)
    q = np.concatenate([np.cos(theta / 2)[:, None], k[:, None] * v], axis=1)
    return q[0] if single else q


def quat_log(q, tol: float = 1e-6) -> np.ndarray:
    """Log: S³ → B̄_π ⊂ R³ on the first cover (validated by check_unit_quaternion).

    q and −q are the same rotation; we take the representative with w ≥ 0, so ‖v‖ ≤ π,
    and v = 2 atan2(‖(x, y, z)‖, w) (x, y, z)/‖(x, y, z)‖ (the paper's 2 arccos(w)·…, in a
    form accurate at every angle). At w = 0 (angle π) the largest-magnitude vector
    component is made positive, as :func:`so3_log` does.
    """
    q = check_unit_quaternion(q, tol)
    single = q.ndim == 1
    q = np.atleast_2d(q) / np.linalg.norm(np.atleast_2d(q), axis=1, keepdims=True)
    u = q[:, 1:]
    j = np.argmax(np.abs(u), axis=1)
    tie_sign = np.sign(u[np.arange(len(u)), j])
    sign = np.where(q[:, 0] != 0, np.sign(q[:, 0]), np.where(tie_sign == 0, 1.0, tie_sign))
    q = q * sign[:, None]
    w, u = q[:, 0], q[:, 1:]
    s = np.linalg.norm(u, axis=1)
    small = s < 1e-8
    k = np.where(small, 2.0 / np.where(small, w, 1.0),
                 2.0 * np.arctan2(s, w) / np.where(small, 1.0, s))
    v = k[:, None] * u
    return v[0] if single else v


def quat_to_matrix(q, tol: float = 1e-6) -> np.ndarray:
    """The rotation matrix of a unit quaternion (w, x, y, z) (Hamilton convention, as Drake)."""
    q = check_unit_quaternion(q, tol)
    single = q.ndim == 1
    q = np.atleast_2d(q) / np.linalg.norm(np.atleast_2d(q), axis=1, keepdims=True)
    w, x, y, z = q.T
    R = np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
        np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
        np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1)], 1)
    return R[0] if single else R


def matrix_to_quat(R, tol: float = 1e-6) -> np.ndarray:
    """The unit quaternion of R with w ≥ 0: quat_exp(so3_log(R)), so it shares so3_log's
    choice at angle π and quat_log(matrix_to_quat(R)) == so3_log(R)."""
    return quat_exp(so3_log(R, tol))


# ---------------------------------------------------------------------------- box → ball (torch)
def _unit_two_norm(x: torch.Tensor) -> torch.Tensor:
    """‖x‖₂/‖x‖∞ (≥ 1), computed on x/‖x‖∞ so tiny or huge x neither under- nor overflow;
    a safe branch gives 1 at x = 0, with no NaN in the value or the gradient."""
    zero = (x == 0).all(dim=-1, keepdim=True)
    x_safe = torch.where(zero, torch.ones_like(x), x)
    ratio = (x_safe / x_safe.abs().amax(dim=-1, keepdim=True)).pow(2).sum(dim=-1, keepdim=True).sqrt()
    return torch.where(zero, torch.ones_like(ratio), ratio)


def box_to_ball(x: torch.Tensor) -> torch.Tensor:
    """b(x) = (‖x‖∞/‖x‖₂) x, b(0) = 0 (paper eq. of b): the box [−1, 1]^k onto the unit ball.

    b is a bijection of R^k (positively homogeneous of degree 1, ‖b(x)‖₂ = ‖x‖∞), mapping
    the box onto the closed unit ball. It is only *piecewise* C¹: ‖·‖∞ has kinks where the
    two largest |x_i| tie, and b is not differentiable at 0, where the safe branch returns
    the gradient of the identity. Gradients are finite everywhere.
    """
    return x / _unit_two_norm(x)


def ball_to_box(y: torch.Tensor) -> torch.Tensor:
    """b⁻¹(y) = (‖y‖₂/‖y‖∞) y, b⁻¹(0) = 0: the unit ball onto the box [−1, 1]^k."""
    return y * _unit_two_norm(y)


def orientation_head(u: torch.Tensor) -> torch.Tensor:
    """h(u) = π · b(tanh(u)): R^k → the open π-ball B_π (the first cover), injective."""
    return torch.pi * box_to_ball(torch.tanh(u))


def orientation_head_inverse(r: torch.Tensor) -> torch.Tensor:
    """h⁻¹(r) = atanh(b⁻¹(r/π)); raises NCDSError unless every ‖r‖ < π and r is finite."""
    if not torch.isfinite(r).all():
        raise NCDSError("the rotation vector r contains NaN or inf")
    norm = r.pow(2).sum(dim=-1).sqrt().max() if r.numel() else torch.zeros(())
    if norm >= torch.pi:
        raise NCDSError(f"r is outside the first cover: ‖r‖ = {float(norm):.6g} ≥ π "
                        "(the head's image is the open π-ball)")
    return torch.atanh(ball_to_box(r / torch.pi))
