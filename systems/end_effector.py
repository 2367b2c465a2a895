"""Between the robot and a planar skill: measured TCP → skill state, skill velocity → TCP command."""

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform, RollPitchYaw, RotationMatrix
from pydrake.systems.framework import LeafSystem

from ncds_drake.systems.table_map import TableMap


class EndEffectorState(LeafSystem):
    """The measured tool-centre-point position, as a planar skill's state.

    .. pydrake_system::

        name: EndEffectorState
        input_ports:
        - tcp_pose
        output_ports:
        - state

    ``tcp_pose`` is X_WE (``TcpPose``); ``state`` (2) is p_WE projected onto the table
    plane in the skill's units (``TableMap.to_skill``).
    """

    def __init__(self, table_map: TableMap):
        super().__init__()
        self.table_map = table_map
        self._X = self.DeclareAbstractInputPort("tcp_pose", AbstractValue.Make(RigidTransform()))
        self.DeclareVectorOutputPort("state", 2, self._calc_state, prerequisites_of_calc={self._X.ticket()})

    def _calc_state(self, context, output):
        output.SetFromVector(self.table_map.to_skill(self._X.Eval(context).translation()))


class EndEffectorCommand(LeafSystem):
    """Skill velocity → the impedance controller's desired TCP velocity and pose.

    .. pydrake_system::

        name: EndEffectorCommand
        input_ports:
        - velocity
        output_ports:
        - desired_velocity
        - desired_pose

    ``velocity`` (2, skill units/s) becomes ``desired_velocity`` (6, [ω; v] in W, m/s) in
    the table plane. ``desired_pose`` holds the drawing height and the hand orientation
    ``R_WE`` (by default pointing straight down); its in-plane position is not used when
    the controller's in-plane stiffness is zero, so the field alone answers a push.
    """

    def __init__(self, table_map: TableMap, R_WE: RotationMatrix | None = None):
        super().__init__()
        self.table_map = table_map
        self._v = self.DeclareVectorInputPort("velocity", 2)
        self.DeclareVectorOutputPort("desired_velocity", 6, self._calc_velocity,
                                     prerequisites_of_calc={self._v.ticket()})
        R_WE = R_WE if R_WE is not None else RotationMatrix(RollPitchYaw(np.pi, 0.0, 0.0))
        self.X_WE_desired = RigidTransform(R_WE, table_map.to_world(np.zeros(2)))
        self.DeclareAbstractOutputPort("desired_pose", lambda: AbstractValue.Make(RigidTransform()),
                                       self._calc_pose, prerequisites_of_calc={self.nothing_ticket()})

    def _calc_velocity(self, context, output):
        output.SetFromVector(np.concatenate([np.zeros(3), self.table_map.velocity_to_world(self._v.Eval(context))]))

    def _calc_pose(self, context, output):
        output.set_value(self.X_WE_desired)
