"""A latent skill's query in float64 numpy: (ẋ, u) from x in one pass through the weights.

The eager query (``LatentSkill.query``) is three torch passes, each a few hundred small
operations at several microseconds apiece: u = Φ⁻¹(x), the latent field f(z), and one
forward-mode JVP of Φ. Here the same arithmetic runs in numpy (about a microsecond per
operation), and two of the passes share their work:

- the encoder ι⁻¹ keeps each coupling's conditioner slopes and spline knots, so the
  decoder's JVP J_ι(u) u̇ at the code it found costs the tangents alone (``latent.flows``,
  the spline derivative in closed form in ``latent.rqs``);
- T⁻¹'s JVP needs no second pass either: Φ(u) = x, so the orientation head's point is the
  encoder's own w = b⁻¹(r/π);
- the latent field is the plain skill's numpy path (the coupling chart) or the spline chart's
  numpy twin, J_ψ by forward tangents and one solve; another model stays in torch.

Everything is float64, for the same cost as float32 at this size; the result is the float64
eager query to round-off (``tests/test_query.py``; ``benchmarks/bench_query.py`` measures both).
"""

import math

import numpy as np
import torch

from ncds_drake.errors import NCDSError
from ncds_drake.fields.contraction_metric import MetricField, chart_field_np
from ncds_drake.latent.flows import SplineFlow
from ncds_drake.latent.sheet import gated_chart_velocity_np


def metric_spline_field(skill):
    """z ↦ f(z) (B, d) of a plain skill whose model is the metric field on the spline chart,
    in float64 numpy (``MetricField.inference``: f = J_ψ⁻¹ g(ψ)), or None."""
    model = skill.model
    if not isinstance(model, MetricField) or not isinstance(model.flow, SplineFlow):
        return None
    chart = model.flow.numpy_flow()
    if chart is None:
        return None
    with torch.no_grad():
        A = model.rate_matrix().double().numpy()
    y_star = chart.with_jacobian(model.target.double().numpy()[None])[0]
    field = chart_field_np(chart.with_jacobian, A, y_star, *model.radial_gains())
    center, scale = np.asarray(skill.scaling.center, dtype=np.float64), float(skill.scaling.scale)
    return lambda z: scale * field((z - center) / scale)


def latent_field(skill):
    """z ↦ f(z) (B, d) in float64 numpy for a latent skill's latent field: the numpy path of
    the model when it has one, else the torch field; from a float64 copy of the skill (a
    float32 model rounds its rate matrix A before the numpy path reads it)."""
    skill = skill.to(torch.float64)
    if skill.fast_field is not None:
        fast, center, scale = skill.fast_field, np.asarray(skill.scaling.center), float(skill.scaling.scale)
        return lambda z: scale * fast((z - center) / scale)
    spline = metric_spline_field(skill)
    if spline is not None:
        return spline

    def torch_field(z: np.ndarray) -> np.ndarray:
        with torch.no_grad():
            return skill.field(torch.from_numpy(z)).numpy()
    return torch_field


def ball_to_box(y: np.ndarray) -> np.ndarray:
    """b⁻¹(y) = (‖y‖₂/‖y‖∞) y, 0 at 0 (``latent.lie.ball_to_box``), on the last axis."""
    peak = np.abs(y).max(-1, keepdims=True)
    safe = np.where(peak > 0, peak, 1.0)
    return y * np.sqrt(((y / safe) ** 2).sum(-1, keepdims=True))


