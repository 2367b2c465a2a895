"""A latent skill as a Drake system: ambient state → encode → latent field → decoded velocity."""

import numpy as np
import torch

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
        - latent_state
        - manifold_distance

    ``state`` (D) is the measured ambient state. Each period it is encoded,
    u = Φ⁻¹(x) = [z, z_e], the latent field and the transition give u̇, and the decoded
    velocity ẋ (D) is held on ``velocity``. ``latent_state`` (d) is z, and
    ``manifold_distance`` (1) is ‖z_e‖, the distance to the decoder's manifold in flow units:
    a state far off the manifold is reported there, never projected. ``compile=True`` runs
    the query through ``torch.compile`` (``LatentSkill.compile``).
    """

    def __init__(self, skill, rate: float = 100.0, compile: bool = False):
        if not skill.is_latent or skill.is_conditional:
            raise NCDSError(f"LatentSkillSystem needs an unconditional latent skill, got a {skill.kind} skill; "
                            "use skill_system(skill) for any kind")
        super().__init__(skill, rate)
        if compile and skill.compile_error is None:
            skill.compile()
        self._latent = self.DeclareDiscreteState(skill.latent_dim)
        self._distance = self.DeclareDiscreteState(1)
        self.declare_updates()
        self.DeclareStateOutputPort("latent_state", self._latent)
        self.DeclareStateOutputPort("manifold_distance", self._distance)

    def query(self, context, x: torch.Tensor) -> dict:
        with torch.no_grad():
            v, u = self.skill.query(x)
        u = u[0].double().numpy()
        d = self.skill.latent_dim
        return {self._velocity: v[0].double().numpy(), self._latent: u[:d], self._distance: [np.linalg.norm(u[d:])]}
