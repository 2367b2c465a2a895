"""Grasp, then drop: one skill's velocity until its equilibrium is reached, then another's."""

import numpy as np
from pydrake.systems.framework import BasicVector, LeafSystem

from ncds_drake.systems.fault import checked_mode, fault_error, port_problem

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
        - fault

    ``phase`` is 0 while grasping, 1 once dropping. The switch is checked every ``period``.
    NaN or inf on an input raises ``RuntimeError`` (``on_fault="raise"``), or sends a zero
    ``velocity`` with ``fault`` = [1.0] and holds the phase (``"stop"``,
    ``ncds_drake.systems.fault``).
    """

    def __init__(self, dim: int, period: float, tolerance: float = SWITCH_TOLERANCE, speed: float = SPEED_SETTLED,
                 on_fault: str = "raise"):
        super().__init__()
        self.on_fault = checked_mode(on_fault)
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
        self.DeclareVectorOutputPort("fault", 1, lambda context, out: out.SetAtIndex(0, float(self._problem(context)
                                                                                              is not None)))

    def _problem(self, context) -> str | None:
        ports = (self._x, self._vg, self._xg, self._vd)
        return next(filter(None, (port_problem(port, port.Eval(context)) for port in ports)), None)

    def _checked(self, context) -> bool:
        """True when every input is usable; else raises (``"raise"``) or returns False."""
        problem = self._problem(context)
        if problem is not None and self.on_fault == "raise":
            raise fault_error(self, context, problem)
        return problem is None

    def _update(self, context, discrete_state):
        if context.get_discrete_state(self._phase).GetAtIndex(0) > 0 or not self._checked(context):
            return
        x, v = self._x.Eval(context), self._vg.Eval(context)
        near = np.linalg.norm(x[:3] - self._xg.Eval(context)[:3]) < self.tolerance
        if near and np.linalg.norm(v[:3]) < self.speed:
            discrete_state.get_mutable_vector(self._phase).SetAtIndex(0, 1.0)

    def _calc_velocity(self, context, output: BasicVector):
        if not self._checked(context):
            output.SetZero()
            return
        dropping = context.get_discrete_state(self._phase).GetAtIndex(0) > 0
        output.SetFromVector((self._vd if dropping else self._vg).Eval(context))
