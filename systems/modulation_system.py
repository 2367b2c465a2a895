"""The modulation x̂̇ = G(x) f(x) (paper eq. modulation) as a Drake LeafSystem."""

from pydrake.common.value import AbstractValue
from pydrake.systems.framework import BasicVector, Context, LeafSystem

from ncds_drake.errors import NCDSError
from ncds_drake.safety.modulation import as_obstacles, modulate
from ncds_drake.validate import positive, positive_int


class ModulationSystem(LeafSystem):
    """Bends a nominal velocity around convex obstacles (Huber et al. modulation).

    .. pydrake_system::

        name: ModulationSystem
        input_ports:
        - state
        - velocity
        - obstacles
        output_ports:
        - velocity

    - ``state`` (D): the measured state x.
    - ``velocity`` (D): the nominal velocity f(x), e.g. a skill's field.
    - ``obstacles`` (abstract, a Python list of :class:`~ncds_drake.modulation.Sphere`,
      ``Ellipsoid`` or ``Cylinder``): the obstacles now, so they can move during a
      simulation. When the port has no value (not connected, not fixed) the list given to
      the constructor is used.
    - output ``velocity`` (D): G(x) f(x), see :func:`ncds_drake.modulation.modulate`.

    A state inside an obstacle raises ``RuntimeError`` with the message of the
    :class:`~ncds_drake.errors.NCDSError`, which stops a simulation there.
    """

    def __init__(self, obstacles, dim: int, reactivity: float = 1.0):
        super().__init__()
        self._dim = positive_int(dim, "dim")
        self._reactivity = positive(reactivity, "reactivity")
        self._obstacles = self._checked(obstacles)
        self._state = self.DeclareVectorInputPort("state", self._dim)
        self._velocity = self.DeclareVectorInputPort("velocity", self._dim)
        self._obstacles_port = self.DeclareAbstractInputPort(
            "obstacles", AbstractValue.Make(list(self._obstacles)))
        self.DeclareVectorOutputPort("velocity", self._dim, self._calc_velocity)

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
            raise RuntimeError(f"ModulationSystem input port 'obstacles': {exc}") from exc

    def _calc_velocity(self, context: Context, output: BasicVector):
        x = self._state.Eval(context)
        f = self._velocity.Eval(context)
        try:
            output.SetFromVector(modulate(self._current_obstacles(context), x, f, self._reactivity))
        except NCDSError as exc:
            raise RuntimeError(f"ModulationSystem: {exc}") from exc
