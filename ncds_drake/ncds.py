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
"""

from dataclasses import asdict, dataclass

import torch
from torch import nn

from ncds_drake.contraction import ACTIVATIONS, JacobianNetwork, apply_negative_definite, negative_definite
from ncds_drake.errors import NCDSError
from ncds_drake.integrate import ODEINT_METHODS, line_integral

ANCHORS = ("target", "learned", "pinned")


@dataclass
class NCDSConfig:
    """Architecture and numerics of one NCDS field (saved inside the skill file)."""

    dim: int
    hidden: tuple[int, ...] = (256, 256)
    activation: str = "tanh"
    epsilon: float = 1e-2           # the constant ε of eq. Jacobian_simple
    anchor: str = "target"          # "target", "learned" or "pinned"
    integrator: str = "quadrature"  # "quadrature" or a torchdiffeq method ("dopri5", "rk4", …)
    nodes: int = 16                 # Gauss–Legendre nodes K (or fixed steps for rk4/euler)
    rtol: float = 1e-7              # odeint tolerances, adaptive methods only
    atol: float = 1e-9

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
        if self.anchor not in ANCHORS:
            raise NCDSError(f"unknown anchor {self.anchor!r}; expected one of {ANCHORS}")
        if self.integrator != "quadrature" and self.integrator not in ODEINT_METHODS:
            raise NCDSError(f"unknown integrator {self.integrator!r}; expected 'quadrature' "
                            f"or one of {ODEINT_METHODS}")
        if self.nodes < 1:
            raise NCDSError(f"nodes must be >= 1, got {self.nodes}")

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
        D = config.dim
        self.jacobian_net = JacobianNetwork(D, config.hidden, config.activation)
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
        self.register_buffer("epsilon", torch.full((D,), float(config.epsilon)))

    def jacobian_hat(self, x: torch.Tensor) -> torch.Tensor:
        """The designed Jacobian Ĵ(x) = −(J_θᵀJ_θ + εI), (N, D, D); not the realized ∂f/∂x."""
        return negative_definite(self.jacobian_net(x), self.epsilon)

    def _jacobian_vector(self, points: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
        return apply_negative_definite(self.jacobian_net(points), self.epsilon, v)

    def forward(self, x: torch.Tensor, integrator: str | None = None, nodes: int | None = None) -> torch.Tensor:
        """Velocity f(x) for a batch x (B, D); ``integrator``/``nodes`` override the config."""
        c = self.config
        pinned = c.anchor == "pinned"
        if pinned:  # F(x*) rides along in the same batched call
            x = torch.cat([x, self.target.unsqueeze(0)])
        F = line_integral(self._jacobian_vector, self.x0, x, nodes or c.nodes,
                          integrator or c.integrator, c.rtol, c.atol)
        return F[:-1] - F[-1] if pinned else self.xdot0 + F