def box_to_ball_tangent(w: np.ndarray, dw: np.ndarray) -> np.ndarray:
    """The tangent of b(w) = (‖w‖∞/‖w‖₂) w along dw (r, …, 3); at w = 0 the identity's (as
    autograd through ``latent.lie``'s safe branch); at a tie of the largest |w_i|, the first."""
    k = np.abs(w).argmax(-1)[..., None]
    peak = np.take_along_axis(w, k, -1)
    norm = np.sqrt((w * w).sum(-1, keepdims=True))
    zero = norm == 0
    norm = np.where(zero, 1.0, norm)
    ratio = np.where(zero, 1.0, np.abs(peak) / norm)
    d_peak = np.sign(peak) * np.take_along_axis(dw, np.broadcast_to(k, dw.shape[:-1] + (1,)), -1)
    d_norm = (w * dw).sum(-1, keepdims=True) / norm
    return ratio * dw + np.where(zero, 0.0, w * (d_peak - ratio * d_norm) / norm)


class LatentQuery:
    """(ẋ, u) = (J_Φ(u) u̇, Φ⁻¹(x)) of a ``LatentSkill`` for states x (B, D), float64 numpy
    (module docstring); the skill's weights are read when it is made."""

    def __init__(self, skill):
        vae = skill.vae
        self.flow = vae.flow.numpy_flow()
        self.center = vae.center.detach().double().numpy()
        self.scale = vae.scale.detach().double().numpy()
        self.orientation = tuple(vae.config.orientation)
        self.latent_dim = skill.latent_dim
        self.rate, self.tolerance = float(skill.transition_rate), float(skill.manifold_tolerance)
        self.sheet = skill.sheet
        self.latent = latent_field(skill.latent)

    def to_flow(self, x: np.ndarray) -> tuple[np.ndarray, dict]:
        """x̃ = T(x), and each rotation vector's w = b⁻¹(r/π) (for T⁻¹'s tangent); a
        rotation vector outside the first cover is an NCDSError (as ``latent.lie``)."""
        boxes = {}
        if self.orientation:
            x = x.copy()
            for i in self.orientation:
                r = x[:, i:i + 3]
                norm = float(np.sqrt((r * r).sum(-1)).max())
                if not norm < math.pi:
                    raise NCDSError(f"r is outside the first cover: ‖r‖ = {norm:.6g} ≥ π "
                                    "(the head's image is the open π-ball)")
                boxes[i] = ball_to_box(r / math.pi)
                x[:, i:i + 3] = np.arctanh(boxes[i])
        return (x - self.center) / self.scale, boxes

    def from_flow_tangent(self, boxes: dict, t: np.ndarray) -> np.ndarray:
        """The tangent of x = T⁻¹(x̃) along t (r, B, D) at the point ``to_flow`` saw."""
        t = t * self.scale
        for i, w in boxes.items():
            t[..., i:i + 3] = math.pi * box_to_ball_tangent(w, (1.0 - w * w) * t[..., i:i + 3])
        return t

    def chart_inverse(self, x: np.ndarray) -> tuple[np.ndarray, tuple]:
        """u = Φ⁻¹(x) (B, D), and what ``push_forward`` needs."""
        xt, boxes = self.to_flow(np.asarray(x, dtype=np.float64))
        u, saved = self.flow.inverse(xt)
        return u, (saved, boxes)

    def push_forward(self, saved: tuple, u_dot: np.ndarray) -> np.ndarray:
        """ẋ = J_Φ(u) u̇ (B, D) at the u ``chart_inverse`` returned with ``saved``."""
        flow_saved, boxes = saved
        return self.from_flow_tangent(boxes, self.flow.push_forward(flow_saved, u_dot[None]))[0]

    def chart_velocity(self, u: np.ndarray, z_dot: np.ndarray | None = None) -> np.ndarray:
        """u̇ = [s(‖w‖) ż, ∂e/∂z s ż − k w], ż = f(z) unless given (``LatentSkill.chart_velocity``)."""
        if z_dot is None:
            z_dot = self.latent(np.ascontiguousarray(u[:, :self.latent_dim]))
        return gated_chart_velocity_np(u, z_dot, self.latent_dim, self.rate, self.tolerance, self.sheet)

    def __call__(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        u, saved = self.chart_inverse(x)
        return self.push_forward(saved, self.chart_velocity(u)), u
