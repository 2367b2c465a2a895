"""A skill's velocity field as one pure-torch module that ``torch.export`` traces.

The skill's own modules are written for training: the coupling chart forms J_ψ as a
(D, D) matrix and solves with it, the spline chart and the potential call autograd inside
``forward``, the latent chart checks its input. Here the same weights compute the same
field ẋ(x) (B, D) → (B, D), in the dataset's units, in a form that traces into one graph:

- ``metric`` on the coupling chart: f = J_ψ⁻¹ g(ψ(x)) with J_ψ⁻¹ applied layer by layer
  (g with its radial term, β and ρ constants of the graph).
  J_ψ = J_L ⋯ J_1 and each J_k is block triangular, [[I, 0], [∂b'/∂a, diag eˢ]], so
  J_k⁻¹ v keeps v_a and maps v_b ↦ e⁻ˢ ⊙ (v_b − (∂b'/∂a) v_a): nothing is formed or solved;
  the conditioner's value and tangents share one product per weight, as in ``Coupling``;
- ``metric`` on the spline chart: J_ψ by forward mode (one JVP per column), then Gaussian
  elimination written out (:func:`solve`);
- ``potential``: ∇φ by forward mode (one JVP per coordinate), ∇φ(x*) a constant;
- ``ncds`` with Gauss–Legendre quadrature, ``mlp`` and ``node``: the model's own forward;
- a latent skill: u = Φ⁻¹(x), u̇ = [s(‖w‖) f(z), ∂e/∂z s f − k w] (``latent.sheet``), ẋ = J_Φ(u) u̇ by one JVP, as
  ``LatentSkill.field``, with the latent field in one of the forms above.

Anything else (adaptive ``odeint`` line integrals, conditions, safety modulation) has no
fixed graph here and is refused with an :class:`NCDSError` naming it.
"""

import math

import torch
from torch import nn

from ncds_drake.errors import NCDSError
from ncds_drake.fields.baselines import MLPField
from ncds_drake.fields.contraction_metric import MetricField
from ncds_drake.fields.coupling import S_MAX, Coupling, CouplingChart
from ncds_drake.fields.ncds import NCDS
from ncds_drake.fields.potential import PotentialField
from ncds_drake.fields.radial import radial_velocity
from ncds_drake.latent.sheet import gated_chart_velocity
from ncds_drake.skills.base import SkillBase

EXPORTABLE = "plain skills (models metric, potential, mlp, node, and ncds with quadrature) and latent skills on them"


