"""The obstacle-aware latent skill: a latent skill inside its Riemannian safety region.

It wraps a :class:`~ncds_drake.skills.latent.LatentSkill` and a
:class:`~ncds_drake.safety.field.SafetyField`: in the chart u = [z, z_e],

    ż = s(‖z_e‖) f̂(z; o),   f̂ = G_O (G_D f + β g)   (eq. modulation_riemannian),
    ż_e = −k z_e,           ẋ = J_Φ(u) u̇,

so the decoded motion stays on the demonstrations' region and out of the obstacles. Its
condition is the obstacle centres o (K, P) in the skill's position coordinates (``None``:
the field's own), so moving an obstacle is a new condition, never a change of the skill.
"""

import numpy as np
import torch

from ncds_drake.safety.field import SafetyField
from ncds_drake.skills.base import Field, SkillBase
from ncds_drake.skills.latent import LatentSkill


class ModulatedSkill(SkillBase, kind="modulated"):
    """ẋ of a latent skill modulated by a safety field (module docstring)."""

    is_latent = True
    is_conditional = True

    def __init__(self, field: SafetyField):
        self.field = field
        self.skill: LatentSkill = field.skill
        self.dataset = self.skill.dataset
        self.metadata = self.skill.metadata

    @property
    def dim(self) -> int:
        return self.skill.dim

    @property
    def latent_dim(self) -> int:
        return self.skill.latent_dim

    @property
    def target(self) -> np.ndarray:
        return self.skill.target

    @property
    def dtype(self) -> torch.dtype:
        return self.skill.dtype

    @property
    def obstacle_size(self) -> int:
        """K·P, the entries of a flattened condition."""
        return len(self.field.obstacles) * self.field.position_dim

    def to(self, dtype: torch.dtype) -> "ModulatedSkill":
        f = self.field
        return ModulatedSkill(SafetyField(self.skill.to(dtype), f.obstacles, f.config, f.metric.variance,
                                          f.position_start, f.alphas))

    def bind(self, condition) -> "ModulatedSkill":
        """The skill with its obstacles at ``condition`` (a field of its own; the skill stays conditional)."""
        return self if condition is None else ModulatedSkill(self.field.moved(condition))

    def compile(self) -> "ModulatedSkill":
        """Compile the latent skill's chart passes and the field's S and ∇S (``torch.compile``)."""
        if self.skill.compile_error is None:
            self.skill.compile()
        if self.field.compile_error is None:
            self.field.compile()
        return self

    def modulated(self, condition):
        """z ↦ f̂(z) at the obstacle centres ``condition`` (checked once)."""
        centres = None if condition is None else self.field.check_centres(condition)
        return lambda z: self.field.modulate(z, self.skill.latent_field(z), centres)[0]

    def query(self, x: torch.Tensor, condition=None) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """(ẋ (B, D), u (B, D), [S_D, S_O] (B, 2)) at ambient states x (B, D)."""
        sk = self.skill
        u = sk.chart_coordinates(x)
        z = u[:, :sk.latent_dim].contiguous()
        f_hat, S = self.field.modulate(z, sk.latent_field(z), condition)
        return sk.push_forward(u, sk.chart_velocity(u, f_hat)), u, S

    def field_at(self, condition, batch: int) -> Field:
        centres = None if condition is None else self.field.check_centres(condition)
        return lambda x: self.query(x, centres)[0]

    def chart_rollout(self, x, steps, dt, method, condition) -> torch.Tensor:
        """Modulated integral curves (in the chart, decoded); a start inside an obstacle is refused."""
        self.field.check_start(x.double().numpy(), condition)
        return self.skill.chart_rollout(x, steps, dt, method, None, latent_velocity=self.modulated(condition))

    def payload(self) -> dict:
        return {"latent": self.skill.to_dict(), "safety": self.field.to_dict()}

    @classmethod
    def from_payload(cls, d: dict, path) -> "ModulatedSkill":
        return cls(SafetyField.from_dict(LatentSkill.from_payload(d["latent"], path), d["safety"]))
