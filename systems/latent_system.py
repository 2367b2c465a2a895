"""A latent skill as a Drake system: ambient state → encode → latent field → decoded velocity."""

import numpy as np

from ncds_drake.errors import NCDSError
from ncds_drake.systems.skill_base import SkillSystem


class LatentSkillSystem(SkillSystem):
    """ẋ = J_Φ(u) u̇ of a :class:`~ncds_drake.skills.latent.LatentSkill`, every 1/rate seconds.

    .. pydrake_system::

        name: LatentSkillSystem
        input_ports:
        - state
        output_ports:
        - velocity
        - update_seconds
        - fault
        - latent_state
        - manifold_distance

    ``state`` (D) is the measured ambient state. Each period it is encoded,
    u = Φ⁻¹(x) = [z, z_e], the latent field and the transition give u̇, and the decoded
    velocity ẋ (D) is held on ``velocity``. ``latent_state`` (d) is z, and
    ``manifold_distance`` (1) is ‖w‖ = ‖z_e − e(z)‖, the distance to the sheet the transition
    attracts to (the decoder's manifold bent through the target, ``latent.sheet``; ‖z_e‖
    without one), in flow units: a state far off it is reported there, never projected. The query is the skill's
    ``fast_query``: float64 numpy, or with ``compile=True`` its AOTInductor package from the
    compile cache (``LatentSkill.compile``: compiled the first time on a machine, minutes;
    loaded after, about a second), both checked against the eager query in float64.
    """

    numpy_state = True

    def __init__(self, skill, rate: float | None = None, compile: bool = False, on_fault: str = "raise"):
        if not skill.is_latent or skill.is_conditional:
            raise NCDSError(f"LatentSkillSystem needs an unconditional latent skill, got a {skill.kind} skill; "
                            "use skill_system(skill) for any kind")
        super().__init__(skill, rate, on_fault)
        if compile and skill.compiled is None:
            skill.compile(progress=True)
        self._latent = self.DeclareDiscreteState(skill.latent_dim)
        self._distance = self.DeclareDiscreteState(1)
        self.declare_updates()
        self.DeclareStateOutputPort("latent_state", self._latent)
        self.DeclareStateOutputPort("manifold_distance", self._distance)

    def query(self, context, x: np.ndarray) -> dict:
        v, u = self.skill.fast_query(x)
        d = self.skill.latent_dim
        return {self._velocity: v[0], self._latent: u[0, :d], self._distance: self.skill.sheet_distance(u)}
