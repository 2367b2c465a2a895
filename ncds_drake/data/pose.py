"""The paper's synthetic full-pose dataset in R³ × SO(3) (Sec. "Learning position and
orientation dynamics", experiment with two LASA shapes).

The state is x = [p (m); r (rad)] ∈ R⁶ with r = Log(R) on the first cover:

* **position**: demo i of ``position_shape`` (mm, relative to its target), scaled so that
  the shape's bounding box is ``POSITION_SPAN`` = 0.2 m wide, and embedded in R³ on the
  tilted plane p = (u, v, ``TILT``·u): the height varies by ~5 cm across the shape.
* **orientation**: demo i of ``orientation_shape`` (relative to its target), scaled by k and
  lifted onto S³ as q = normalize(1, k·u, k·v, k·``TILT``·u), i.e. gnomonic coordinates
  m = k·(u, v, TILT·u) = tan(ζ/2)·axis; k is chosen so that the largest rotation angle is
  ``MAX_ANGLE`` = 0.6 rad. q is converted to R (``quat_to_matrix``), then r = so3_log(R).
* the two demos are aligned at their end and cut to the shorter, on the position shape's
  clock (as ``load_lasa_stacked``); every demo ends at x = 0 (target p = 0, R = I).

Velocities follow by the chain rule: ṗ = scale·(u̇, v̇, TILT·u̇) and ṙ = Dh(m) k A (u̇, v̇)
with h(m) = 2 atan(‖m‖) m/‖m‖ (the Log of normalize(1, m)), the orientation shape's
velocities rescaled to the position shape's clock (per demo: each LASA demo has its
own sampling interval).
"""

import numpy as np

from ncds_drake.data.dataset import Dataset
from ncds_drake.data.lasa import load_lasa
from ncds_drake.errors import NCDSError
from ncds_drake.latent.lie import check_rotation, quat_to_matrix, so3_exp, so3_log

POSITION_SPAN = 0.2     # m, width of the position shape's bounding box
TILT = 0.25             # slope of the embedding plane: z = TILT · u (5 cm over 0.2 m)
MAX_ANGLE = 0.6         # rad, the largest rotation angle of the orientation demos
_LIFT = np.array([[1.0, 0.0], [0.0, 1.0], [TILT, 0.0]])   # (u, v) → (u, v, TILT·u)


def _log_of_lift(m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """h(m) = 2 atan(‖m‖) m/‖m‖ and its Jacobian Dh (N, 3, 3), safe at m = 0."""
    rho = np.linalg.norm(m, axis=1)
    small = rho < 1e-6
    rs = np.where(small, 1.0, rho)
    phi = np.where(small, 2.0 - 2.0 * rho ** 2 / 3, 2.0 * np.arctan(rs) / rs)
    # φ'(ρ)/ρ, with φ(ρ) = 2 atan(ρ)/ρ; its limit at 0 is −4/3.
    dphi = np.where(small, -4.0 / 3, (2.0 / (rs * (1 + rs ** 2)) - 2.0 * np.arctan(rs) / rs ** 2) / rs)
    h = phi[:, None] * m
    Dh = phi[:, None, None] * np.eye(3) + dphi[:, None, None] * np.einsum("ni,nj->nij", m, m)
    return h, Dh


def load_pose(position_shape: str = "Angle", orientation_shape: str = "Sine",
              drop_first: int = 10) -> Dataset:
    """The synthetic R³ × SO(3) dataset: x = [p (m); r (rad)], units ``m, rad``; its
    ``orientation`` field, (3,), marks x[3:6] as a rotation vector."""
    pos, ori = load_lasa(position_shape, drop_first), load_lasa(orientation_shape, drop_first)
    lo, hi = pos.bounds()
    scale = POSITION_SPAN / float(np.max(hi - lo))                      # m per mm
    lifted = [(p - ori.target) @ _LIFT.T for p in ori.positions]
    # tan(ζ/2) = ‖m‖ = k ‖A u‖: the largest lifted point gets the angle MAX_ANGLE.
    k = np.tan(MAX_ANGLE / 2) / max(float(np.linalg.norm(m, axis=1).max()) for m in lifted)
    positions, velocities, times = [], [], []
    for i in range(min(pos.n_demos, ori.n_demos)):
        T = min(len(pos.positions[i]), len(ori.positions[i]))
        # LASA samples each demo uniformly, with its own interval: re-clock demo i alone.
        clock = np.diff(ori.times[i]).mean() / np.diff(pos.times[i]).mean()
        u = pos.positions[i][-T:] - pos.target
        p = scale * u @ _LIFT.T
        p_dot = scale * pos.velocities[i][-T:] @ _LIFT.T
        m = k * lifted[i][-T:]
        n = np.concatenate([np.ones((T, 1)), m], axis=1)
        R = quat_to_matrix(n / np.linalg.norm(n, axis=1, keepdims=True))
        r = so3_log(R)
        _, Dh = _log_of_lift(m)
        m_dot = k * (ori.velocities[i][-T:] * clock) @ _LIFT.T
        r_dot = np.einsum("nij,nj->ni", Dh, m_dot)
        positions.append(np.hstack([p, r]))
        velocities.append(np.hstack([p_dot, r_dot]))
        times.append(pos.times[i][-T:] - pos.times[i][-T])
    for x in positions:
        x[-1] = 0.0   # exact by construction up to rounding; make the common target exact
    return Dataset(f"pose:{position_shape},{orientation_shape}", positions, velocities, times,
                   target=np.zeros(6), units="m, rad", orientation=(3,))


def pose_to_transform(x) -> tuple[np.ndarray, np.ndarray]:
    """x = [p; r] (6,) or (N, 6) → (p, R = Exp(r))."""
    x = np.asarray(x, dtype=np.float64)
    if x.shape[-1:] != (6,) or x.ndim not in (1, 2):
        raise NCDSError(f"a pose state must have shape (6,) or (N, 6) = [p (m); r (rad)], got {x.shape}")
    return x[..., :3].copy(), so3_exp(x[..., 3:])


def transform_to_pose(p, R, tol: float = 1e-6) -> np.ndarray:
    """(p, R) → x = [p; Log(R)], with R checked to ``tol`` (see ``check_rotation``)."""
    p = np.asarray(p, dtype=np.float64)
    R = check_rotation(R, tol)
    if p.shape != R.shape[:-2] + (3,):
        raise NCDSError(f"p must have shape {R.shape[:-2] + (3,)} to match R of shape {R.shape}, got {p.shape}")
    if not np.all(np.isfinite(p)):
        raise NCDSError("p contains NaN or inf")
    return np.concatenate([p, so3_log(R, tol)], axis=-1)
