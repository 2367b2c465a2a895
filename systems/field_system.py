"""A plain skill's velocity field as a Drake system, sampled with a zero-order hold."""

import numpy as np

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
        - fault

    ``state`` (D) is the *measured* skill state (e.g. from ``EndEffectorState``); at each
    period the field is evaluated there and held on ``velocity`` (D), in the skill's units.
    With ``compile=True`` the default model's field runs from its native library
    (``Skill.compile``: built in seconds once per machine, then from the compile cache).
    """

    def __init__(self, skill, rate: float | None = None, on_fault: str = "raise", compile: bool = False):
        super().__init__(skill, rate, on_fault)
        skill.check_no_condition(None)
        if compile and getattr(skill, "compiled", None) is None:
            skill.compile(progress=True)
        self.declare_updates()

    numpy_state = True       # skill.velocity takes numpy: no tensor on the way

    def query(self, context, x: np.ndarray) -> dict:
        return {self._velocity: self.skill.velocity(x[0])}
