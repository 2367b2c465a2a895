"""Scripted disturbances: a constant push on one body for a time window."""

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.multibody.math import SpatialForce
from pydrake.multibody.plant import ExternallyAppliedSpatialForce
from pydrake.multibody.tree import BodyIndex
from pydrake.systems.framework import LeafSystem

from ncds_drake.errors import NCDSError


class PushSource(LeafSystem):
    """Pushes body B with the force ``force_W`` (N, in W) during [start, start + duration).

    The force acts at the point Bq given by ``p_BoBq_B`` (m, in B) with no added torque
    about Bq. Outside the window the list is empty.

    Output port ``spatial_forces``: a list of ``ExternallyAppliedSpatialForce``; connect
    it to ``plant.get_applied_spatial_force_input_port()``. It depends on time only.
    """

    def __init__(self, plant, body_name: str = "panda_hand", force_W=(20.0, 0.0, 0.0),
                 start: float = 1.0, duration: float = 0.2, p_BoBq_B=(0.0, 0.0, 0.0)):
        super().__init__()
        force_W = np.asarray(force_W, dtype=float)
        p_BoBq_B = np.asarray(p_BoBq_B, dtype=float)
        if force_W.shape != (3,) or not np.all(np.isfinite(force_W)):
            raise NCDSError(f"force_W must be 3 finite values (N, in W), got {force_W!r}")
        if p_BoBq_B.shape != (3,) or not np.all(np.isfinite(p_BoBq_B)):
            raise NCDSError(f"p_BoBq_B must be 3 finite values (m, in B), got {p_BoBq_B!r}")
        if not np.isfinite(start):
            raise NCDSError(f"start must be finite, got {start}")
        if not (np.isfinite(duration) and duration > 0):
            raise NCDSError(f"duration must be finite and > 0, got {duration}")
        if not plant.HasBodyNamed(body_name):
            names = sorted({plant.get_body(BodyIndex(i)).name() for i in range(plant.num_bodies())})
            raise NCDSError(f"the plant has no body named {body_name!r}; bodies: {', '.join(names)}")

        self._start = float(start)
        self._end = float(start) + float(duration)
        self._push = ExternallyAppliedSpatialForce()
        self._push.body_index = plant.GetBodyByName(body_name).index()
        self._push.p_BoBq_B = p_BoBq_B
        self._push.F_Bq_W = SpatialForce(tau=np.zeros(3), f=force_W)
        self.DeclareAbstractOutputPort(
            "spatial_forces", lambda: AbstractValue.Make([ExternallyAppliedSpatialForce()]),
            self._CalcSpatialForces, prerequisites_of_calc={self.time_ticket()})

    def is_pushing(self, time: float) -> bool:
        return self._start <= time < self._end

    def _CalcSpatialForces(self, context, output):
        output.set_value([self._push] if self.is_pushing(context.get_time()) else [])
