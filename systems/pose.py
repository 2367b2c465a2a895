"""Between the robot and a 6-D pose skill: X_WE ↔ x = [p; r] and ẋ → the TCP's spatial velocity.

Conventions. E is the ``panda_tcp`` frame, c_W a workspace centre and R_home the hand-down
orientation RollPitchYaw(π, 0, 0). The skill state is

    x = [p_WE − c_W (m); r (rad)],  r = Log(R_WE R_homeᵀ)  (first cover, ``ncds_drake.lie``),

so R_WE = Exp(r) R_home, and a skill velocity ẋ = [ṗ; ṙ] is the spatial velocity
V_WE = [ω; v] = [J_l(r) ṙ; ṗ] in W (J_l the left Jacobian of SO(3)). ``PoseState`` turns
the measured X_WE into x, ``PoseCommand`` the skill's ẋ into the controller's V_WE.
"""

from dataclasses import dataclass

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform, RollPitchYaw, RotationMatrix
from pydrake.systems.framework import LeafSystem

from ncds_drake.latent.lie import so3_exp, so3_left_jacobian, so3_log

POSE_UNITS = "m, rad"
POSE_CENTRE = (0.45, 0.0, 0.35)                      # c_W [m]
R_HOME = RotationMatrix(RollPitchYaw(np.pi, 0.0, 0.0))  # hand pointing down


@dataclass(frozen=True)
class PoseMap:
    """x = [p_WE − c_W; Log(R_WE R_homeᵀ)] ↔ X_WE."""

    centre_W: tuple = POSE_CENTRE
    R_home: RotationMatrix = R_HOME

    def to_state(self, X_WE: RigidTransform) -> np.ndarray:
        R = X_WE.rotation().matrix() @ self.R_home.matrix().T
        return np.concatenate([X_WE.translation() - np.asarray(self.centre_W), so3_log(R)])

    def to_transform(self, x) -> RigidTransform:
        x = np.asarray(x, dtype=np.float64)
        R = so3_exp(x[3:]) @ self.R_home.matrix()
        return RigidTransform(RotationMatrix(R), x[:3] + np.asarray(self.centre_W))

    def to_world_positions(self, x) -> np.ndarray:
        return np.asarray(x)[..., :3] + np.asarray(self.centre_W)

    @staticmethod
    def spatial_velocity(x, x_dot) -> np.ndarray:
        """V_WE = [ω; v] = [J_l(r) ṙ; ṗ]."""
        return np.concatenate([so3_left_jacobian(x[3:]) @ x_dot[3:], x_dot[:3]])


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
        output.SetFromVector(self.pose_map.to_state(self._X.Eval(context)))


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
