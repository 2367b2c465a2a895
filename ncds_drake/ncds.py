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

from dataclasses import asdict, dataclass

import torch
from torch import nn

from ncds_drake.contraction import (ACTIVATIONS, JacobianNetwork, SkewNetwork, apply_negative_definite,
                                    negative_definite)
from ncds_drake.errors import NCDSError
from ncds_drake.integrate import ODEINT_METHODS, line_integral
from ncds_drake.regularisation import REGULARISERS, make_regulariser

ANCHORS = ("target", "learned", "pinned")
JACOBIANS = ("symmetric", "asymmetric", "unconstrained")
MODELS = ("ncds", "mlp", "node", "potential", "metric")


@dataclass
class NCDSConfig:
    """Architecture and numerics of one NCDS field (saved inside the skill file)."""

    dim: int
    hidden: tuple[int, ...] = (256, 256)
    activation: str = "tanh"
    epsilon: float = 1e-2           # ε of eq. Jacobian_simple (the start value when learned)
    regulariser: str = "constant"   # see regularisation.py
    beta: float = 0.1               # weight β of the spread loss
    spread_cap: float = 2.0         # cap c of the spread loss (model units, 1/s)
    epsilon_floor: float = 1e-10    # lower bound of a learned ε (paper: 1e-10)
    jacobian: str = "symmetric"     # "symmetric", "asymmetric" (plus a skew part) or "unconstrained"
    model: str = "ncds"             # "ncds", the certified "potential" / "metric", or the baselines "mlp" / "node"
    anchor: str = "target"          # "target", "learned" or "pinned"
    integrator: str = "quadrature"  # "quadrature" or a torchdiffeq method ("dopri5", "rk4", …)
    nodes: int = 16                 # Gauss–Legendre nodes K (or fixed steps for rk4/euler)
    rtol: float = 1e-7              # odeint tolerances, adaptive methods only
    atol: float = 1e-9
    condition_dim: int = 0          # C: entries of the condition embedding ϖ the networks see

    def __post_init__(self):
        self.hidden = tuple(int(h) for h in self.hidden)
        if self.dim < 1:
            raise NCDSError(f"dim must be >= 1, got {self.dim}")
        if not self.hidden or min(self.hidden) < 1:
            raise NCDSError(f"hidden layers must be positive widths, got {self.hidden}")
        if self.activation not in ACTIVATIONS:
            raise NCDSError(f"unknown activation {self.activation!r}; expected one of {sorted(ACTIVATIONS)}")
        if not self.epsilon > 0:
            raise NCDSError(f"epsilon must be > 0 for Ĵ to be negative definite, got {self.epsilon}")
        if self.regulariser not in REGULARISERS:
            raise NCDSError(f"unknown regulariser {self.regulariser!r}; expected one of {REGULARISERS}")
        if self.jacobian not in JACOBIANS:
            raise NCDSError(f"unknown Jacobian form {self.jacobian!r}; expected one of {JACOBIANS}")
        if self.model not in MODELS:
            raise NCDSError(f"unknown model {self.model!r}; expected one of {MODELS}")
        if self.jacobian == "asymmetric" and self.dim < 2:
            raise NCDSError("an asymmetric Jacobian needs D >= 2 (there is no skew-symmetric part in 1-D)")
        if not 0 < self.epsilon_floor <= self.epsilon:
            raise NCDSError(f"epsilon_floor must be in (0, epsilon={self.epsilon}], got {self.epsilon_floor}")
        if not (self.beta >= 0 and self.spread_cap > 0):
            raise NCDSError(f"beta must be >= 0 and spread_cap > 0, got {self.beta} and {self.spread_cap}")
        if self.anchor not in ANCHORS:
            raise NCDSError(f"unknown anchor {self.anchor!r}; expected one of {ANCHORS}")
        if self.integrator != "quadrature" and self.integrator not in ODEINT_METHODS:
            raise NCDSError(f"unknown integrator {self.integrator!r}; expected 'quadrature' "
                            f"or one of {ODEINT_METHODS}")
        if self.nodes < 1:
            raise NCDSError(f"nodes must be >= 1, got {self.nodes}")
        if int(self.condition_dim) != self.condition_dim or self.condition_dim < 0:
            raise NCDSError(f"condition_dim must be an integer >= 0, got {self.condition_dim!r}")
        self.condition_dim = int(self.condition_dim)

    def to_dict(self) -> dict:
        d = asdict(self)
        d["hidden"] = list(self.hidden)
        return d


class NCDS(nn.Module):
    """A contractive-by-design velocity field ẋ = f(x) on R^D, in model coordinates.

    ``target`` is the equilibrium x* (and the initial x0 of the learned anchors).
    """

    def __init__(self, config: NCDSConfig, target: torch.Tensor | None = None):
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
