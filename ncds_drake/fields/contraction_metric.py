"""A certified field: contraction in a learned metric (``--model metric``, the default).

ψ is a diffeomorphism of R^D — affine couplings on random features (``fields.coupling``,
the default chart) or a spline flow (``latent.flows``) — and, in its coordinates y = ψ(x),
the field contracts in the identity metric:

    g(y) = −A e − β φ(‖e‖)/‖e‖ · e,   e = y − ψ(x*),   A = LLᵀ + μI + (S − Sᵀ),
    f(x) = J_ψ(x)⁻¹ g(ψ(x)),

the second term the radial term of ``fields.radial`` (``chart_radial`` > 0, the default;
β = 0 in files from before it), whose Jacobian is symmetric negative semidefinite.

Proof sketch. Along a curve of f, ẏ = J_ψ ẋ = g(y), so y-curves are curves of g, whose
Jacobian −A + (the radial term's) has symmetric part ≼ −(LLᵀ + μI) ≼ −μI: y-distances shrink at rate μ.
With Θ(x) = J_ψ(x) this is contraction of f in the metric M(x) = J_ψᵀJ_ψ (the paper's
Theorem contraction_invariance with d = D): the generalized Jacobian (Θ̇ + Θ ∂f/∂x)Θ⁻¹
equals ∂g/∂y at ψ(x).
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
from ncds_drake.fields.radial import RHO, gains, inverse_softplus, radial_jacobian, radial_velocity, radial_velocity_np
from ncds_drake.latent.flows import SplineFlow

FLOW_TRANSFORMS = 4    # the spline chart
FLOW_HIDDEN = (64, 64)
PROBES, PROBE_BOX = 64, 3.0    # where the chart regulariser looks: 64 random points of [−3, 3]^D per step


class MetricField(nn.Module):
    """ẋ = J_ψ(x)⁻¹ g(ψ(x)) with g contracting in the identity metric (module docstring)."""

    certified_bound = "(Θ̇ + Θ ∂f/∂x)Θ⁻¹ = ∂g/∂y with sym(∂g/∂y) ≼ −μI, Θ = J_ψ (metric J_ψᵀJ_ψ), μ = epsilon"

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
        if config.chart_radial > 0:   # raw (β, ρ) of the radial term, through softplus
            start = [inverse_softplus(config.chart_radial), inverse_softplus(RHO)]
            self.radial = nn.Parameter(torch.tensor(start))
        else:
            self.radial = None
        t = torch.zeros(D) if target is None else torch.as_tensor(target, dtype=torch.float32)
        self.register_buffer("target", t.reshape(D).clone())
        self.probe_generator = torch.Generator().manual_seed(0)   # fresh probes each step, reproducibly

    def rate_matrix(self) -> torch.Tensor:
        """A = LLᵀ + μI + (S − Sᵀ), the linear part of g."""
        L = torch.tril(self.lower)
        return L @ L.T + self.config.epsilon * torch.eye(self.config.dim, device=L.device) + self.skew - self.skew.T

    def chart_velocity(self, y: torch.Tensor, y_star: torch.Tensor) -> torch.Tensor:
        """g(y) = −A e − β φ(‖e‖)/‖e‖ · e, e = y − y* (module docstring)."""
        e = y - y_star
        g = -e @ self.rate_matrix().to(y.dtype).T
        if self.radial is None:
            return g
        beta, rho = gains(self.radial.to(y.dtype))
        return g + radial_velocity(e, beta, rho)

    def radial_gains(self) -> tuple[float, float]:
        """(β, ρ) of the radial term as floats, (0, 1) when it is off."""
        if self.radial is None:
            return 0.0, 1.0
        with torch.no_grad():
            beta, rho = gains(self.radial.double()).tolist()
        return beta, rho

    def chart(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(ψ(x), J_ψ(x)): the contraction coordinates and their Jacobian Θ."""
        return self.flow.with_jacobian(x)

    def forward(self, x: torch.Tensor, integrator: str | None = None, nodes: int | None = None) -> torch.Tensor:
        y, J = self.chart(x)
        y_star = self.flow(self.target.to(x.dtype).unsqueeze(0))
        return torch.linalg.solve(J, self.chart_velocity(y, y_star))

    def inference(self, x: torch.Tensor, y_star: torch.Tensor) -> torch.Tensor:
        """The same f(x) for queries (no graph kept), ψ(x*) = ``y_star`` given. The coupling
        chart computes J_ψ in its forward pass; for the spline chart, J_ψ by one batched
        reverse pass (D grad outputs at once), much faster than forward mode through the
        splines (``benchmarks/bench_latent.py``)."""
        if isinstance(self.flow, CouplingChart):
            with torch.no_grad():
                y, J = self.flow.with_jacobian(x)
                return torch.linalg.solve(J, self.chart_velocity(y, y_star))
        D = x.shape[-1]
        with torch.enable_grad():
            xi = x.detach().requires_grad_(True)
            y = self.flow(xi)
            eye = torch.eye(D, dtype=x.dtype).unsqueeze(1).expand(D, len(x), D)
            (rows,) = torch.autograd.grad(y, xi, grad_outputs=eye, is_grads_batched=True)
        with torch.no_grad():
            return torch.linalg.solve(rows.transpose(0, 1), self.chart_velocity(y.detach(), y_star))

    def numpy_field(self):
        """x ↦ f(x) in float64 numpy for (B, D) arrays (coupling chart only, else None): the
        same f as ``forward`` without torch's per-operation overhead, for single queries."""
        if not isinstance(self.flow, CouplingChart):
            return None
        chart = self.flow.numpy_chart()
        with torch.no_grad():
            A = self.rate_matrix().double().numpy()
            y_star = chart(self.target.double().numpy()[None])[0][0]
        return chart_field_np(chart, A, y_star, *self.radial_gains())

    def jacobian_hat(self, x: torch.Tensor) -> torch.Tensor:
        """The designed Jacobian in the chart, ∂g/∂y at ψ(x): −A, plus the radial term's (B, D, D)."""
        A = self.rate_matrix().to(x.dtype).expand(len(x), -1, -1)
        if self.radial is None:
            return -A
        e = self.flow(x) - self.flow(self.target.to(x.dtype).unsqueeze(0))
        beta, rho = gains(self.radial.to(x.dtype))
        return -A + radial_jacobian(e, beta, rho)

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


def chart_field_np(chart, A: np.ndarray, y_star: np.ndarray, beta: float, rho: float):
    """x ↦ J_ψ(x)⁻¹ g(ψ(x)) in numpy for a chart x ↦ (ψ(x), J_ψ(x)) on (B, D) arrays."""
    def field(x: np.ndarray) -> np.ndarray:
        y, J = chart(x)
        g = (y_star - y) @ A.T
        if beta > 0:
            g = g + radial_velocity_np(y - y_star, beta, rho)
        return np.linalg.solve(J, g[..., None])[..., 0]
    return field
