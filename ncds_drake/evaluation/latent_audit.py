"""The contraction audit of a latent skill: what the robot follows, not only the latent field.

A latent skill's motion is the push-forward by the chart Φ (``skills.latent``) of

    u̇ = [s(‖w‖) f(z), ∂e/∂z s f(z) − k w],   u = Φ⁻¹(x) = [z, z_e],   w = z_e − e(z)

(``latent.sheet``; e ≡ 0 without a target sheet). Three sampled checks, each of the
function the code computes:

1. ``latent``: the latent field f in z (``audit_skill``; in its own metric for ``metric``);
2. ``chart``: the gated dynamics u̇(u) on z over the latent audit box and w up to 3 r₀, in
   the metric Θ(u) = diag(Θ_f(z), I) ∂(z, w)/∂(z, z_e) (Θ_f = J_ψ/s for a metric latent
   field, I otherwise; the second factor is the sheet's shear, I without a sheet). No
   violation here means the decoded field contracts, at the sampled points, in the metric
   pulled back from the chart, M(x) = J_Φ⁻ᵀ ΘᵀΘ J_Φ⁻¹;
3. ``ambient``: the decoded field ẋ(x) at the same points mapped to x = Φ(u), in the
   Euclidean metric of the robot's coordinates. A violation here is expected wherever the
   decoder bends, and is not a failure of (2); points where ∂ẋ/∂x is not finite (e.g. an
   orientation map at a rotation angle of 0) are counted, not dropped.
"""

import numpy as np
import torch

from ncds_drake.evaluation.audit import AuditConfig, audit_skill, generalized_jacobians, max_sym_eigenvalues
from ncds_drake.evaluation.metrics import enlarge
from ncds_drake.fields.jacobian import jacobian_of

CHART_RADIUS = 3.0  # z_e is sampled up to this multiple of the manifold tolerance r₀


def chart_points(skill, cfg: AuditConfig) -> np.ndarray:
    """u = [z, e(z) + w]: z uniform on the latent audit box, w in random directions with ‖w‖
    uniform in [0, 3 r₀] (a quarter of them exactly on the sheet)."""
    rng = np.random.default_rng(cfg.seed + 7)
    lo, hi = enlarge(*skill.latent.dataset.bounds(), cfg.enlarge)
    n, d, D = max(cfg.samples, 16), skill.latent_dim, skill.dim
    z = rng.uniform(lo, hi, size=(n, d))
    direction = rng.normal(size=(n, D - d))
    direction /= np.linalg.norm(direction, axis=1, keepdims=True).clip(1e-12)
    radius = rng.uniform(0, CHART_RADIUS * skill.manifold_tolerance, size=(n, 1))
    radius[: n // 4] = 0.0
    with torch.no_grad():
        offset = skill.sheet_offset(torch.as_tensor(z, dtype=skill.dtype)).double().numpy()
    return np.concatenate([z, offset + radius * direction], axis=1)


def chart_metric(skill):
    """u ↦ Θ(u) = diag(Θ_f(z), I) ∂(z, w)/∂(z, z_e) (B, D, D), or None when both factors are I."""
    latent = skill.latent
    has_chart = hasattr(latent.model, "chart")
    if not has_chart and skill.sheet is None:
        return None
    d, D = skill.latent_dim, skill.dim

    def theta(u):
        z = u[:, :d]
        out = torch.eye(D, dtype=u.dtype).repeat(len(u), 1, 1)
        if has_chart:
            out[:, :d, :d] = latent.model.chart((z - latent.center) / latent.scale)[1] / latent.scale
        if skill.sheet is not None:     # the shear's block ∂w/∂z = −∂e/∂z
            shear = torch.eye(D, dtype=u.dtype).repeat(len(u), 1, 1)
            shear[:, d:, :d] = -skill.sheet.jacobian(z)
            out = out @ shear
        return out
    return theta


def summary(lam: np.ndarray) -> dict:
    finite = np.isfinite(lam)
    ok = lam[finite]
    return {"points": int(len(lam)), "non_finite": int((~finite).sum()),
            "violations": int((ok >= 0).sum()), "max_eigenvalue": float(ok.max()) if len(ok) else None,
            "median_eigenvalue": float(np.median(ok)) if len(ok) else None}


def audit_latent_skill(skill, cfg: AuditConfig | None = None) -> dict:
    """The three checks of the module docstring, and one verdict that states only what holds."""
    cfg = cfg or AuditConfig()
    s64 = skill.to(torch.float64)
    report = {"latent": audit_skill(s64.latent, cfg)}
    u = chart_points(s64, cfg)
    theta = chart_metric(s64)
    jac = (lambda p: jacobian_of(s64.chart_velocity, p)) if theta is None else \
        generalized_jacobians(s64.chart_velocity, theta)
    report["chart"] = summary(max_sym_eigenvalues(None, u, cfg.batch, jac))
    report["chart"]["metric"] = ("I" if theta is None else "diag(J_ψ/s, I)" if s64.sheet is None
                                 else "diag(J_ψ/s, I) · shear" if hasattr(s64.latent.model, "chart")
                                 else "shear")
    with torch.no_grad():
        x = s64.vae.chart(torch.as_tensor(u, dtype=torch.float64)).numpy()
    report["ambient"] = summary(max_sym_eigenvalues(s64.field, x, cfg.batch, strict=False))
    report["verdict"] = latent_verdict(report)
    return report


def latent_verdict(report: dict) -> str:
    c, a = report["chart"], report["ambient"]
    if c["violations"] or c["non_finite"]:
        chart = (f"the gated chart dynamics are NOT CONTRACTING in diag(Θ_f, I): a non-negative eigenvalue at "
                 f"{c['violations']} of {c['points']} sampled points (max {c['max_eigenvalue']:+.3g}), so no "
                 "contraction of the decoded field is claimed")
    else:
        chart = (f"the gated chart dynamics contract at all {c['points']} sampled points (max eigenvalue "
                 f"{c['max_eigenvalue']:+.3g}): the decoded field contracts there in the metric pulled back "
                 "from the chart (a sampled check, not a proof)")
    ambient = (f"in the robot's Euclidean metric, sym(∂ẋ/∂x) ≥ 0 at {a['violations']} of {a['points']} decoded "
               f"points (max {a['max_eigenvalue']:+.3g})")
    if a["non_finite"]:
        ambient += f", and ∂ẋ/∂x is not finite at {a['non_finite']}"
    return f"{chart}; {ambient}"
