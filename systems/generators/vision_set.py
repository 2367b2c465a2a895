"""The vision grasp-and-drop set: Drake-rendered snapshots and IK-solved pose demonstrations.

``python -m ncds_drake.systems.generators.vision_set`` writes ``models/demos/vision_grasp.npz``, read
without pydrake by ``ncds_drake.data.vision.load_vision_set``.

* **Snapshots**: ``SNAPSHOTS`` per object position, each with its own
  :func:`~ncds_drake.systems.vision_scene.sample_variation` (seeded), rendered with the
  Panda at a random one of :func:`snapshot_postures` (the grasp demos' 7 start postures),
  by ``render_snapshot``.
* **Grasp pose** of position k: the TCP at the object's nominal centre, ``GRASP_Z`` above
  the table, hand down (R_home, r = 0).
* **Grasp demos**: from each of the 7 ``GRASP_STARTS_W`` (the same for every position,
  0.30–0.45 m high, between the robot and the objects) to grasp pose k. Minimum-jerk time
  law s(τ) = 10τ³ − 15τ⁴ + 6τ⁵, path p(s) = p0 + s (p* − p0) + ``LIFT`` sin(π s) e_z (the
  lift bulge makes the hand come down onto the object from above; z decreases
  monotonically since π·LIFT < z0 − z*), orientation r(s) = (1 − s) r0 with r0 a yaw in
  ±``START_YAW`` and a tilt of ``START_TILT``.
* **Drop demos**: from grasp pose k to the one ``DROP_W`` pose (hand down). The horizontal
  part follows the smoothstep σ(s) = 3s² − 2s³ (so the hand first only lifts), plus a
  lateral bulge L_i sin²(π s) across the way; the height is z_k + s (z_D − z_k) + B_i sin(π s)
  (B_i > (z_D − z_k)/π: it rises above the drop pose and comes down onto it); the
  orientation wobbles as r(s) = sin(π s) w_i. Demo i's (B_i, L_i, w_i) vary.
* **States**: every sample is one IK problem on the bundled Panda (as ``PandaIK``'s:
  position and orientation constraints, joint limits, a cost to stay near the neighbouring
  sample's q, warm start, the guess nudged on a SNOPT stall), solved from the demo's end
  backwards and polished by Gauss-Newton steps on the pose error. The stored x is the pose
  state of the FK of that q, x = [p_WE − c_W; Log(R_WE R_homeᵀ)], within 1e-8 of the
  designed path (checked); the joint paths stay inside the joint position and velocity
  limits (checked). Velocities are the exact chain rule of the designed path
  (ẋ = dx/ds · ṡ), not finite differences; the last sample is set to the target exactly,
  with zero velocity.
"""

import argparse
import sys
import time

import numpy as np
from pydrake.math import RotationMatrix
from pydrake.multibody.inverse_kinematics import InverseKinematics
from pydrake.multibody.tree import JacobianWrtVariable
from pydrake.solvers import Solve

from ncds_drake.data.vision import FORMAT, VERSION, default_path
from ncds_drake.errors import NCDSError
from ncds_drake.files import write_npz
from ncds_drake.latent.lie import so3_exp, so3_log
from ncds_drake.systems.generators.panda_v import ORIENTATION_TOLERANCE, POSITION_TOLERANCE, PandaIK
from ncds_drake.systems.pose import POSE_CENTRE, R_HOME
from ncds_drake.systems.stations.panda import HOME_Q
from ncds_drake.systems.stations.vision_scene import (
    CAMERA_FOV_Y,
    CAMERA_X_WC,
    IMAGE_SIZE,
    OBJECT_CENTRE_Z,
    OBJECT_POSITIONS_W,
    render_snapshot,
    sample_variation,
)

