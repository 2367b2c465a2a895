"""A synthetic reaching dataset: the Panda's tool centre point moves to a grasp pose.

The state is the ``full_pose`` scenario's (``ncds_drake.systems.pose``):

    x = [p_WE − c_W (m); r (rad)],  c_W = ``POSE_CENTRE`` = (0.45, 0, 0.35) m,
    r = Log(R_WE R_homeᵀ),  R_home = RollPitchYaw(π, 0, 0)  (hand pointing down),

so x = 0 is the hand at c_W, pointing down. The table top is at world z = 0.

* **target** (the grasp pose): the TCP at world ``GRASP_W`` = (0.55, 0, 0.12) m, hand
  down, i.e. x* = [GRASP_W − c_W; 0] = [0.10, 0, −0.23; 0, 0, 0]. Every demo's last sample
  is set to x* exactly (and its velocity is exactly zero by the time law).
* **starts**: demo i starts above and behind/beside the grasp point, on an arc around it
  seen from above: at the angle θ_i, evenly spaced in [−``ARC_ANGLE``, ``ARC_ANGLE``],
  world position (x, y) = GRASP_W[:2] + ``ARC_RADIUS``·(−cos θ_i, sin θ_i), so the
  starts lie between the grasp point and the robot base (at the world origin), at a
  height rising evenly from ``START_HEIGHTS``[0] to ``START_HEIGHTS``[1] along the arc.
  Its start orientation r0_i combines a yaw (about world z) spaced evenly in
  [−``START_YAW``, ``START_YAW``] with a tilt of ``START_TILT`` about the horizontal axis
  across the arc's radius, (sin θ_i, cos θ_i, 0); ‖r0_i‖ is between 0.2 and 0.45 rad.
* **time law**: minimum jerk, s(τ) = 10τ³ − 15τ⁴ + 6τ⁵ with τ = t / duration, so that
  s, ṡ and s̈ are 0 at the start and 1, 0, 0 at the end.
* **path**: p(t) = p0 + s (p* − p0) + b sin(π s), with the bulge
  b = (0, −``INWARD``·(p0 − p*)_y, ``LIFT``). Its vertical part lifts the middle of the path,
  so the hand comes down onto the grasp point from above (at the end dp/ds = p* − p0 − π b:
  the descent is steeper than the straight line's); its lateral part pulls each path towards
  the arc's middle plane y = 0, so that all demos pass through one central region between
  the starts and the target (an obstacle there blocks every demo). Seen from above the
  demos do not cross: y(s) = y0 ((1 − s) − INWARD sin(π s)) keeps the sign of y0 for
  INWARD < 1/π, and the paths are ordered by θ_i.
* **orientation**: r(t) = (1 − s) r0, the straight line to r = 0 in the rotation-vector
  chart (inside the first cover, ‖r‖ < π, throughout).

Velocities are the exact chain rule, not finite differences: ṗ = ṡ (p* − p0) + π cos(π s) ṡ b
and ṙ = −ṡ r0, with ṡ = (30τ² − 60τ³ + 30τ⁴) / duration.

Heights: z(s) = z0 + s (z* − z0) + LIFT sin(π s) decreases monotonically for
π·LIFT < z0 − z*, so the lowest point of each demo is the grasp point, 0.12 m above the
table (≥ 0.08 m, checked); every position lies on the table's slab (x in [−0.2, 0.8],
y in [−0.6, 0.6]).
"""

import numpy as np

from ncds_drake.data.dataset import Dataset
from ncds_drake.errors import NCDSError

POSE_CENTRE = np.array([0.45, 0.0, 0.35])   # c_W [m], as ncds_drake.systems.pose.POSE_CENTRE
GRASP_W = np.array([0.55, 0.0, 0.12])       # the grasp point, world [m]
ARC_RADIUS = 0.25                           # m, horizontal distance of the starts from the grasp point
ARC_ANGLE = np.deg2rad(60.0)                # the starts span ±60° around the −x direction
START_HEIGHTS = (0.38, 0.48)                # m, world z of the first and last start
START_YAW = 0.4                             # rad, the largest start yaw
START_TILT = 0.2                            # rad, every start's tilt
LIFT = 0.05                                 # m, vertical bulge (π·LIFT = 0.157 < z0 − z* ≥ 0.26)
INWARD = 0.25                               # lateral bulge towards y = 0 (must stay < 1/π)
MIN_HEIGHT = 0.08                           # m, the lowest allowed TCP height above the table
SLAB_X, SLAB_Y = (-0.2, 0.8), (-0.6, 0.6)   # m, the table's top, world

