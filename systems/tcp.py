"""The tool centre point's pose from the plant state, computed once per state (cached).

The skills' state systems (planar, pose) read ``tcp_pose`` instead of running forward
kinematics each: one ``CalcPoseInWorld`` per plant state serves every reader.
"""

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.systems.framework import LeafSystem

from ncds_drake.systems.stations.panda import TCP_FRAME


class TcpPose(LeafSystem):
    """X_WE of the frame E (``panda_tcp``) in the world.

    .. pydrake_system::

        name: TcpPose
        input_ports:
        - plant_state
        output_ports:
        - tcp_pose
        - tcp_position

    ``plant_state`` is the plant's [q; v]; ``tcp_pose`` the abstract ``RigidTransform``
    X_WE and ``tcp_position`` (3) its translation p_WE [m]. A private plant context holds
    the state, so the plant's own context is never touched.
    """

    def __init__(self, plant, frame_name: str = TCP_FRAME):
        super().__init__()
        self._plant = plant
        self._plant_context = plant.CreateDefaultContext()
        self._frame_E = plant.GetFrameByName(frame_name)
        self._x = self.DeclareVectorInputPort("plant_state", plant.num_multibody_states())
        pose = self.DeclareAbstractOutputPort("tcp_pose", lambda: AbstractValue.Make(RigidTransform()),
                                              self._calc_pose, prerequisites_of_calc={self._x.ticket()})
        self.DeclareVectorOutputPort("tcp_position", 3, self._calc_position,
                                     prerequisites_of_calc={self._x.ticket()})
        self._pose = pose

    def _calc_pose(self, context, output):
        self._plant.SetPositionsAndVelocities(self._plant_context, self._x.Eval(context))
        output.set_value(self._frame_E.CalcPoseInWorld(self._plant_context))

    def _calc_position(self, context, output):
        output.SetFromVector(np.asarray(self._pose.Eval(context).translation()))