SNAPSHOTS = 50                               # per object position
GRASP_Z = OBJECT_CENTRE_Z + 0.005            # the grasp TCP height above the table [m]
#: The grasp demos' start positions, world [m]: between the robot and the objects, spread in y.
GRASP_STARTS_W = np.array([[0.30, -0.30, 0.36], [0.36, -0.20, 0.42], [0.32, -0.10, 0.30], [0.38, 0.00, 0.45],
                           [0.32, 0.10, 0.33], [0.36, 0.20, 0.40], [0.30, 0.30, 0.38]])
START_YAW = 0.35                             # rad, the largest start yaw
START_TILT = 0.15                            # rad, every start's tilt
LIFT = 0.06                                  # m, the grasp path's vertical bulge
DROP_W = np.array([0.35, 0.35, 0.25])        # the drop pose's TCP, world [m] (above a bin area)
DROP_BULGES = np.linspace(0.09, 0.15, 7)     # B_i [m], the drop path's vertical bulge
DROP_LATERAL = np.linspace(-0.04, 0.04, 7)   # L_i [m], the drop path's sideways bulge
DROP_WOBBLE = 0.12                           # rad, the largest orientation wobble on the way
DURATION = 3.5                               # s, every demo
SAMPLES = 240                                # per demo
_GUESS_NUDGES = (0.0, 0.01, -0.02, 0.05)     # rad, added to the IK's initial guess on a retry


def _pose_state(p_W: np.ndarray, r: np.ndarray) -> np.ndarray:
    return np.concatenate([p_W - np.asarray(POSE_CENTRE), r])


def grasp_targets() -> np.ndarray:
    """x* of the K grasp poses (K, 6): the TCP at [object xy, GRASP_Z], hand down."""
    return np.array([_pose_state(np.r_[xy, GRASP_Z], np.zeros(3)) for xy in OBJECT_POSITIONS_W])


def drop_target() -> np.ndarray:
    """x* of the common drop pose (6,)."""
    return _pose_state(DROP_W, np.zeros(3))


