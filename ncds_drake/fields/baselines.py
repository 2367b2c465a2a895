"""Every velocity-field model a Skill can hold: NCDS and the ablation baselines.

- ``ncds``: the contractive-by-design field of ``ncds.py`` (any regulariser, Jacobian form,
  anchor; ``jacobian="unconstrained"`` drops the negativity for the paper's ablation);
- ``mlp``: a plain MLP ẋ = g(x), trained on velocities;
- ``node``: the same MLP trained as a Neural ODE: short demonstration segments are
  integrated with RK4 and their positions matched.
- ``potential`` and ``metric``: the certified variants of ``potential.py`` and ``metric.py``,
  whose contraction holds by construction (in the identity and a learned metric).
The baselines have no equilibrium by construction.
"""

import torch
from torch import nn

from ncds_drake.fields.config import FieldConfig
from ncds_drake.fields.contraction import mlp
from ncds_drake.fields.jacobian import jacobian_of


class MLPField(nn.Module):
    """ẋ = g(x), an MLP with the NCDS config's hidden layers and activation."""

    def __init__(self, config: FieldConfig, target: torch.Tensor | None = None):
        super().__init__()
        self.config = config
        self.net = mlp(config.dim, config.hidden, config.dim, config.activation)

    def forward(self, x: torch.Tensor, integrator: str | None = None, nodes: int | None = None) -> torch.Tensor:
        return self.net(x)

    def jacobian_hat(self, x: torch.Tensor) -> torch.Tensor:
        """No designed Jacobian: the network's own ∂g/∂x (autograd)."""
        return jacobian_of(self.net, x)

    def epsilon(self, x: torch.Tensor) -> torch.Tensor:
        return x.new_zeros(self.config.dim)

    def regularisation_loss(self, x: torch.Tensor) -> torch.Tensor:
        return x.new_zeros(())
