"""The Panda V-shape dataset: joint-space demonstrations of drawing a V on the table.

The paper's robot dataset ("joint-space trajectories of a 7-DoF robot drawing a V shape on
the table", Table comparison_results, column "7 DoF Robot") is not public, so this module
makes its stand-in with Drake's inverse kinematics on the bundled Panda:

* Each demonstration's tool-centre-point (TCP) path is a V at ``DRAWING_HEIGHT`` above the
  table: from its own start point down one arm to its bottom vertex and up the other arm
  to ONE common end point. The second arms all lie on one line through the end point, so
  every demonstration arrives with the same heading; the corner is a small circular fillet.
* The hand points down and its yaw faces the direction of motion (the hand's x axis is
  the TCP's heading); around the corner the yaw blends from one arm's heading to the
  other's with a smoothstep over ``YAW_BLEND`` metres either side, so joint 7 stays well
  inside its velocity limit.
* Timing: the TCP moves at ``SPEED`` and slows to rest over the last ``STOP_DISTANCE`` by
  a cosine velocity profile, so only the target has zero velocity (the demonstrations
  start in motion, as after the paper's preprocessing drops the slow first samples).
* Every sample is one IK problem: position and orientation constraints, joint limits, a
  quadratic cost to stay near the neighbouring sample's q, warm-started from it. The
  target q* is solved once; each demonstration is then solved from its end backwards,
  so all of them end exactly at q* (with zero velocity).
* Joint velocities are the second-order finite-difference derivative of the joint path on
  its own time stamps (``numpy.gradient``, central inside, one-sided at the ends).

``python -m ncds_drake.systems.generators.panda_v`` regenerates ``models/demos/panda_v.npz``,
which ``ncds_drake.data.robot.load_panda_v`` reads without pydrake.
"""

import argparse
import sys

import numpy as np
from pydrake.math import RollPitchYaw, RotationMatrix
from pydrake.multibody.inverse_kinematics import InverseKinematics
from pydrake.multibody.plant import MultibodyPlant
from pydrake.solvers import Solve

from ncds_drake.data.robot import FORMAT, VERSION, default_path
from ncds_drake.errors import NCDSError
from ncds_drake.files import write_npz
from ncds_drake.systems.stations.panda import ARM_JOINTS, HOME_Q, TCP_FRAME, add_panda, add_table

DRAWING_HEIGHT = 0.03        # TCP above the table top [m]
SPEED = 0.1                  # TCP drawing speed [m/s]
STOP_DISTANCE = 0.04         # the TCP comes to rest over this last stretch [m]
FILLET_RADIUS = 0.015        # radius of the rounded V corner [m]
YAW_BLEND = 0.08             # the yaw turns over ± this arclength around the corner [m]
END_POINT = np.array([0.60, 0.18])     # the common end of every V (world xy) [m]
END_HEADING = np.deg2rad(42.0)         # heading of every V's second arm [rad]
POSITION_TOLERANCE = 1e-6    # IK position bound [m]
ORIENTATION_TOLERANCE = 1e-5  # IK orientation bound [rad]


def hand_down(yaw: float) -> RotationMatrix:
    """R_WE of a hand pointing straight down whose x axis has heading ``yaw`` in W."""
    return RotationMatrix(RollPitchYaw(np.pi, 0.0, yaw))


def _wrap(angle):
    return (np.asarray(angle) + np.pi) % (2 * np.pi) - np.pi


def _smoothstep(u):
    u = np.clip(u, 0.0, 1.0)
    return u * u * (3.0 - 2.0 * u)


