"""Grasp, then drop: one skill's velocity until its equilibrium is reached, then another's."""

import numpy as np
from pydrake.systems.framework import BasicVector, LeafSystem

SPEED_SETTLED = 0.02      # PhaseSwitch: slower than this [m/s] …
SWITCH_TOLERANCE = 0.01   # … and within this of the grasp equilibrium [m]


class PhaseSwitch(LeafSystem):
    """Grasp velocity until the grasp is reached, then the drop velocity (latched).

    .. pydrake_system::

        name: PhaseSwitch
        input_ports:
        - state
        - grasp_velocity
        - grasp_equilibrium
        - drop_velocity
        output_ports:
        - velocity
        - phase

    ``phase`` is 0 while grasping, 1 once dropping. The switch is checked every ``period``.
    """

    def __init__(self, dim: int, period: float, tolerance: float = SWITCH_TOLERANCE, speed: float = SPEED_SETTLED):
        super().__init__()
        self.tolerance, self.speed = float(tolerance), float(speed)
        self._x = self.DeclareVectorInputPort("state", dim)
        self._vg = self.DeclareVectorInputPort("grasp_velocity", dim)
        self._xg = self.DeclareVectorInputPort("grasp_equilibrium", dim)
        self._vd = self.DeclareVectorInputPort("drop_velocity", dim)
        self._phase = self.DeclareDiscreteState(1)
        self.DeclarePeriodicDiscreteUpdateEvent(period, 0.0, self._update)
        self.DeclareVectorOutputPort("velocity", dim, self._calc_velocity,
                                     prerequisites_of_calc={self._vg.ticket(), self._vd.ticket(),
                                                            self.discrete_state_ticket(self._phase)})
        self.DeclareStateOutputPort("phase", self._phase)

    def _update(self, context, discrete_state):
        if context.get_discrete_state(self._phase).GetAtIndex(0) > 0:
            return
        x, v = self._x.Eval(context), self._vg.Eval(context)
        near = np.linalg.norm(x[:3] - self._xg.Eval(context)[:3]) < self.tolerance
        if near and np.linalg.norm(v[:3]) < self.speed:
            discrete_state.get_mutable_vector(self._phase).SetAtIndex(0, 1.0)

    def _calc_velocity(self, context, output: BasicVector):
        dropping = context.get_discrete_state(self._phase).GetAtIndex(0) > 0
        output.SetFromVector((self._vd if dropping else self._vg).Eval(context))
