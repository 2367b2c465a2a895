"""A certified field: contraction in a learned metric (``--model metric``, the default).

ψ is a diffeomorphism of R^D — affine couplings on random features (``fields.coupling``,
the default chart) or a spline flow (``latent.flows``) — and, in its coordinates y = ψ(x),
the field is linear and contracting:

    g(y) = −A (y − ψ(x*)),   A = LLᵀ + μI + (S − Sᵀ),
    f(x) = J_ψ(x)⁻¹ g(ψ(x)).

Proof sketch. Along a curve of f, ẏ = J_ψ ẋ = g(y), so y-curves are curves of g, whose
Jacobian −A has symmetric part −(LLᵀ + μI) ≼ −μI: y-distances shrink at rate μ. With
Θ(x) = J_ψ(x) this is contraction of f in the metric M(x) = J_ψᵀJ_ψ (the paper's Theorem
contraction_invariance with d = D): the generalized Jacobian (Θ̇ + Θ ∂f/∂x)Θ⁻¹ equals −A.
The equilibrium is x* (f(x*) = 0) and, ψ being a bijection, it is unique and globally
exponentially stable. Euclidean distances may still grow for a while: two curves x(t),
x'(t) stay within ‖x(t) − x'(t)‖ ≤ sup‖J_ψ⁻¹‖ · sup‖J_ψ‖ · e^{−μt} ‖x(0) − x'(0)‖, the
suprema over the region the curves sweep (not the condition number at one point). The
skew part S lets curves turn. μ is the config's ``epsilon``.
"""

import numpy as np
import torch
from torch import nn

from ncds_drake.fields.coupling import CouplingChart
from ncds_drake.latent.flows import SplineFlow

FLOW_TRANSFORMS = 4    # the spline chart
FLOW_HIDDEN = (64, 64)
PROBES, PROBE_BOX = 64, 3.0    # where the chart regulariser looks: 64 random points of [−3, 3]^D per step


class MetricField(nn.Module):
    """ẋ = J_ψ(x)⁻¹ g(ψ(x)) with g linear and contracting in the identity metric."""

    certified_bound = "(Θ̇ + Θ ∂f/∂x)Θ⁻¹ = −A with sym(−A) ≼ −μI, Θ = J_ψ (metric J_ψᵀJ_ψ), μ = epsilon"

    def __init__(self, config, target: torch.Tensor | None = None):
        super().__init__()
        self.config = config
        D = config.dim
        if config.chart == "coupling":
            self.flow = CouplingChart(D, config.chart_layers, config.chart_width, config.chart_width,
                                      config.chart_bandwidth)
        else:
            self.flow = SplineFlow(D, FLOW_TRANSFORMS, FLOW_HIDDEN)
        self.lower = nn.Parameter(torch.eye(D))
        self.skew = nn.Parameter(torch.zeros(D, D))
        t = torch.zeros(D) if target is None else torch.as_tensor(target, dtype=torch.float32)
        self.register_buffer("target", t.reshape(D).clone())
        self.probe_generator = torch.Generator().manual_seed(0)   # fresh probes each step, reproducibly

    def rate_matrix(self) -> torch.Tensor:
        """A = LLᵀ + μI + (S − Sᵀ); ẏ = −A (y − y*)."""
        L = torch.tril(self.lower)
        return L @ L.T + self.config.epsilon * torch.eye(self.config.dim, device=L.device) + self.skew - self.skew.T

    def chart(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(ψ(x), J_ψ(x)): the contraction coordinates and their Jacobian Θ."""
        return self.flow.with_jacobian(x)

    def forward(self, x: torch.Tensor, integrator: str | None = None, nodes: int | None = None) -> torch.Tensor:
        y, J = self.chart(x)
        y_star = self.flow(self.target.to(x.dtype).unsqueeze(0))
        A = self.rate_matrix().to(x.dtype)
        g = -(y - y_star) @ A.T
        return torch.linalg.solve(J, g)

    def inference(self, x: torch.Tensor, y_star: torch.Tensor) -> torch.Tensor:
        """The same f(x) for queries (no graph kept), ψ(x*) = ``y_star`` given. The coupling
        chart computes J_ψ in its forward pass; for the spline chart, J_ψ by one batched
        reverse pass (D grad outputs at once), much faster than forward mode through the
        splines (``benchmarks/bench_latent.py``)."""
        A = self.rate_matrix().to(x.dtype)
        if isinstance(self.flow, CouplingChart):
            with torch.no_grad():
                y, J = self.flow.with_jacobian(x)
            return torch.linalg.solve(J, -(y - y_star) @ A.T)
        D = x.shape[-1]
        with torch.enable_grad():
            xi = x.detach().requires_grad_(True)
            y = self.flow(xi)
            eye = torch.eye(D, dtype=x.dtype).unsqueeze(1).expand(D, len(x), D)
            (rows,) = torch.autograd.grad(y, xi, grad_outputs=eye, is_grads_batched=True)
        return torch.linalg.solve(rows.transpose(0, 1), -(y.detach() - y_star) @ A.T)

    def numpy_field(self):
        """x ↦ f(x) in float64 numpy for (B, D) arrays (coupling chart only, else None): the
        same f as ``forward`` without torch's per-operation overhead, for single queries."""
        if not isinstance(self.flow, CouplingChart):
            return None
        chart = self.flow.numpy_chart()
        with torch.no_grad():
            A = self.rate_matrix().double().numpy()
            y_star = chart(self.target.double().numpy()[None])[0][0]

        def field(x: np.ndarray) -> np.ndarray:
            y, J = chart(x)
            return np.linalg.solve(J, ((y_star - y) @ A.T)[..., None])[..., 0]
        return field

    def jacobian_hat(self, x: torch.Tensor) -> torch.Tensor:
        """The designed Jacobian in the chart, −A, at every point (B, D, D)."""
        return -self.rate_matrix().to(x.dtype).expand(len(x), -1, -1)

    def epsilon(self, x: torch.Tensor) -> torch.Tensor:
        return x.new_full((self.config.dim,), self.config.epsilon)

    def regularisation_loss(self, x: torch.Tensor) -> torch.Tensor:
        """λ · mean ‖log σ(J_ψ(p))‖² over random points p of the box [−R, R]^D (model units,
        drawn afresh at each step from a seeded generator, so over training they cover it):
        keeps ψ near an isometry away from the data, where nothing else shapes it. A chart
        that is free there can squeeze space so hard (σ_min of J_ψ tiny) that ẋ = J_ψ⁻¹ ẏ
        throws curves hundreds of millimetres out before their chart distance decays; this
        bounds the Euclidean constant sup‖J_ψ‖ · sup‖J_ψ⁻¹‖ in practice (not by proof)."""
        weight = self.config.chart_regularisation
        if not weight:
            return x.new_zeros(())
        probes = (torch.rand(PROBES, self.config.dim, generator=self.probe_generator) * 2 - 1) * PROBE_BOX
        _, J = self.flow.with_jacobian(probes.to(x))
        return weight * torch.log(torch.linalg.svdvals(J)).pow(2).sum(-1).mean()
