"""The modulation x̂̇ = G(x) f(x) (paper eq. modulation) as a Drake LeafSystem."""

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import Context, LeafSystem, ValueProducer

from ncds_drake.errors import NCDSError
from ncds_drake.safety.modulation import as_obstacles, modulate
from ncds_drake.systems.fault import checked_mode, fault_error, port_problem
from ncds_drake.validate import positive, positive_int


class ModulationSystem(LeafSystem):
    """Bends a nominal velocity around convex obstacles (Huber et al. modulation).

    .. pydrake_system::

        name: ModulationSystem
        input_ports:
        - state
        - velocity
        - obstacles
        - obstacle_velocities
        output_ports:
        - velocity
        - fault

    - ``state`` (D): the measured state x.
    - ``velocity`` (D): the nominal velocity f(x), e.g. a skill's field.
    - ``obstacles`` (abstract, a Python list of :class:`~ncds_drake.modulation.Sphere`,
      ``Ellipsoid`` or ``Cylinder``): the obstacles now, so they can move during a
      simulation. When the port has no value (not connected, not fixed) the list given to
      the constructor is used.
    - ``obstacle_velocities`` (K·D, K the constructor's obstacles): their velocities, stacked,
      for moving obstacles: the velocity relative to them is modulated (``modulate``'s
      ``velocities``), so one coming at the hand pushes it away. Unconnected: at rest.
    - output ``velocity`` (D): G(x) f(x), see :func:`ncds_drake.modulation.modulate`; with
      ``target`` (the skill's x*), f's direction is first turned towards it near the
      obstacles (``safety.convergence``), which frees a hand held on a boundary where the
      field's tangential part changes sign.

    A state inside an obstacle, or NaN or inf on an input, raises ``RuntimeError`` with the
    reason, which stops a simulation there (``on_fault="raise"``), or sends a zero velocity
    with ``fault`` = [1.0] (``"stop"``, ``ncds_drake.systems.fault``).

    ``period`` [s] (None: outputs computed from the inputs whenever they are evaluated, a
    direct feedthrough) holds the outputs between periodic updates (a zero-order hold, as a
    skill system holds its field): the station's chain runs the modulation at the field's
    rate, so a 1 kHz plant does not recompute it every step (the hand moves ≲ 2 mm per 5 ms
    hold, well inside a cylinder's margin).
    """

    def __init__(self, obstacles, dim: int, reactivity: float = 1.0, on_fault: str = "raise", target=None,
                 period: float | None = None):
        super().__init__()
        self.on_fault = checked_mode(on_fault)
        self._dim = positive_int(dim, "dim")
        self._target = None
        if target is not None:
            self._target = np.asarray(target, dtype=np.float64)
            if self._target.shape != (self._dim,) or not np.all(np.isfinite(self._target)):
                raise NCDSError(f"ModulationSystem: the target must be {self._dim} finite numbers, got "
                                f"{np.shape(target)}")
        self._reactivity = positive(reactivity, "reactivity")
        self._obstacles = self._checked(obstacles)
        self._state = self.DeclareVectorInputPort("state", self._dim)
        self._velocity = self.DeclareVectorInputPort("velocity", self._dim)
        self._obstacles_port = self.DeclareAbstractInputPort(
            "obstacles", AbstractValue.Make(list(self._obstacles)))
        self._velocities_port = self.DeclareVectorInputPort("obstacle_velocities", len(self._obstacles) * self._dim)
        self._result = self.DeclareCacheEntry(
            "modulated velocity, fault flag",
            ValueProducer(allocate=AbstractValue.Make((np.zeros(self._dim), False)).Clone, calc=self._calc),
            {self.all_input_ports_ticket()})
        if period is None:
            self.DeclareVectorOutputPort("velocity", self._dim,
                                         lambda context, out: out.SetFromVector(self._result.Eval(context)[0]),
                                         prerequisites_of_calc={self._result.ticket()})
            self.DeclareVectorOutputPort("fault", 1,
                                         lambda context, out: out.SetAtIndex(0, float(self._result.Eval(context)[1])),
                                         prerequisites_of_calc={self._result.ticket()})
            return
        self._held_velocity = self.DeclareDiscreteState(self._dim)
        self._held_fault = self.DeclareDiscreteState(1)
        self.DeclarePeriodicDiscreteUpdateEvent(positive(period, "period"), 0.0, self._hold)
        self.DeclareInitializationDiscreteUpdateEvent(self._hold)
        self.DeclareStateOutputPort("velocity", self._held_velocity)
        self.DeclareStateOutputPort("fault", self._held_fault)

    def _hold(self, context: Context, discrete_state):
        velocity, fault = self._result.Eval(context)
        discrete_state.get_mutable_vector(self._held_velocity).SetFromVector(velocity)
        discrete_state.get_mutable_vector(self._held_fault).SetAtIndex(0, float(fault))

    @property
    def obstacles(self) -> list:
        """The obstacles used while the "obstacles" port has no value."""
        return list(self._obstacles)

    def _checked(self, obstacles) -> list:
        items = as_obstacles(obstacles)
        for k, obs in enumerate(items):
            if obs.dim != self._dim:
                raise NCDSError(f"obstacles[{k}] is {obs.dim}-D but this ModulationSystem has dim={self._dim}")
        return items

    def _current_obstacles(self, context: Context) -> list:
        if not self._obstacles_port.HasValue(context):
            return self._obstacles
        try:
            return self._checked(self._obstacles_port.Eval(context))
        except NCDSError as exc:
            raise NCDSError(f"input port 'obstacles': {exc}") from None

    def _calc(self, context: Context, value):
        try:
            x, f = self._state.Eval(context), self._velocity.Eval(context)
            velocities = None
            if self._velocities_port.HasValue(context):
                velocities = self._velocities_port.Eval(context)
            problem = port_problem(self._state, x) or port_problem(self._velocity, f) or (
                None if velocities is None else port_problem(self._velocities_port, velocities))
            if problem is not None:
                raise NCDSError(problem)
            obstacles = self._current_obstacles(context)
            if velocities is not None:
                if len(obstacles) * self._dim != len(velocities):
                    raise NCDSError(f"input port 'obstacle_velocities' has {len(velocities)} entries for "
                                    f"{len(obstacles)} obstacles of dimension {self._dim}")
                velocities = velocities.reshape(len(obstacles), self._dim)
            value.set_value((modulate(obstacles, x, f, self._reactivity, velocities, self._target), False))
        except NCDSError as exc:
            if self.on_fault == "raise":
                raise fault_error(self, context, str(exc)) from None
            value.set_value((np.zeros(self._dim), True))
