"""A certified field: the negative gradient of a strongly convex potential (``--model potential``).

φ(x) = c(x) + μ/2 ‖x − x*‖², with c an input-convex network (ICNN: non-negative weights on
the hidden path, convex non-decreasing softplus), and

    f(x) = −(∇φ(x) − ∇φ(x*)).

Proof sketch. c is convex, so ∇²c ⪰ 0 and ∂f/∂x = −∇²φ(x) = −∇²c(x) − μI ≼ −μI at every
x: f contracts in the identity metric at rate μ (Lohmiller–Slotine), and f(x*) = 0 by the
subtraction, so x* is the unique, globally exponentially stable equilibrium. The Jacobian
is symmetric, so the field has no curl: it cannot turn around the target, and like the
``target`` anchor of NCDS it brings every curve monotonically closer to x*. μ is the
config's ``epsilon``.
"""

import torch
from torch import nn
from torch.nn.functional import softplus

from ncds_drake.fields.jacobian import jacobian_of


def _positive_start(rows: int, cols: int) -> nn.Parameter:
    """Raw weights whose softplus is about 1/cols, so a layer starts near an average."""
    target = torch.full((rows, cols), 1.0 / cols) * (0.5 + torch.rand(rows, cols))
    return nn.Parameter(torch.log(torch.expm1(target)))


class ICNN(nn.Module):
    """c(x): z₁ = σ(W₀x + b₀), z_{k+1} = σ(W_k x + U_k z_k + b_k), c = w·x + u·z_L, U, u ≥ 0."""

    def __init__(self, dim: int, hidden: tuple[int, ...]):
        super().__init__()
        widths = list(hidden) + [1]
        self.skip = nn.ModuleList(nn.Linear(dim, w) for w in widths)
        self.hidden_raw = nn.ParameterList(_positive_start(w, p) for p, w in zip(widths[:-1], widths[1:]))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        z = softplus(self.skip[0](x))
        for layer, raw in zip(self.skip[1:-1], self.hidden_raw[:-1]):
            z = softplus(layer(x) + z @ softplus(raw).T)
        return (self.skip[-1](x) + z @ softplus(self.hidden_raw[-1]).T).squeeze(-1)


class PotentialField(nn.Module):
    """ẋ = −(∇φ(x) − ∇φ(x*)) for φ = ICNN + μ/2‖x − x*‖²; ∂f/∂x ≼ −μI everywhere."""

    certified_bound = "∂f/∂x = −∇²φ(x) ≼ −μI (identity metric), μ = epsilon"

    def __init__(self, config, target: torch.Tensor | None = None):
        super().__init__()
        self.config = config
        self.convex = ICNN(config.dim, config.hidden)
        t = torch.zeros(config.dim) if target is None else torch.as_tensor(target, dtype=torch.float32)
        self.register_buffer("target", t.reshape(config.dim).clone())

    def potential(self, x: torch.Tensor) -> torch.Tensor:
        """φ(x), (B,)."""
        return self.convex(x) + 0.5 * self.config.epsilon * (x - self.target).pow(2).sum(-1)

    def forward(self, x: torch.Tensor, integrator: str | None = None, nodes: int | None = None) -> torch.Tensor:
        keep_graph = torch.is_grad_enabled()
        with torch.enable_grad():
            points = torch.cat([x, self.target.to(x.dtype).unsqueeze(0)])
            if not points.requires_grad:
                points = points.detach().requires_grad_(True)
            grad, = torch.autograd.grad(self.potential(points).sum(), points, create_graph=keep_graph)
        f = -(grad[:-1] - grad[-1])
        return f if keep_graph else f.detach()

    def jacobian_hat(self, x: torch.Tensor) -> torch.Tensor:
        """The realized Jacobian −∇²φ(x) (it is the designed one here), (B, D, D)."""
        return jacobian_of(self, x)

    def epsilon(self, x: torch.Tensor) -> torch.Tensor:
        return x.new_full((self.config.dim,), self.config.epsilon)

    def regularisation_loss(self, x: torch.Tensor) -> torch.Tensor:
        return x.new_zeros(())