TARGET = np.concatenate([GRASP_W - POSE_CENTRE, np.zeros(3)])   # x* (6,)


def _starts(n_demos: int) -> tuple[np.ndarray, np.ndarray]:
    """World start positions (n, 3) and start rotation vectors r0 (n, 3)."""
    theta = np.linspace(-ARC_ANGLE, ARC_ANGLE, n_demos)
    p0 = np.stack([GRASP_W[0] - ARC_RADIUS * np.cos(theta), GRASP_W[1] + ARC_RADIUS * np.sin(theta),
                   np.linspace(*START_HEIGHTS, n_demos)], axis=1)
    yaw = np.linspace(-START_YAW, START_YAW, n_demos)
    r0 = np.stack([START_TILT * np.sin(theta), START_TILT * np.cos(theta), yaw], axis=1)
    return p0, r0


def _check_args(n_demos, samples, duration) -> tuple[int, int, float]:
    def count(value, name: str, least: int) -> int:
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < least:
            raise NCDSError(f"{name} must be an integer >= {least}, got {value!r}")
        return int(value)

    n, T = count(n_demos, "n_demos", 2), count(samples, "samples", 10)
    try:
        d = float(duration)
    except (TypeError, ValueError):
        d = float("nan")
    if not np.isfinite(d) or d <= 0:
        raise NCDSError(f"duration must be a positive finite number of seconds, got {duration!r}")
    return n, T, d


def load_reach(n_demos: int = 6, samples: int = 400, duration: float = 4.0) -> Dataset:
    """``n_demos`` reaches to the grasp pose, ``samples`` samples each over ``duration`` s
    (see the module docstring); units ``m, rad``, ``orientation`` (3,)."""
    n_demos, samples, duration = _check_args(n_demos, samples, duration)
    t = np.linspace(0.0, duration, samples)
    tau = t / duration
    s = tau ** 3 * (10.0 - 15.0 * tau + 6.0 * tau ** 2)
    s_dot = 30.0 * tau ** 2 * (1.0 - tau) ** 2 / duration
    p_star = TARGET[:3]
    positions, velocities, times = [], [], []
    for p0_W, r0 in zip(*_starts(n_demos)):
        p0 = p0_W - POSE_CENTRE
        b = np.array([0.0, -INWARD * (p0[1] - p_star[1]), LIFT])
        p = p0 + s[:, None] * (p_star - p0) + np.sin(np.pi * s)[:, None] * b
        p_dot = s_dot[:, None] * (p_star - p0) + (np.pi * np.cos(np.pi * s) * s_dot)[:, None] * b
        r = (1.0 - s)[:, None] * r0
        r_dot = -s_dot[:, None] * r0
        x, v = np.hstack([p, r]), np.hstack([p_dot, r_dot])
        x[-1] = TARGET          # exact up to rounding (sin π ≠ 0 in floating point): make it exact
        v[-1] = 0.0             # ṡ(1) = 0 exactly; stated for clarity
        positions.append(x)
        velocities.append(v)
        times.append(t.copy())
    for x in positions:
        world = x[:, :3] + POSE_CENTRE
        if (world[:, 2].min() < MIN_HEIGHT or world[:, 0].min() < SLAB_X[0] or world[:, 0].max() > SLAB_X[1]
                or world[:, 1].min() < SLAB_Y[0] or world[:, 1].max() > SLAB_Y[1]):
            raise NCDSError("reach: a demonstration leaves the space above the table (internal constants)")
    return Dataset("reach", positions, velocities, times, target=TARGET.copy(), units="m, rad",
                   orientation=(3,))