class CouplingStep(nn.Module):
    """One coupling b' = b ⊙ eˢ⁽ᵃ⁾ + t(a) (``fields.coupling.Coupling``), returning what
    J_k⁻¹ needs beside the value: eˢ (B, m) and ∂b'/∂a (B, k, m)."""

    def __init__(self, layer: Coupling):
        super().__init__()
        keep, move = layer.keep.tolist(), layer.move.tolist()
        self.k, self.m = len(keep), len(move)
        dim = self.k + self.m
        self.keep_first = keep == list(range(self.k))
        if sorted(keep + move) != list(range(dim)) or not (self.keep_first or move == list(range(self.m))):
            raise NCDSError(f"a coupling that keeps {keep} and moves {move} is not one contiguous half; "
                            "this chart cannot be exported")
        omega, phase = layer.omega, layer.phase
        w1, c1 = layer.inner.weight.T, layer.inner.bias          # (F, H), (H,)
        w2, c2 = layer.outer.weight.T, layer.outer.bias          # (H, 2m), (2m,)
        if self.k == 0:   # D = 1: nothing is kept, s and t are constants
            out = torch.tanh(torch.sin(phase) @ w1 + c1) @ w2 + c2
            self.register_buffer("scale", torch.exp(S_MAX * torch.tanh(out[:self.m] / S_MAX)))
            self.register_buffer("shift", out[self.m:].clone())
            return
        self.register_buffer("omega", omega.clone())                                    # (k, F)
        self.register_buffer("phase", phase.clone())
        self.register_buffer("first", w1.clone())
        self.register_buffer("first_bias", c1.clone())
        self.register_buffer("second", w2.clone())
        self.register_buffer("second_bias", c2.clone())

    def halves(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return (x[:, :self.k], x[:, self.k:]) if self.keep_first else (x[:, self.m:], x[:, :self.m])

    def join(self, a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
        return torch.cat([a, b] if self.keep_first else [b, a], dim=1)

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor | None]:
        if self.k == 0:
            return x * self.scale + self.shift, self.scale, None
        a, b = self.halves(x)
        m = self.m
        u = a @ self.omega + self.phase                                                  # (B, F)
        rows = torch.cat([torch.sin(u).unsqueeze(1), torch.cos(u).unsqueeze(1) * self.omega], dim=1)
        pre = rows @ self.first                                                          # value and k tangents
        h = torch.tanh(pre[:, :1] + self.first_bias)
        out = torch.cat([h, pre[:, 1:] * (1 - h * h)], dim=1) @ self.second              # (B, 1 + k, 2m)
        squash = torch.tanh((out[:, 0, :m] + self.second_bias[:m]) / S_MAX)
        scale = torch.exp(S_MAX * squash)
        db_da = (b * scale * (1 - squash * squash)).unsqueeze(1) * out[:, 1:, :m] + out[:, 1:, m:]
        return self.join(a, b * scale + out[:, 0, m:] + self.second_bias[m:]), scale, db_da

    def solve(self, v: torch.Tensor, scale: torch.Tensor, db_da: torch.Tensor | None) -> torch.Tensor:
        """J_k⁻¹ v."""
        if self.k == 0:
            return v / scale
        va, vb = self.halves(v)
        return self.join(va, (vb - (va.unsqueeze(1) @ db_da).squeeze(1)) / scale)


class ChartVelocity(nn.Module):
    """g(y) = −A (y − y*) − β φ(r)/r (y − y*) (``MetricField.chart_velocity``) with A, y*, β
    and ρ as constants."""

    def __init__(self, model: MetricField):
        super().__init__()
        with torch.no_grad():
            self.register_buffer("y_star", model.flow(model.target[None]).detach().clone())
            self.register_buffer("rate_t", model.rate_matrix().T.detach().clone())
        self.beta, self.rho = model.radial_gains()

    def forward(self, y: torch.Tensor) -> torch.Tensor:
        g = (self.y_star - y) @ self.rate_t
        if self.beta > 0:
            g = g + radial_velocity(y - self.y_star, self.beta, self.rho)
        return g


class MetricCoupling(nn.Module):
    """f(x) = J_ψ(x)⁻¹ g(ψ(x)) on the coupling chart, model units."""

    def __init__(self, model: MetricField):
        super().__init__()
        self.steps = nn.ModuleList(CouplingStep(layer) for layer in model.flow.couplings)
        self.chart_velocity = ChartVelocity(model)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        saved = []
        for step in self.steps:
            x, scale, db_da = step(x)
            saved.append((scale, db_da))
        v = self.chart_velocity(x)
        for step, (scale, db_da) in zip(reversed(self.steps), reversed(saved)):
            v = step.solve(v, scale, db_da)
        return v


class MetricSpline(nn.Module):
    """f(x) = J_ψ(x)⁻¹ g(ψ(x)) on the spline chart; J_ψ column by column, one forward-mode
    JVP each (``vmap`` of ``jacfwd`` does not trace here)."""

    def __init__(self, model: MetricField):
        super().__init__()
        self.flow = model.flow
        self.chart_velocity = ChartVelocity(model)
        self.register_buffer("basis", torch.eye(model.config.dim, dtype=self.chart_velocity.y_star.dtype))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = self.flow(x)
        columns = [torch.func.jvp(self.flow, (x,), (e.expand_as(x),))[1] for e in self.basis]
        return solve(torch.stack(columns, dim=-1), self.chart_velocity(y))


def solve(A: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """A⁻¹ b for (B, D, D) and (B, D) by Gaussian elimination with partial pivoting, unrolled
    over the static D (a chart of a few dimensions): plain tensor operations, where
    ``torch.linalg.solve`` is a LAPACK call that AOTInductor cannot compile."""
    D = A.shape[-1]
    rows = list(torch.cat([A, b.unsqueeze(-1)], dim=-1).unbind(1))    # D rows (B, D + 1) of [A | b]
    for k in range(D):
        for i in range(k + 1, D):      # the largest |entry k| among rows k… becomes row k
            swap = (rows[i][:, k].abs() > rows[k][:, k].abs()).unsqueeze(-1)
            rows[k], rows[i] = torch.where(swap, rows[i], rows[k]), torch.where(swap, rows[k], rows[i])
        for i in range(k + 1, D):
            rows[i] = rows[i] - (rows[i][:, k] / rows[k][:, k]).unsqueeze(-1) * rows[k]
    x = [None] * D
    for k in reversed(range(D)):
        x[k] = (rows[k][:, D] - sum(rows[k][:, j] * x[j] for j in range(k + 1, D))) / rows[k][:, k]
    return torch.stack(x, dim=-1)


class Gradient(nn.Module):
    """f(x) = −(∇φ(x) − ∇φ(x*)) of the potential model, ∇φ by forward mode, ∂φ/∂x_i = one JVP
    along e_i (reverse mode, ``torch.func.grad``, does not trace here)."""

    def __init__(self, model: PotentialField):
        super().__init__()
        self.model = model
        self.register_buffer("basis", torch.eye(model.config.dim, dtype=model.target.dtype))
        with torch.no_grad():
            self.register_buffer("grad_star", self.grad(model.target[None]).detach().clone())

    def grad(self, x: torch.Tensor) -> torch.Tensor:
        return torch.stack([torch.func.jvp(self.model.potential, (x,), (e.expand_as(x),))[1] for e in self.basis], -1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.grad_star - self.grad(x)


class Direct(nn.Module):
    """A model whose own forward is already a fixed graph (NCDS by quadrature, the MLP)."""

    def __init__(self, model: nn.Module):
        super().__init__()
        self.model = model

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.model(x)


def model_form(model: nn.Module, where: str) -> nn.Module:
    """The traceable form of one field model (model units), or an NCDSError naming it."""
    if isinstance(model, MetricField):
        return MetricCoupling(model) if isinstance(model.flow, CouplingChart) else MetricSpline(model)
    if isinstance(model, PotentialField):
        return Gradient(model)
    if isinstance(model, MLPField):
        return Direct(model)
    if isinstance(model, NCDS):
        c = model.config
        if c.integrator != "quadrature":
            raise NCDSError(f"{where} is an ncds field integrated by odeint ({c.integrator!r}): its adaptive steps "
                            "have no fixed graph; retrain with --integrator quadrature to export it")
        return Direct(model)
    raise NCDSError(f"{where} has a {type(model).__name__} field, which cannot be exported")


class PlainField(nn.Module):
    """ẋ = s · f((x − c)/s), as ``Skill.field``."""

    def __init__(self, skill, where: str = "this plain skill"):
        super().__init__()
        self.field = model_form(skill.model, where)
        self.register_buffer("center", skill.center.detach().clone())
        self.scale = float(skill.scale)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.scale * self.field((x - self.center) / self.scale)


def two_norm_ratio(x: torch.Tensor) -> torch.Tensor:
    """‖x‖₂/‖x‖∞ over the last axis, 1 at x = 0: ``latent.lie``'s box-to-ball ratio with its
    safe branch written with scalars (``ones_like`` inside a JVP does not trace here)."""
    zero = (x == 0).all(dim=-1, keepdim=True)
    x_safe = torch.where(zero, 1.0, x)
    ratio = (x_safe / x_safe.abs().amax(dim=-1, keepdim=True)).pow(2).sum(dim=-1, keepdim=True).sqrt()
    return torch.where(zero, 1.0, ratio)


class LatentField(nn.Module):
    """ẋ = J_Φ(u) u̇, u = Φ⁻¹(x), u̇ = [s(‖w‖) f(z), ∂e/∂z s f − k w], as ``LatentSkill.field``.

    Φ and Φ⁻¹ are ``LatentVAE.chart`` and ``chart_inverse`` with the orientation head
    h(v) = π b(tanh v) written out (:func:`two_norm_ratio`) and without the first-cover check
    (a graph has no errors): a rotation vector with ‖r‖ ≥ π gives a non-finite velocity,
    which the caller must refuse (``ExportedField.velocity`` does)."""

    def __init__(self, skill):
        super().__init__()
        self.vae = skill.vae
        self.latent = PlainField(skill.latent, "this latent skill's latent field")
        self.latent_dim = skill.latent_dim
        self.rate = float(skill.transition_rate)
        self.tolerance = float(skill.manifold_tolerance)
        self.sheet = skill.sheet
        self.orientation = tuple(skill.vae.config.orientation)

    def chart(self, u: torch.Tensor) -> torch.Tensor:
        """Φ(u) = T⁻¹(ι(u)); each rotation vector r = π b(tanh v), b(v) = v ‖v‖∞/‖v‖₂."""
        x = self.vae.flow(u) * self.vae.scale + self.vae.center
        parts = list(x.unbind(-1))
        for i in self.orientation:
            v = torch.tanh(x[:, i:i + 3])
            parts[i:i + 3] = (math.pi * v / two_norm_ratio(v)).unbind(-1)
        return torch.stack(parts, dim=-1)

    def chart_inverse(self, x: torch.Tensor) -> torch.Tensor:
        """u = Φ⁻¹(x) = ι⁻¹(T x); each rotation vector v = atanh(b⁻¹(r/π)), b⁻¹(y) = y ‖y‖₂/‖y‖∞."""
        parts = list(x.unbind(-1))
        for i in self.orientation:
            y = x[:, i:i + 3] / math.pi
            parts[i:i + 3] = torch.atanh(y * two_norm_ratio(y)).unbind(-1)
        return self.vae.flow.inverse((torch.stack(parts, dim=-1) - self.vae.center) / self.vae.scale)

    def chart_velocity(self, u: torch.Tensor, z_dot: torch.Tensor) -> torch.Tensor:
        """u̇ = [s(‖w‖) ż, ∂e/∂z s ż − k w] (``LatentSkill.chart_velocity``)."""
        return gated_chart_velocity(u, z_dot, self.latent_dim, self.rate, self.tolerance, self.sheet)

    def push_forward(self, u: torch.Tensor, u_dot: torch.Tensor) -> torch.Tensor:
        """ẋ = J_Φ(u) u̇, one JVP."""
        return torch.func.jvp(self.chart, (u,), (u_dot,))[1]

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        u = self.chart_inverse(x)
        return self.push_forward(u, self.chart_velocity(u, self.latent(u[:, :self.latent_dim])))


def field_module(skill: SkillBase) -> nn.Module:
    """The skill's field ẋ(x) as a traceable module computing in float64 (eval mode, no grads).

    Raises an NCDSError naming the kind (or the model) when the skill has no fixed graph."""
    if getattr(skill, "is_bound", False):     # a task of a conditional skill (skills.conditional.BoundSkill)
        raise NCDSError(f"a task of a conditional skill cannot be exported (its field runs through the condition "
                        f"encoder); exportable: {EXPORTABLE}")
    if skill.kind not in ("plain", "latent"):
        raise NCDSError(f"a {skill.kind} skill cannot be exported (its field depends on a condition or a safety "
                        f"region at run time); exportable: {EXPORTABLE}")
    copy = skill.to(torch.float64)
    module = LatentField(copy) if skill.kind == "latent" else PlainField(copy)
    for p in module.parameters():
        p.requires_grad_(False)
    return module.eval()
