"""The queries a Drake system makes, as modules ``torch.export`` traces (``export.graph``'s forms).

- a plain skill: x ↦ ẋ, ``export.graph.field_module`` itself;
- a latent skill: x ↦ [ẋ, u], ``export.graph.LatentField`` returning the chart coordinates
  u = Φ⁻¹(x) beside ẋ (the system's ``latent_state`` and ``manifold_distance``);
- a modulated skill: [x, o] ↦ [ẋ, u, S_D, S_O], the obstacle centres o (K·P) an input beside
  the state (moving an obstacle never recompiles). S and ∇S are ``SafetyField``'s own torch
  code (``guards_and_gradients``: d forward-mode JVPs, ``modulation``) with the decoder μ in
  ``LatentField``'s traceable form. The tangential field and guides are not compiled.

Each computes in float64 with the skill's weights (a float64 copy).
"""

import torch
import torch.nn.functional as F
from torch import nn

from ncds_drake.errors import NCDSError
from ncds_drake.export.graph import LatentField, field_module


class LatentQueryModule(nn.Module):
    """x (1, D) ↦ [ẋ, u] (1, 2D) of a latent skill."""

    def __init__(self, skill):
        super().__init__()
        self.field = field_module(skill)
        self.latent_dim = skill.latent_dim

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        f = self.field
        u = f.chart_inverse(x)
        x_dot = f.push_forward(u, f.chart_velocity(u, f.latent(u[:, :self.latent_dim])))
        return torch.cat([x_dot, u], dim=-1)


class ModulatedQueryModule(nn.Module):
    """[x, o] (1, D + K·P) ↦ [ẋ, u, S_D, S_O] (1, 2D + 2) of a modulated skill."""

    def __init__(self, skill):
        super().__init__()
        field = skill.to(torch.float64).field
        if field.config.tangential and field.obstacles:
            raise NCDSError("the tangential field (SafetyConfig(tangential=True)) is not compiled; "
                            "run this modulated skill without compiling")
        self.safety = field
        self.latent = LatentField(field.skill)
        for p in self.latent.parameters():
            p.requires_grad_(False)
        self.dim, self.latent_dim = field.skill.dim, field.skill.latent_dim
        self.obstacles, self.position_dim = len(field.obstacles), field.position_dim
        _, radii, weights, alphas = field.parameters()
        self.register_buffer("radii", radii)
        self.register_buffer("weights", weights)
        self.register_buffer("alphas", alphas)

    def decode(self, z: torch.Tensor) -> torch.Tensor:
        """μ(z) = Φ(Pad z)."""
        return self.latent.chart(F.pad(z, (0, self.dim - self.latent_dim)))

    def forward(self, xo: torch.Tensor) -> torch.Tensor:
        x, o = xo[:, :self.dim], xo[0, self.dim:].reshape(self.obstacles, self.position_dim)
        f = self.latent
        u = f.chart_inverse(x)
        z = u[:, :self.latent_dim].clone(memory_format=torch.contiguous_format)   # JVP tangents need z's layout
        S, grad = self.safety.guards_and_gradients(z, o, self.radii, self.weights, self.alphas, self.decode)
        z_dot = self.safety.modulation(z, f.latent(z), S, grad)
        return torch.cat([f.push_forward(u, f.chart_velocity(u, z_dot)), u, S], dim=-1)


def query_module(skill) -> nn.Module:
    """The traceable query of a plain, latent or modulated skill (module docstring)."""
    if skill.kind == "modulated":
        return ModulatedQueryModule(skill).eval()
    if skill.kind == "latent":
        return LatentQueryModule(skill).eval()
    return field_module(skill)
