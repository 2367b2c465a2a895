"""The NCDS vector field: f(x) = ẋ0 + ∫₀¹ Ĵ(x0 + t(x−x0)) (x−x0) dt (paper eq. integral).

Ĵ is the negative-definite Jacobian network of ``contraction.py``. Anchor modes:

- ``target``: x0 = x* (the demonstrations' common target), ẋ0 = 0, so f(x*) = 0 exactly.
  Then f(x)·(x − x*) = ∫ (x−x*)ᵀ Ĵ (x−x*) dt < 0: every integral curve approaches x*
  monotonically in Euclidean distance, and demonstrations that move away from the target
  for a while (LASA Angle, Sharpc) cannot be fit.
- ``learned``: x0 and ẋ0 trained with the network, as in the paper; the equilibrium is
  wherever f vanishes, near but not at x*.
- ``pinned``: x0 trained, and f(x) = F(x) − F(x*) with F the line integral from x0, so
  f(x*) = 0 exactly with the flexibility of ``learned``. Subtracting a constant leaves the
  realized Jacobian ∂f/∂x unchanged.

Conditioning (paper Sec. CNCDS): with ``condition_dim`` C > 0 every network takes [x, ϖ],
so Ĵ([x, ϖ]) = −(J_θ([x, ϖ])ᵀJ_θ([x, ϖ]) + diag ε) and the line integral runs in x at a
fixed ϖ. ``forward(x, condition, target)`` also takes the equilibrium x*(ϖ) per row; the
anchor follows it: x0 = x* for ``target``, x0 = x* + (x0 − x*_train) for the learned ones.
"""

import torch
from torch import nn

from ncds_drake.errors import NCDSError
from ncds_drake.fields.config import FieldConfig
from ncds_drake.fields.contraction import JacobianNetwork, SkewNetwork, apply_negative_definite, negative_definite
from ncds_drake.fields.integrate import line_integral
from ncds_drake.fields.ncds_numpy import numpy_ncds
from ncds_drake.fields.regularisation import make_regulariser


class NCDS(nn.Module):
    """A contractive-by-design velocity field ẋ = f(x) on R^D, in model coordinates.

    ``target`` is the equilibrium x* (and the initial x0 of the learned anchors).
    """

    def __init__(self, config: FieldConfig, target: torch.Tensor | None = None):
        super().__init__()
        self.config = config
        D, C = config.dim, config.condition_dim
        self.jacobian_net = JacobianNetwork(D, config.hidden, config.activation, C)
        x0 = torch.zeros(D) if target is None else torch.as_tensor(target, dtype=torch.float32).reshape(D)
        self.register_buffer("target", x0.clone())
        if config.anchor == "target":
            self.register_buffer("x0", x0.clone())
        else:
            self.x0 = nn.Parameter(x0.clone())
        if config.anchor == "learned":
            self.xdot0 = nn.Parameter(torch.zeros(D))
        else:
            self.register_buffer("xdot0", torch.zeros(D))
        self.regulariser = make_regulariser(config.regulariser, D, config.epsilon, config.beta,
                                            config.spread_cap, config.activation, config.epsilon_floor, C)
        self.skew_net = (SkewNetwork(D, config.hidden, config.activation, C)
                         if config.jacobian == "asymmetric" else None)

    def epsilon(self, x: torch.Tensor) -> torch.Tensor:
        """ε at x (or at [x, ϖ]): (D,) when it does not depend on x, else (N, D); always > 0."""
        return self.regulariser(x)

    def jacobian_hat(self, x: torch.Tensor) -> torch.Tensor:
        """The designed Jacobian Ĵ(x) = −(J_θᵀJ_θ + diag ε) [+ A(x)], (N, D, D); not ∂f/∂x.

        For a conditional field ``x`` is [x, ϖ], (N, D + C). ``unconstrained`` (ablation):
        Ĵ = J_θ(x) itself, with no negativity.
        """
        if self.config.jacobian == "unconstrained":
            return self.jacobian_net(x)
        J = negative_definite(self.jacobian_net(x), self.epsilon(x))
        return J if self.skew_net is None else J + self.skew_net(x)

    def regularisation_loss(self, x: torch.Tensor, condition: torch.Tensor | None = None) -> torch.Tensor:
        """L_ε of the regulariser at the batch x, or [x, ϖ] (0 for ``constant``)."""
        z = x if condition is None else torch.cat([x, condition], dim=-1)
        return self.regulariser.loss(z, self.jacobian_hat)

    def numpy_field(self):
        """x ↦ f(x) in numpy for (B, D) arrays, in this model's dtype (float32 as trained: 0.15
        against 0.43 ms for one 2-D query, benchmarks/bench_twin.py), or None for an ODE integrator
        (``fields.ncds_numpy``); the weights are read now."""
        if self.config.condition_dim:
            return None             # a conditional field: ConditionalSkill makes its own twin
        return numpy_ncds(self)

    def _jacobian_vector(self, points: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
        if self.config.jacobian == "unconstrained":
            return torch.bmm(self.jacobian_net(points), v.unsqueeze(-1)).squeeze(-1)
        out = apply_negative_definite(self.jacobian_net(points), self.epsilon(points), v)
        if self.skew_net is not None:
            out = out + torch.bmm(self.skew_net(points), v.unsqueeze(-1)).squeeze(-1)
        return out

    def forward(self, x: torch.Tensor, integrator: str | None = None, nodes: int | None = None,
                condition: torch.Tensor | None = None, target: torch.Tensor | None = None) -> torch.Tensor:
        """Velocity f(x) for a batch x (B, D); ``integrator``/``nodes`` override the config.

        A conditional field needs ``condition`` ϖ (B, C) and may take ``target`` x*(ϖ)
        (B, D), the equilibrium the anchor follows (default: the training target)."""
        c = self.config
        if (condition is None) != (c.condition_dim == 0):
            raise NCDSError(f"this field takes a condition of {c.condition_dim} entries; got "
                            f"{'none' if condition is None else tuple(condition.shape)}")
        if condition is None and target is None:
            return self._unconditional(x, integrator, nodes)
        B = len(x)
        x_star = self.target.expand(B, -1) if target is None else target
        x0 = x_star if c.anchor == "target" else x_star + (self.x0 - self.target)
        def apply(points, v):  # [c(t), ϖ]: the rows are node-major, so row r has ϖ[r mod B]
            if condition is None:
                return self._jacobian_vector(points, v)
            rep = condition.repeat(len(points) // len(condition), 1)
            return self._jacobian_vector(torch.cat([points, rep], dim=-1), v)
        if c.anchor == "pinned":  # F(x*(ϖ)) rides along in the same batched call
            both = line_integral(apply, torch.cat([x0, x0]), torch.cat([x, x_star]), nodes or c.nodes,
                                 integrator or c.integrator, c.rtol, c.atol)
            return both[:B] - both[B:]
        F = line_integral(apply, x0, x, nodes or c.nodes, integrator or c.integrator, c.rtol, c.atol)
        return self.xdot0 + F

    def _unconditional(self, x, integrator, nodes):
        c = self.config
        pinned = c.anchor == "pinned"
        if pinned:  # F(x*) rides along in the same batched call
            x = torch.cat([x, self.target.unsqueeze(0)])
        F = line_integral(self._jacobian_vector, self.x0, x, nodes or c.nodes,
                          integrator or c.integrator, c.rtol, c.atol)
        return F[:-1] - F[-1] if pinned else self.xdot0 + F
