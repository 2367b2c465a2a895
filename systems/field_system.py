"""The skill's velocity field as a Drake system, sampled with a zero-order hold."""

import numpy as np
from pydrake.systems.framework import LeafSystem

from ncds_drake.errors import NCDSError
from ncds_drake.skill import Skill


class VelocityFieldSystem(LeafSystem):
    """ẋ = f(x) of a :class:`~ncds_drake.skill.Skill`, evaluated every 1/rate seconds.

    .. pydrake_system::

        name: VelocityFieldSystem
        input_ports:
        - state
        output_ports:
        - velocity

    ``state`` (D) is the *measured* skill state (e.g. from ``EndEffectorState``); at each
    period the field is evaluated there and held (zero-order hold) on ``velocity`` (D),
    in the skill's units. A conditional skill would add a ``condition`` input; the skills
    of this version have none. A non-finite state stops the simulation with an error.
    """

    def __init__(self, skill: Skill, rate: float = 200.0):
        super().__init__()
        if not (np.isfinite(rate) and rate > 0):
            raise NCDSError(f"field rate must be a positive number of Hz, got {rate}")
        self.skill = skill
        self.rate = float(rate)
        D = skill.dim
        self._state = self.DeclareVectorInputPort("state", D)
        held = self.DeclareDiscreteState(D)
        self.DeclarePeriodicDiscreteUpdateEvent(1.0 / self.rate, 0.0, self._update)
        self.DeclareInitializationDiscreteUpdateEvent(self._update)
        self.DeclareStateOutputPort("velocity", held)

    def _update(self, context, discrete_state):
        x = self._state.Eval(context)
        try:
            v = self.skill.velocity(x)
        except NCDSError as exc:
            raise RuntimeError(f"VelocityFieldSystem at t={context.get_time():.3f} s: {exc}") from None
        discrete_state.get_mutable_vector().SetFromVector(v)


def skill_field_system(skill, rate: float = 200.0, compile: bool = False) -> LeafSystem:
    """The field system a skill needs: ``LatentSkillSystem`` for a latent skill (``compile``
    applies to it), ``VelocityFieldSystem`` otherwise. Both have the ports ``state`` → ``velocity``."""
    from ncds_drake.latent_skill import LatentSkill
    from ncds_drake.systems.latent_system import LatentSkillSystem
    if isinstance(skill, LatentSkill):
        return LatentSkillSystem(skill, rate, compile=compile)
    return VelocityFieldSystem(skill, rate)