class VPath:
    """A V on the table plane: start → vertex → end, the corner a circular fillet.

    ``at(s)`` gives the xy position, the heading of motion and the hand's yaw at arclength
    ``s`` (metres from the start). The yaw is the first arm's heading, then turns by the
    V's turning angle with a smoothstep over ``yaw_blend`` either side of the corner's middle.
    """

    def __init__(self, start, vertex, end, fillet_radius: float = FILLET_RADIUS, yaw_blend: float = YAW_BLEND):
        self.start, self.vertex, self.end = (np.asarray(p, dtype=float) for p in (start, vertex, end))
        self.fillet_radius, self.yaw_blend = float(fillet_radius), float(yaw_blend)
        u1, u2 = self.vertex - self.start, self.end - self.vertex
        l1, l2 = np.linalg.norm(u1), np.linalg.norm(u2)
        self.u1, self.u2 = u1 / l1, u2 / l2
        self.headings = (float(np.arctan2(self.u1[1], self.u1[0])), float(np.arctan2(self.u2[1], self.u2[0])))
        self.turn = float(_wrap(self.headings[1] - self.headings[0]))
        tangent = self.fillet_radius * np.tan(abs(self.turn) / 2)    # vertex → where the arc meets an arm
        if not (0.05 < abs(self.turn) < np.pi - 0.05) or tangent + self.yaw_blend > min(l1, l2):
            raise NCDSError(f"V path {self.start.tolist()} → {self.vertex.tolist()} → {self.end.tolist()}: "
                            "the arms are too short or too straight for the fillet and the yaw blend")
        self._side = np.sign(self.turn)
        self._t1 = self.vertex - tangent * self.u1
        self._centre = self._t1 + self.fillet_radius * self._side * np.array([-self.u1[1], self.u1[0]])
        self._s1 = l1 - tangent                                    # arclength where the arc begins
        self._s_arc = self.fillet_radius * abs(self.turn)
        self.length = float(l1 + l2 - 2 * tangent + self._s_arc)

    def at(self, s) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        s = np.asarray(s, dtype=float)
        on_arc = np.clip(s - self._s1, 0.0, self._s_arc)
        after = np.clip(s - self._s1 - self._s_arc, 0.0, None)
        phi = on_arc / self.fillet_radius * self._side             # heading turned so far
        radial = self._t1 - self._centre
        c, sn = np.cos(phi), np.sin(phi)
        arc = self._centre + np.stack([c * radial[0] - sn * radial[1], sn * radial[0] + c * radial[1]], -1)
        line1 = self.start + np.minimum(s, self._s1)[..., None] * self.u1
        xy = np.where((s <= self._s1)[..., None], line1, arc) + after[..., None] * self.u2
        corner = self._s1 + self._s_arc / 2
        yaw = self.headings[0] + self.turn * _smoothstep((s - corner + self.yaw_blend) / (2 * self.yaw_blend))
        return xy, _wrap(self.headings[0] + phi), _wrap(yaw)


def arclength_schedule(length: float, samples: int, speed: float = SPEED,
                       stop_distance: float = STOP_DISTANCE) -> tuple[np.ndarray, np.ndarray]:
    """Time stamps t (samples,) and arclengths s(t): constant ``speed``, then a cosine stop.

    Over the last ``stop_distance`` the speed is speed·(1 + cos(π τ/T_s))/2, which brings
    the TCP to rest at s = length with zero velocity and acceleration (T_s = 2·stop/speed).
    """
    t_stop = 2.0 * stop_distance / speed
    t_cruise = (length - stop_distance) / speed
    t = np.linspace(0.0, t_cruise + t_stop, samples)
    tau = np.clip(t - t_cruise, 0.0, t_stop)
    s = speed * np.minimum(t, t_cruise) + 0.5 * speed * (tau + t_stop / np.pi * np.sin(np.pi * tau / t_stop))
    s[-1] = length
    return t, s


