"""Between the robot and a joint-space skill: the measured arm joints as the skill's state."""

from pydrake.systems.framework import LeafSystem

from ncds_drake.systems.stations.panda import ARM_JOINTS

N_ARM = len(ARM_JOINTS)


class JointState(LeafSystem):
    """The measured arm joints q (7) as a joint-space skill's state.

    .. pydrake_system::

        name: JointState
        input_ports:
        - plant_state
        output_ports:
        - state

    ``plant_state`` is the plant's [q; v]; ``state`` (7) the arm's q [rad].
    """

    def __init__(self, plant):
        super().__init__()
        self._arm_q = [plant.GetJointByName(name).position_start() for name in ARM_JOINTS]
        self._x = self.DeclareVectorInputPort("plant_state", plant.num_multibody_states())
        self.DeclareVectorOutputPort("state", N_ARM, self._calc_state, prerequisites_of_calc={self._x.ticket()})

    def _calc_state(self, context, output):
        output.SetFromVector(self._x.Eval(context)[self._arm_q])
