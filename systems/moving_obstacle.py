"""Obstacles that move towards the hand: the robustness campaign's moving obstacles.

Each centre c_k pursues the hand at a constant speed s during [start, stop):
c_k ← c_k + min(s Δt, ‖d‖) d/‖d‖, d = p_hand − c_k (in the table plane when ``planar``), one
step every ``period`` seconds (discrete state), so it never moves faster than s. A centre
does not step closer than ``keep_clear_distance`` to the point ``keep_clear_of`` (the
skill's target), which would leave the target unreachable. The motion of a run (start
centres, s, the window, the kept-clear point) is set in the Context by :meth:`set_motion`,
so one Diagram serves many runs.

:class:`PlanarCylinders` hands the centres and their velocities to a planar ``ModulationSystem``
as the discs it avoids, in the skill's coordinates; the modulation then bends the velocity
relative to them (``modulate``'s ``velocities``: f(x) − ċ, Khansari-Zadeh & Billard 2012).
"""

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import BasicVector, LeafSystem

from ncds_drake.errors import NCDSError
from ncds_drake.safety.modulation import Cylinder


class PursuingObstacles(LeafSystem):
    """K obstacle centres (world, m) moving towards the hand (module docstring).

    .. pydrake_system::

        name: PursuingObstacles
        input_ports:
        - hand_position
        output_ports:
        - centres
        - velocities

    ``hand_position`` (3): p_WE, the hand the obstacles pursue; ``centres`` (3·K): the
    centres now, stacked; ``velocities`` (3·K): their velocities over the last step [m/s].
    """

    def __init__(self, centres, period: float = 1e-3, planar: bool = False):
        super().__init__()
        centres = np.atleast_2d(np.asarray(centres, dtype=float))
        if centres.ndim != 2 or centres.shape[1] != 3 or not np.all(np.isfinite(centres)):
            raise NCDSError(f"PursuingObstacles: centres must be (K, 3) finite world points [m], got {centres.shape}")
        if not (np.isfinite(period) and period > 0):
            raise NCDSError(f"PursuingObstacles: period must be a positive number of seconds, got {period}")
        self._k, self._period, self._planar = len(centres), float(period), bool(planar)
        self._hand = self.DeclareVectorInputPort("hand_position", 3)
        self._centres = self.DeclareDiscreteState(centres.ravel())
        self._velocities = self.DeclareDiscreteState(np.zeros(centres.size))
        # speed [m/s], start [s], stop [s], the kept-clear point (3) [m] and distance [m]
        self._motion = self.DeclareNumericParameter(BasicVector([0.0, 0.0, 0.0, 0.0, 0.0, 0.0, -1.0]))
        self.DeclarePeriodicDiscreteUpdateEvent(self._period, 0.0, self._step)
        self.DeclareStateOutputPort("centres", self._centres)
        self.DeclareStateOutputPort("velocities", self._velocities)

    @property
    def num_obstacles(self) -> int:
        return self._k

    def set_motion(self, context, centres, speed: float, start: float, stop: float, keep_clear_of=(0.0, 0.0, 0.0),
                   keep_clear_distance: float = -1.0) -> None:
        """Start this run's obstacles at ``centres`` (K, 3) and let them pursue the hand at
        ``speed`` [m/s] during [start, stop) [s]; ``context`` is this system's."""
        centres = np.asarray(centres, dtype=float).reshape(self._k, 3)
        values = np.r_[speed, start, stop, keep_clear_of, keep_clear_distance]
        if not np.all(np.isfinite(centres)) or not np.all(np.isfinite(values)) or speed < 0:
            raise NCDSError(f"PursuingObstacles: centres and motion must be finite, speed >= 0; got speed {speed}, "
                            f"window [{start}, {stop}), centres {centres.tolist()}")
        context.SetDiscreteState(self._centres, centres.ravel())
        context.SetDiscreteState(self._velocities, np.zeros(centres.size))
        context.get_mutable_numeric_parameter(self._motion).SetFromVector(values)

    def _step(self, context, discrete_state):
        speed, start, stop, *keep = context.get_numeric_parameter(self._motion).value()
        t = context.get_time()
        if not (start <= t < stop) or speed == 0.0:
            discrete_state.set_value(self._velocities, np.zeros(3 * self._k))
            return
        keep_point, keep_distance = np.asarray(keep[:3]), keep[3]
        before = context.get_discrete_state(self._centres).value().reshape(self._k, 3)
        centres = before.copy()
        d = self._hand.Eval(context) - centres
        if self._planar:
            d[:, 2] = 0.0
        for k in range(self._k):
            gap = float(np.linalg.norm(d[k]))
            if gap == 0.0:
                continue
            moved = centres[k] + min(speed * self._period, gap) * d[k] / gap
            if np.linalg.norm(moved - keep_point) >= keep_distance:
                centres[k] = moved
        discrete_state.set_value(self._centres, centres.ravel())
        discrete_state.set_value(self._velocities, ((centres - before) / self._period).ravel())


class PlanarCylinders(LeafSystem):
    """World centres (3·K) → the discs a planar ``ModulationSystem`` avoids (its abstract
    ``obstacles`` port): ``Cylinder(to_skill(c_k), radius_k / scale, margin = margin_k / scale)``
    in the skill's coordinates of the ``TableMap``; world velocities (3·K) → their table-plane
    velocities in skill units (2·K, its ``obstacle_velocities`` port)."""

    def __init__(self, table_map, radii, margins):
        super().__init__()
        self._map = table_map
        self._radii = np.asarray(radii, dtype=float) / table_map.scale
        self._margins = np.asarray(margins, dtype=float) / table_map.scale
        initial = [Cylinder(center=np.zeros(2), radius=r, margin=m) for r, m in zip(self._radii, self._margins)]
        self._centres = self.DeclareVectorInputPort("centres", 3 * len(self._radii))
        self._velocities = self.DeclareVectorInputPort("velocities", 3 * len(self._radii))
        self.DeclareAbstractOutputPort("obstacles", lambda: AbstractValue.Make(initial), self._calc,
                                       prerequisites_of_calc={self._centres.ticket()})
        self.DeclareVectorOutputPort("velocities", 2 * len(self._radii), self._calc_velocities,
                                     prerequisites_of_calc={self._velocities.ticket()})

    def _calc_velocities(self, context, output):
        output.SetFromVector(self._map.velocity_to_skill(self._velocities.Eval(context).reshape(-1, 3)).ravel())

    def _calc(self, context, output):
        centres = self._centres.Eval(context).reshape(-1, 3)
        output.set_value([Cylinder(center=self._map.to_skill(c), radius=r, margin=m)
                          for c, r, m in zip(centres, self._radii, self._margins)])