def v_paths(n_demos: int, seed: int = 0) -> list[VPath]:
    """``n_demos`` Vs sharing the end point and the second arm's line; starts and vertices vary."""
    rng = np.random.default_rng(seed)
    u2 = np.array([np.cos(END_HEADING), np.sin(END_HEADING)])
    spread = np.linspace(-1.0, 1.0, n_demos) if n_demos > 1 else np.zeros(1)
    paths = []
    for k in range(n_demos):
        vertex = END_POINT - (0.27 + 0.02 * rng.uniform(-1, 1)) * u2
        angle = np.deg2rad(-42.0 + 9.0 * spread[k] + 1.5 * rng.uniform(-1, 1))    # vertex → start
        arm = 0.26 + 0.03 * rng.uniform(-1, 1)
        start = vertex + arm * np.array([np.cos(angle), np.sin(angle)])
        paths.append(VPath(start, vertex, END_POINT.copy()))
    return paths


class PandaIK:
    """Hand-down IK of the bundled Panda's TCP, one sample at a time (fingers closed)."""

    def __init__(self):
        self.plant = MultibodyPlant(0.0)
        add_panda(self.plant)
        add_table(self.plant)
        self.plant.Finalize()
        self.frame = self.plant.GetFrameByName(TCP_FRAME)
        self.arm = np.array([self.plant.GetJointByName(j).position_start() for j in ARM_JOINTS])
        self.lower = self.plant.GetPositionLowerLimits()[self.arm]
        self.upper = self.plant.GetPositionUpperLimits()[self.arm]
        self.velocity_limit = self.plant.GetVelocityUpperLimits()[self.arm]
        self._context = self.plant.CreateDefaultContext()

    def solve(self, p_WE: np.ndarray, yaw: float, q_near: np.ndarray, what: str) -> np.ndarray:
        """The arm's q (7) with the TCP at ``p_WE`` and the hand down at ``yaw``, near ``q_near``."""
        plant = self.plant
        ik = InverseKinematics(plant, with_joint_limits=True)
        ik.AddPositionConstraint(self.frame, np.zeros(3), plant.world_frame(),
                                 p_WE - POSITION_TOLERANCE, p_WE + POSITION_TOLERANCE)
        ik.AddOrientationConstraint(self.frame, RotationMatrix(), plant.world_frame(), hand_down(yaw),
                                    ORIENTATION_TOLERANCE)
        q = ik.q()
        prog = ik.prog()
        full = np.array(HOME_Q, dtype=float)
        full[self.arm] = q_near
        fingers = np.setdiff1d(np.arange(plant.num_positions()), self.arm)
        prog.AddBoundingBoxConstraint(full[fingers], full[fingers], q[fingers])
        prog.AddQuadraticErrorCost(np.eye(len(q)), full, q)
        prog.SetInitialGuess(q, full)
        result = Solve(prog)
        if not result.is_success():
            raise NCDSError(f"inverse kinematics failed for {what}: TCP at {np.round(p_WE, 4).tolist()} m, "
                            f"hand down at yaw {np.rad2deg(yaw):.1f}° ({result.get_solver_id().name()}: "
                            f"{result.get_solution_result()})")
        return result.GetSolution(q)[self.arm]

    def tcp(self, q_arm: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """FK: TCP positions (T, 3) and hand yaws (T,) of arm configurations (T, 7)."""
        q_arm = np.atleast_2d(q_arm)
        full = np.tile(np.array(HOME_Q, dtype=float), (len(q_arm), 1))
        full[:, self.arm] = q_arm
        p, yaw = np.zeros((len(q_arm), 3)), np.zeros(len(q_arm))
        for i, q in enumerate(full):
            self.plant.SetPositions(self._context, q)
            X = self.frame.CalcPoseInWorld(self._context)
            p[i] = X.translation()
            R = X.rotation().matrix()
            yaw[i] = np.arctan2(R[1, 0], R[0, 0])
        return p, yaw

    def check_limits(self, q: np.ndarray, qdot: np.ndarray, what: str) -> None:
        """Joint position and velocity limits of the bundled model (NCDSError if violated)."""
        if np.any(q < self.lower - 1e-9) or np.any(q > self.upper + 1e-9):
            j = np.unravel_index(np.argmax(np.maximum(self.lower - q, q - self.upper)), q.shape)[1]
            raise NCDSError(f"{what}: {ARM_JOINTS[j]} leaves its limits [{self.lower[j]}, {self.upper[j]}] rad")
        ratio = np.abs(qdot) / self.velocity_limit
        if np.any(ratio > 1.0):
            j = int(np.unravel_index(np.argmax(ratio), ratio.shape)[1])
            raise NCDSError(f"{what}: {ARM_JOINTS[j]} moves at {np.abs(qdot[:, j]).max():.3f} rad/s, above its "
                            f"limit {self.velocity_limit[j]} rad/s")


def make_panda_v(n_demos: int = 7, samples: int = 200, seed: int = 0) -> dict:
    """The dataset as a dict of arrays (the layout of ``models/demos/panda_v.npz``).

    Keys: ``q`` (N, 7) rad, ``qdot`` (N, 7) rad/s, ``t`` (N,) s, ``lengths`` (n_demos,),
    ``tcp`` (N, 3) m, ``yaw`` (N,) rad, ``q_target`` (7,), ``tcp_target`` (3,) and
    scalar settings; demonstrations are stacked in order. Raises NCDSError if any IK
    fails or a joint limit is violated.
    """
    if int(n_demos) < 1 or int(samples) < 10:
        raise NCDSError(f"need n_demos >= 1 and samples >= 10, got {n_demos} and {samples}")
    ik = PandaIK()
    paths = v_paths(int(n_demos), seed)
    z = DRAWING_HEIGHT
    q_star = ik.solve(np.r_[END_POINT, z], END_HEADING, np.asarray(HOME_Q[:7]), "the target")
    out = {k: [] for k in ("q", "qdot", "t", "tcp", "yaw")}
    for k, path in enumerate(paths):
        t, s = arclength_schedule(path.length, int(samples))
        xy, _heading, yaw = path.at(s)
        p = np.column_stack([xy, np.full(len(s), z)])
        q = np.zeros((len(s), 7))
        q[-1] = q_star
        for i in range(len(s) - 2, -1, -1):     # from the target backwards: every demo ends at q*
            q[i] = ik.solve(p[i], yaw[i], q[i + 1], f"demo {k}, sample {i}")
        qdot = np.gradient(q, t, axis=0, edge_order=2)
        qdot[-1] = 0.0
        ik.check_limits(q, qdot, f"demo {k}")
        for key, value in zip(("q", "qdot", "t", "tcp", "yaw"), (q, qdot, t, p, yaw)):
            out[key].append(value)
    lengths = np.array([len(t) for t in out["t"]])
    data = {key: np.concatenate(value) for key, value in out.items()}
    data.update(lengths=lengths, q_target=q_star, tcp_target=np.r_[END_POINT, z],
                format=np.array(FORMAT), version=np.array(VERSION), seed=np.array(int(seed)),
                drawing_height=np.array(z), speed=np.array(SPEED), yaw_blend=np.array(YAW_BLEND),
                q_lower=ik.lower, q_upper=ik.upper)
    return data


def save_panda_v(data: dict, path=None):
    """Write ``data`` (from :func:`make_panda_v`) as a compressed npz, atomically."""
    return write_npz(default_path() if path is None else path, data)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m ncds_drake.systems.generators.panda_v",
                                     description="Regenerate the Panda V-shape joint-space dataset.")
    parser.add_argument("--out", default=None, help=f"output file (default {default_path()})")
    parser.add_argument("--demos", type=int, default=7)
    parser.add_argument("--samples", type=int, default=200)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    try:
        data = make_panda_v(args.demos, args.samples, args.seed)
    except NCDSError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    path = save_panda_v(data, args.out)
    durations = data["t"][np.cumsum(data["lengths"]) - 1]
    print(f"wrote {path}: {len(data['lengths'])} demos, {len(data['t'])} samples, "
          f"{durations.min():.2f}-{durations.max():.2f} s each at {SPEED} m/s, "
          f"max |qdot| {np.abs(data['qdot']).max():.2f} rad/s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
