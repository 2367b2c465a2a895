"""A plain skill's velocity field as a Drake system, sampled with a zero-order hold."""

import torch

from ncds_drake.systems.skill_base import SkillSystem


class VelocityFieldSystem(SkillSystem):
    """ẋ = f(x) of an unconditional skill, evaluated every 1/rate seconds.

    .. pydrake_system::

        name: VelocityFieldSystem
        input_ports:
        - state
        output_ports:
        - velocity
        - update_seconds

    ``state`` (D) is the *measured* skill state (e.g. from ``EndEffectorState``); at each
    period the field is evaluated there and held on ``velocity`` (D), in the skill's units.
    """

    def __init__(self, skill, rate: float = 200.0):
        super().__init__(skill, rate)
        skill.check_no_condition(None)
        self.declare_updates()

    def query(self, context, x: torch.Tensor) -> dict:
        return {self._velocity: self.skill.velocity(x[0].double().numpy())}
