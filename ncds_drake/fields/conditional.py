"""Conditional NCDS (CNCDS, paper Sec. CNCDS): one field for many tasks.

f(x; ϖ) = ẋ0 + ∫₀¹ Ĵ([x0 + t(x − x0), ϖ]) (x − x0) dt with
Ĵ([x, ϖ]) = −(J_θ([x, ϖ])ᵀ J_θ([x, ϖ]) + diag ε): at every fixed condition ϖ this is an
NCDS in x (any regulariser, Jacobian form and anchor of ``ncds.py``), so its designed
Jacobian is negative definite for every condition. ϖ is the encoder's embedding of the raw
condition (``conditions.py``). The equilibrium x*(ϖ), which the anchor follows, is

- ``common``: one target for every task (shape conditioning: LASA shapes end at 0);
- ``condition``: the last D entries of a raw vector condition, x* = ϖ[−D:] (target
  conditioning, x0 = x* with the ``target`` anchor, so f(x*) = 0 exactly);
- ``task``: the task's own target, Σ_k p_k x*_k with p the class probabilities (a label's
  are one-hot; an image's come from the classifier). Training uses the true task.

All in model coordinates y = (x − c)/s; ``center`` and ``scale`` map a raw target there.
"""

import dataclasses

import torch
from torch import nn

from ncds_drake.errors import NCDSError
from ncds_drake.fields.conditions import ConditionConfig, Encoded, make_encoder
from ncds_drake.fields.config import FieldConfig
from ncds_drake.fields.ncds import NCDS

EQUILIBRIA = ("common", "condition", "task")


class ConditionalNCDS(nn.Module):
    """An encoder and an NCDS whose networks take [x, ϖ] (see the module docstring)."""

    def __init__(self, config: FieldConfig, condition: ConditionConfig, equilibrium: str,
                 targets: torch.Tensor, center: torch.Tensor, scale: float):
        super().__init__()
        if config.model != "ncds":
            raise NCDSError(f"conditioning is built for the NCDS field (model 'ncds'); got {config.model!r}")
        if equilibrium not in EQUILIBRIA:
            raise NCDSError(f"unknown equilibrium {equilibrium!r}; expected one of {EQUILIBRIA}")
        D = config.dim
        if equilibrium == "condition" and (condition.kind != "vector" or condition.size < D):
            raise NCDSError(f"equilibrium 'condition' reads the target from the last D={D} entries of a "
                            f"vector condition; this condition is a {condition.kind} of size {condition.size}")
        if equilibrium == "task" and condition.kind == "vector":
            raise NCDSError("equilibrium 'task' needs task classes: a label or an image condition")
        targets = torch.as_tensor(targets, dtype=torch.float32).reshape(-1, D)
        self.config = dataclasses.replace(config, condition_dim=condition.out_dim)
        self.condition_config = condition
        self.equilibrium_rule = equilibrium
        self.encoder = make_encoder(condition)
        self.field = NCDS(self.config, target=targets.mean(dim=0))
        self.register_buffer("targets", targets.clone())
        self.register_buffer("center", torch.as_tensor(center, dtype=torch.float32).reshape(D))
        self.scale = float(scale)

    def train(self, mode: bool = True):
        super().train(mode)
        self.encoder.train(mode)
        return self

    def equilibrium(self, condition: torch.Tensor, encoded: Encoded,
                    task: torch.Tensor | None = None) -> torch.Tensor | None:
        """x*(ϖ) in model coordinates, (B, D); None for ``common`` (the field's own target).
        ``task`` (B,) gives the true tasks (training)."""
        if self.equilibrium_rule == "common":
            return None
        if self.equilibrium_rule == "condition":
            return (condition[:, -self.config.dim:].to(self.center.dtype) - self.center) / self.scale
        if task is not None:
            return self.targets[task]
        return encoded.weights() @ self.targets

    def velocity(self, x: torch.Tensor, encoded: Encoded, x_star: torch.Tensor | None) -> torch.Tensor:
        """f(x; ϖ) in model coordinates from an encoded condition and its equilibrium."""
        return self.field(x, condition=encoded.embedding, target=x_star)

    def forward(self, x: torch.Tensor, condition: torch.Tensor) -> torch.Tensor:
        """f(x; ϖ) for states (B, D) in model coordinates and checked raw conditions (B, …)."""
        encoded = self.encoder(condition)
        return self.velocity(x, encoded, self.equilibrium(condition, encoded))

    def jacobian_hat(self, x: torch.Tensor, condition: torch.Tensor) -> torch.Tensor:
        """The designed Ĵ([x, ϖ]) (B, D, D) at raw conditions."""
        embedding = self.encoder(condition).embedding
        return self.field.jacobian_hat(torch.cat([x, embedding], dim=-1))
