"""A latent skill as a Drake system: ambient state → encode → latent field → decoded velocity."""

import numpy as np
import torch
from pydrake.systems.framework import LeafSystem

from ncds_drake.errors import NCDSError
from ncds_drake.latent_skill import LatentSkill
from ncds_drake.validate import as_states


class LatentSkillSystem(LeafSystem):
    """ẋ = J_Φ(u) u̇ of a :class:`~ncds_drake.latent_skill.LatentSkill`, every 1/rate seconds.

    .. pydrake_system::

        name: LatentSkillSystem
        input_ports:
        - state
        output_ports:
        - velocity
        - latent_state
        - manifold_distance

    ``state`` (D) is the measured ambient state. Each period it is encoded,
    u = Φ⁻¹(x) = [z, z_e], the latent field and the transition give u̇, and the decoded
    velocity ẋ (D) is held on ``velocity`` (zero-order hold). ``latent_state`` (d) is z, and
    ``manifold_distance`` (1) is ‖z_e‖, the distance to the decoder's manifold in flow units:
    a state far off the manifold is reported there, never projected. ``compile=True`` runs
    the query through ``torch.compile`` (see ``LatentSkill.compile``).
    """

    def __init__(self, skill: LatentSkill, rate: float = 200.0, compile: bool = False):
        super().__init__()
        if not isinstance(skill, LatentSkill):
            raise NCDSError(f"LatentSkillSystem needs a LatentSkill, got {type(skill).__name__}; "
                            "use VelocityFieldSystem for a plain skill")
        if not (np.isfinite(rate) and rate > 0):
            raise NCDSError(f"field rate must be a positive number of Hz, got {rate}")
        if compile:
            skill.compile()
        self.skill, self.rate = skill, float(rate)
        D, d = skill.dim, skill.latent_dim
        self._state = self.DeclareVectorInputPort("state", D)
        self._velocity = self.DeclareDiscreteState(D)
        self._latent = self.DeclareDiscreteState(d)
        self._distance = self.DeclareDiscreteState(1)
        self.DeclarePeriodicDiscreteUpdateEvent(1.0 / self.rate, 0.0, self._update)
        self.DeclareInitializationDiscreteUpdateEvent(self._update)
        self.DeclareStateOutputPort("velocity", self._velocity)
        self.DeclareStateOutputPort("latent_state", self._latent)
        self.DeclareStateOutputPort("manifold_distance", self._distance)

    def _update(self, context, discrete_state):
        try:
            x, _ = as_states(self._state.Eval(context), self.skill.dim)
            with torch.no_grad():
                v, u = self.skill.query(torch.from_numpy(x).to(self.skill.dtype))
            v, u = v[0].double().numpy(), u[0].double().numpy()
            if not np.all(np.isfinite(v)):
                raise NCDSError("the decoded velocity is not finite")
        except NCDSError as exc:
            raise RuntimeError(f"LatentSkillSystem at t={context.get_time():.3f} s: {exc}") from None
        d = self.skill.latent_dim
        discrete_state.get_mutable_vector(self._velocity).SetFromVector(v)
        discrete_state.get_mutable_vector(self._latent).SetFromVector(u[:d])
        discrete_state.get_mutable_vector(self._distance).SetFromVector([np.linalg.norm(u[d:])])


def log_manifold_distance(builder, field_system, loggers: dict, period: float = 0.01) -> None:
    """Log ‖z_e‖ when the field system is a ``LatentSkillSystem`` (so runs can report it)."""
    if field_system.HasOutputPort("manifold_distance"):
        from pydrake.systems.primitives import LogVectorOutput
        loggers["manifold_distance"] = LogVectorOutput(field_system.GetOutputPort("manifold_distance"), builder, period)


def manifold_report(loggers: dict, context) -> dict:
    """The largest and the final distance to the decoder's manifold during a run (latent skills)."""
    if "manifold_distance" not in loggers:
        return {}
    r = loggers["manifold_distance"].FindLog(context).data().ravel()
    return {"manifold_distance_max": float(r.max()), "manifold_distance_final": float(r[-1])}
