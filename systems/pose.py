"""Between the robot and a 6-D pose skill: X_WE ↔ x = [p; r] and ẋ → the TCP's spatial velocity.

Conventions. E is the ``panda_tcp`` frame, c_W a workspace centre and R_home the hand-down
orientation RollPitchYaw(π, 0, 0). The skill state is

    x = [p_WE − c_W (m); r (rad)],  r = Log(R_WE R_homeᵀ)  (first cover, ``ncds_drake.lie``),

so R_WE = Exp(r) R_home, and a skill velocity ẋ = [ṗ; ṙ] is the spatial velocity
V_WE = [ω; v] = [J_l(r) ṙ; ṗ] in W (J_l the left Jacobian of SO(3)). ``PoseState`` turns
the measured X_WE into x, ``PoseCommand`` the skill's ẋ into the controller's V_WE; both run
at every plant step (the command's J_l(r) is the measured r's), so they take Drake's angle–axis
and a closed-form J_l(r) ṙ on one state rather than the batched, validating ``lie`` maps.
"""

import math
from dataclasses import dataclass
from functools import cached_property

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform, RollPitchYaw, RotationMatrix
from pydrake.systems.framework import LeafSystem

from ncds_drake.latent.lie import so3_exp, so3_log

POSE_UNITS = "m, rad"
POSE_CENTRE = (0.45, 0.0, 0.35)                      # c_W [m]
R_HOME = RotationMatrix(RollPitchYaw(np.pi, 0.0, 0.0))  # hand pointing down
# Below this angle J_l's coefficients are Taylor series, as in ``lie.so3_left_jacobian``.
SMALL_ANGLE = 1e-4
# Within this of π ``lie.so3_log`` takes the axis from the symmetric part and fixes the sign
# at π; there the measured state uses it, elsewhere Drake's angle–axis agrees to rounding.
NEAR_PI = 0.5


def left_jacobian_times(r, w) -> np.ndarray:
    """J_l(r) w = w + a r×w + b r×(r×w), a = (1 − cos ζ)/ζ², b = (ζ − sin ζ)/ζ³ (ζ = ‖r‖),
    for one r and w (3,): ``so3_left_jacobian(r) @ w`` without forming the matrix."""
    r0, r1, r2 = r.tolist()
    w0, w1, w2 = w.tolist()
    theta = math.sqrt(r0 * r0 + r1 * r1 + r2 * r2)
    if theta < SMALL_ANGLE:
        t2 = theta ** 2
        a, b = 0.5 - t2 / 24 + t2 ** 2 / 720, 1 / 6 - t2 / 120 + t2 ** 2 / 5040
    else:
        a, b = (1 - math.cos(theta)) / theta ** 2, (theta - math.sin(theta)) / theta ** 3
    c0, c1, c2 = r1 * w2 - r2 * w1, r2 * w0 - r0 * w2, r0 * w1 - r1 * w0          # r × w
    d0, d1, d2 = r1 * c2 - r2 * c1, r2 * c0 - r0 * c2, r0 * c1 - r1 * c0          # r × (r × w)
    return np.array([w0 + a * c0 + b * d0, w1 + a * c1 + b * d1, w2 + a * c2 + b * d2])


@dataclass(frozen=True)
class PoseMap:
    """x = [p_WE − c_W; Log(R_WE R_homeᵀ)] ↔ X_WE."""

    centre_W: tuple = POSE_CENTRE
    R_home: RotationMatrix = R_HOME

    def to_state(self, X_WE: RigidTransform) -> np.ndarray:
        R = X_WE.rotation().matrix() @ self.R_home.matrix().T
        return np.concatenate([X_WE.translation() - np.asarray(self.centre_W), so3_log(R)])

    def measured_state(self, X_WE: RigidTransform) -> np.ndarray:
        """``to_state`` of a pose Drake computed (its rotation valid by construction), from
        Drake's angle–axis of R_WE R_homeᵀ; within NEAR_PI of π through ``so3_log``."""
        R = X_WE.rotation().multiply(self._R_home_inverse)
        angle_axis = R.ToAngleAxis()
        angle = angle_axis.angle()
        r = angle * angle_axis.axis() if angle < np.pi - NEAR_PI else so3_log(R.matrix())
        return np.concatenate([X_WE.translation() - self._centre, r])

    @cached_property
    def _R_home_inverse(self) -> RotationMatrix:
        return self.R_home.inverse()

    @cached_property
    def _centre(self) -> np.ndarray:
        return np.asarray(self.centre_W, dtype=np.float64)

    def to_transform(self, x) -> RigidTransform:
        x = np.asarray(x, dtype=np.float64)
        R = so3_exp(x[3:]) @ self.R_home.matrix()
        return RigidTransform(RotationMatrix(R), x[:3] + np.asarray(self.centre_W))

    def to_world_positions(self, x) -> np.ndarray:
        return np.asarray(x)[..., :3] + np.asarray(self.centre_W)

    @staticmethod
    def spatial_velocity(x, x_dot) -> np.ndarray:
        """V_WE = [ω; v] = [J_l(r) ṙ; ṗ]."""
        x, x_dot = np.asarray(x, dtype=np.float64), np.asarray(x_dot, dtype=np.float64)
        return np.concatenate([left_jacobian_times(x[3:], x_dot[3:]), x_dot[:3]])


class PoseState(LeafSystem):
    """The measured TCP pose as the skill state.

    .. pydrake_system::

        name: PoseState
        input_ports:
        - tcp_pose
        output_ports:
        - state

    ``tcp_pose`` is X_WE (``TcpPose``); ``state`` (6) is x = [p_WE − c_W; Log(R_WE R_homeᵀ)].
    """

    def __init__(self, pose_map: PoseMap = PoseMap()):
        super().__init__()
        self.pose_map = pose_map
        self._X = self.DeclareAbstractInputPort("tcp_pose", AbstractValue.Make(RigidTransform()))
        self.DeclareVectorOutputPort("state", 6, self._calc_state, prerequisites_of_calc={self._X.ticket()})

    def _calc_state(self, context, output):
        output.SetFromVector(self.pose_map.measured_state(self._X.Eval(context)))


class PoseCommand(LeafSystem):
    """Skill velocity ẋ = [ṗ; ṙ] at the state x → the controller's desired velocity and pose.

    .. pydrake_system::

        name: PoseCommand
        input_ports:
        - velocity
        - state
        output_ports:
        - desired_velocity
        - desired_pose

    ``desired_velocity`` (6) is V_WE = [J_l(r) ṙ; ṗ] in W. ``desired_pose`` is the skill's
    target pose X_WE*; it is not used on axes whose stiffness is zero.
    """

    def __init__(self, target, pose_map: PoseMap = PoseMap()):
        super().__init__()
        self.pose_map = pose_map
        self.X_WE_target = pose_map.to_transform(target)
        self._v = self.DeclareVectorInputPort("velocity", 6)
        self._x = self.DeclareVectorInputPort("state", 6)
        self.DeclareVectorOutputPort("desired_velocity", 6, self._calc_velocity,
                                     prerequisites_of_calc={self._v.ticket(), self._x.ticket()})
        self.DeclareAbstractOutputPort("desired_pose", lambda: AbstractValue.Make(RigidTransform()),
                                       self._calc_pose, prerequisites_of_calc={self.nothing_ticket()})

    def _calc_velocity(self, context, output):
        output.SetFromVector(self.pose_map.spatial_velocity(self._x.Eval(context), self._v.Eval(context)))

    def _calc_pose(self, context, output):
        output.set_value(self.X_WE_target)