def _time_law(samples: int, duration: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    t = np.linspace(0.0, duration, samples)
    tau = t / duration
    s = tau ** 3 * (10.0 - 15.0 * tau + 6.0 * tau ** 2)
    s_dot = 30.0 * tau ** 2 * (1.0 - tau) ** 2 / duration
    return t, s, s_dot


def _start_rotations() -> np.ndarray:
    theta = np.linspace(-np.pi / 3, np.pi / 3, len(GRASP_STARTS_W))
    yaw = np.linspace(-START_YAW, START_YAW, len(GRASP_STARTS_W))
    return np.stack([START_TILT * np.sin(theta), START_TILT * np.cos(theta), yaw], axis=1)


def grasp_path(i: int, target: np.ndarray, s: np.ndarray, s_dot: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Designed states (T, 6) and velocities of grasp demo ``i`` (start ``GRASP_STARTS_W[i]``) to ``target``."""
    p0 = GRASP_STARTS_W[i] - np.asarray(POSE_CENTRE)
    r0 = _start_rotations()[i]
    p_star = target[:3]
    b = np.array([0.0, 0.0, LIFT])
    p = p0 + s[:, None] * (p_star - p0) + np.sin(np.pi * s)[:, None] * b
    p_dot = s_dot[:, None] * (p_star - p0) + (np.pi * np.cos(np.pi * s) * s_dot)[:, None] * b
    r = (1.0 - s)[:, None] * r0
    r_dot = -s_dot[:, None] * r0
    return np.hstack([p, r]), np.hstack([p_dot, r_dot])


def drop_path(i: int, start: np.ndarray, s: np.ndarray, s_dot: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Designed states (T, 6) and velocities of drop demo ``i`` from the grasp pose ``start`` to the drop pose."""
    end = drop_target()
    dxy = end[:2] - start[:2]
    across = np.array([-dxy[1], dxy[0]]) / np.linalg.norm(dxy)
    sigma, sigma_ds = s * s * (3.0 - 2.0 * s), 6.0 * s * (1.0 - s)
    lateral, lateral_ds = DROP_LATERAL[i] * np.sin(np.pi * s) ** 2, DROP_LATERAL[i] * np.pi * np.sin(2 * np.pi * s)
    xy = start[:2] + sigma[:, None] * dxy + lateral[:, None] * across
    xy_ds = sigma_ds[:, None] * dxy + lateral_ds[:, None] * across
    dz, bulge = end[2] - start[2], DROP_BULGES[i]
    if np.pi * bulge <= dz:
        raise NCDSError("drop path: the bulge must exceed (z_drop − z_grasp)/π so the hand comes down onto "
                        "the drop pose (internal constants)")
    z = start[2] + s * dz + bulge * np.sin(np.pi * s)
    z_ds = dz + bulge * np.pi * np.cos(np.pi * s)
    phase = 2 * np.pi * i / len(DROP_BULGES)
    w = DROP_WOBBLE * np.array([0.5 * np.cos(phase), 0.5 * np.sin(phase), np.cos(phase)])
    r = np.sin(np.pi * s)[:, None] * w
    r_ds = (np.pi * np.cos(np.pi * s))[:, None] * w
    x = np.column_stack([xy, z, r])
    x_ds = np.column_stack([xy_ds, z_ds, r_ds])
    return x, x_ds * s_dot[:, None]


class PoseIK(PandaIK):
    """``PandaIK`` with a full orientation constraint: q with the TCP at a pose state x."""

    def solve_pose(self, x: np.ndarray, q_near: np.ndarray, what: str) -> np.ndarray:
        """The arm's q (7) with X_WE = PoseMap.to_transform(x), near ``q_near``."""
        plant = self.plant
        p_WE = np.asarray(x[:3]) + np.asarray(POSE_CENTRE)
        R_WE = RotationMatrix(so3_exp(np.asarray(x[3:])) @ R_HOME.matrix())
        ik = InverseKinematics(plant, with_joint_limits=True)
        ik.AddPositionConstraint(self.frame, np.zeros(3), plant.world_frame(),
                                 p_WE - POSITION_TOLERANCE, p_WE + POSITION_TOLERANCE)
        ik.AddOrientationConstraint(self.frame, RotationMatrix(), plant.world_frame(), R_WE, ORIENTATION_TOLERANCE)
        q = ik.q()
        prog = ik.prog()
        full = np.array(HOME_Q, dtype=float)
        full[self.arm] = q_near
        fingers = np.setdiff1d(np.arange(plant.num_positions()), self.arm)
        prog.AddBoundingBoxConstraint(full[fingers], full[fingers], q[fingers])
        prog.AddQuadraticErrorCost(np.eye(len(q)), full, q)
        for nudge in _GUESS_NUDGES:     # SNOPT now and then stalls at its iteration limit: nudge the guess
            guess = full.copy()
            guess[self.arm] += nudge
            result = Solve(prog, guess)
            if result.is_success():
                break
        else:
            raise NCDSError(f"inverse kinematics failed for {what}: TCP at {np.round(p_WE, 4).tolist()} m, "
                            f"r = {np.round(x[3:], 3).tolist()} rad ({result.get_solution_result()})")
        return self._refine(result.GetSolution(q)[self.arm], p_WE, R_WE.matrix())

    def _refine(self, q_arm: np.ndarray, p_WE: np.ndarray, R_WE: np.ndarray, steps: int = 4) -> np.ndarray:
        """Gauss-Newton steps on the TCP pose error (the solver meets the orientation bound only to
        ~1e-3 rad, as Drake's bound is on 1 − cos θ): q ← q + J⁺ [Log(R_d Rᵀ); p_d − p]."""
        full = np.array(HOME_Q, dtype=float)
        world = self.plant.world_frame()
        for _ in range(steps):
            full[self.arm] = q_arm
            self.plant.SetPositions(self._context, full)
            X = self.frame.CalcPoseInWorld(self._context)
            error = np.concatenate([so3_log(R_WE @ X.rotation().matrix().T), p_WE - X.translation()])
            if np.abs(error).max() < 1e-11:
                break
            J = self.plant.CalcJacobianSpatialVelocity(self._context, JacobianWrtVariable.kQDot, self.frame,
                                                       np.zeros(3), world, world)[:, self.arm]
            q_arm = q_arm + np.linalg.lstsq(J, error, rcond=None)[0]
        return q_arm

    def pose_states(self, q_arm: np.ndarray) -> np.ndarray:
        """FK: the pose states x (T, 6) of arm configurations (T, 7)."""
        q_arm = np.atleast_2d(q_arm)
        out = np.zeros((len(q_arm), 6))
        full = np.array(HOME_Q, dtype=float)
        for i, q in enumerate(q_arm):
            full[self.arm] = q
            self.plant.SetPositions(self._context, full)
            X = self.frame.CalcPoseInWorld(self._context)
            out[i] = _pose_state(X.translation(), so3_log(X.rotation().matrix() @ R_HOME.matrix().T))
        return out


def _solve_demo(ik: PoseIK, x_design: np.ndarray, v_design: np.ndarray, target: np.ndarray, q_end: np.ndarray,
                t: np.ndarray, what: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """IK of every sample from the end backwards (``q_end`` at the target); returns FK states
    (the last one exactly ``target``), velocities (the last one exactly 0) and q."""
    q = np.zeros((len(x_design), 7))
    q[-1] = q_end
    for i in range(len(x_design) - 2, -1, -1):
        q[i] = ik.solve_pose(x_design[i], q[i + 1], f"{what}, sample {i}")
    ik.check_limits(q, np.gradient(q, t, axis=0, edge_order=2), what)
    x = ik.pose_states(q)
    error = np.abs(x - x_design).max()
    if error > 1e-8:
        raise NCDSError(f"{what}: the FK of the IK solutions is {error:.2e} off the designed path")
    x[-1] = target          # exact up to rounding (sin π ≠ 0 in floating point): make it exact
    v = v_design.copy()
    v[-1] = 0.0
    return x, v, q


def make_demos(samples: int = SAMPLES, duration: float = DURATION) -> dict:
    """The grasp and drop demonstrations as flat arrays (``grasp_*``, ``drop_*``, targets)."""
    if int(samples) < 10 or not duration > 0:
        raise NCDSError(f"need samples >= 10 and duration > 0, got {samples} and {duration}")
    ik = PoseIK()
    t, s, s_dot = _time_law(int(samples), float(duration))
    targets, x_drop = grasp_targets(), drop_target()
    q_drop = ik.solve_pose(x_drop, np.asarray(HOME_Q[:7]), "the drop pose")
    out = {f"{task}_{key}": [] for task in ("grasp", "drop") for key in ("x", "xdot", "t", "q", "labels")}
    for k, target in enumerate(targets):
        q_grasp = ik.solve_pose(target, np.asarray(HOME_Q[:7]), f"grasp pose {k}")
        for task, path, end, q_end in (("grasp", lambda i: grasp_path(i, target, s, s_dot), target, q_grasp),
                                       ("drop", lambda i: drop_path(i, target, s, s_dot), x_drop, q_drop)):
            for i in range(len(GRASP_STARTS_W)):
                x_design, v_design = path(i)
                x, v, q = _solve_demo(ik, x_design, v_design, end, q_end, t, f"{task} demo {i} of position {k}")
                for key, value in (("x", x), ("xdot", v), ("t", t.copy()), ("q", q), ("labels", k)):
                    out[f"{task}_{key}"].append(value)
    data = {}
    for task in ("grasp", "drop"):
        data[f"{task}_lengths"] = np.array([len(x) for x in out[f"{task}_x"]], dtype=np.int64)
        data[f"{task}_labels"] = np.array(out[f"{task}_labels"], dtype=np.int64)
        for key in ("x", "xdot", "t", "q"):
            data[f"{task}_{key}"] = np.concatenate(out[f"{task}_{key}"])
    data.update(grasp_targets=targets, drop_target=x_drop,
                positions_W=np.column_stack([OBJECT_POSITIONS_W, np.full(len(OBJECT_POSITIONS_W), GRASP_Z)]))
    return data


def make_snapshots(per_position: int = SNAPSHOTS, seed: int = 0, size=IMAGE_SIZE, postures=None) -> dict:
    """``per_position`` rendered snapshots per object position, each its own sampled variation,
    the Panda at a random one of ``postures`` (9-entry q; default ``HOME_Q`` only): the
    grasp demos' start postures, so the image at a run's start looks like a training one."""
    if int(per_position) < 1:
        raise NCDSError(f"need at least 1 snapshot per position, got {per_position}")
    rng = np.random.default_rng(seed)
    postures = np.atleast_2d(HOME_Q if postures is None else postures)
    images, labels, xy, yaw, colours = [], [], [], [], []
    for k in range(len(OBJECT_POSITIONS_W)):
        for _ in range(int(per_position)):
            variation = sample_variation(rng, k)
            images.append(render_snapshot(variation, postures[rng.integers(len(postures))], size))
            labels.append(k)
            xy.append(variation.object_xy)
            yaw.append(variation.yaw)
            colours.append(variation.rgba)
    return {"images": np.stack(images), "labels": np.array(labels, dtype=np.int64), "object_xy": np.array(xy),
            "object_yaw": np.array(yaw), "colours": np.array(colours)}


def snapshot_postures(demos: dict, along: int = 0, seed: int = 0) -> np.ndarray:
    """The Panda postures the snapshots are taken at (9-entry q): the 7 grasp starts, and
    ``along`` postures from random samples of random grasp demos of any position (the arm
    anywhere in the image, uncorrelated with where the toy lies). With ``along=40`` the
    frozen small CNN's held-out label accuracy fell well below that of the starts alone
    (docs/benchmarks/conditional.md), so the bundled set uses the starts only: the paper's
    "initial image"."""
    firsts = np.concatenate([[0], np.cumsum(demos["grasp_lengths"])[:-1]])
    starts = firsts[demos["grasp_labels"] == 0]
    rng = np.random.default_rng(seed)
    picks = rng.integers(0, len(demos["grasp_q"]), along)
    return np.array([np.r_[demos["grasp_q"][i], HOME_Q[7:]] for i in np.r_[starts, starts, picks]])


def make_vision_set(per_position: int = SNAPSHOTS, samples: int = SAMPLES, seed: int = 0,
                    size=IMAGE_SIZE) -> dict:
    """The whole set as a dict of arrays (the layout of ``models/demos/vision_grasp.npz``)."""
    data = make_demos(samples)
    data.update(make_snapshots(per_position, seed, size, postures=snapshot_postures(data)))
    data.update(format=np.array(FORMAT), version=np.array(VERSION), seed=np.array(int(seed)),
                camera_X_WC=CAMERA_X_WC.GetAsMatrix4(), camera_fov_y=np.array(float(CAMERA_FOV_Y)),
                home_q=np.array(HOME_Q))
    return data


def save_vision_set(data: dict, path=None):
    """Write ``data`` (from :func:`make_vision_set`) as a compressed npz, atomically."""
    return write_npz(default_path() if path is None else path, data)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m ncds_drake.systems.generators.vision_set",
                                     description="Regenerate the vision grasp-and-drop set.")
    parser.add_argument("--out", default=None, help=f"output file (default {default_path()})")
    parser.add_argument("--snapshots", type=int, default=SNAPSHOTS, help="per object position")
    parser.add_argument("--samples", type=int, default=SAMPLES, help="per demonstration")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    start = time.perf_counter()
    try:
        data = make_vision_set(args.snapshots, args.samples, args.seed)
    except NCDSError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    path = save_vision_set(data, args.out)
    print(f"wrote {path} ({path.stat().st_size / 1e6:.2f} MB) in {time.perf_counter() - start:.1f} s: "
          f"{len(data['images'])} snapshots {data['images'].shape[2]}×{data['images'].shape[1]}, "
          f"{len(data['grasp_lengths'])} grasp and {len(data['drop_lengths'])} drop demos")
    return 0


if __name__ == "__main__":
    sys.exit(main())
