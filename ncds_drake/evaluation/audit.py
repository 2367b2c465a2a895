"""Contraction audit of the *realized* field: is sym(∂f/∂x) negative definite?

The paper's Ĵ is negative definite by construction, but the field the code computes,
f(x) = ẋ0 + ∫₀¹ Ĵ(x0 + t(x−x0))(x−x0) dt, has Jacobian
∂f/∂x = ∫₀¹ Ĵ(c(t)) dt + ∫₀¹ t ∂Ĵ/∂x(c(t))·(x−x0) dt, and the second term is not
controlled: in D ≥ 2 it can make the field expand. This audit samples a region (a grid
and random points), computes ∂f/∂x by autograd in float64, and reports the largest
eigenvalue of its symmetric part. A clean report is evidence at the sampled points, not a
proof.

Models that contract in a learned metric (``metric``: a chart y = ψ(x) with Θ = J_ψ) are
audited in that metric: the generalized Jacobian F = ∂(Θ f)/∂x · Θ⁻¹ (the Jacobian of the
realized field pushed into the chart, ∂ẏ/∂y) must have sym(F) negative definite.
"""

from dataclasses import asdict, dataclass
from typing import Callable

import numpy as np
import torch

from ncds_drake.errors import NCDSError
from ncds_drake.evaluation.metrics import enlarge
from ncds_drake.fields.jacobian import jacobian_of
from ncds_drake.skills.plain import Skill


@dataclass
class AuditConfig:
    """Where and how densely to look."""

    enlarge: float = 0.5      # region: the demos' bounding box grown by this fraction
    grid: int = 50            # grid points per axis (used while grid**D <= max_grid)
    max_grid: int = 100_000
    samples: int = 2000       # uniform random points in the region
    seed: int = 0
    worst: int = 5            # how many of the worst points to list
    batch: int = 4096

    def __post_init__(self):
        if not (np.isfinite(self.enlarge) and self.enlarge >= 0) or self.grid < 2 or self.samples < 0 or self.batch < 1:
            raise NCDSError("audit options: enlarge >= 0 (finite), grid >= 2, samples >= 0 and batch >= 1 are required")
        if self.samples > self.max_grid * 10:
            raise NCDSError(f"audit options: at most {self.max_grid * 10} random samples (the points are held in "
                            f"memory at once), got {self.samples}")


def audit_points(lo: np.ndarray, hi: np.ndarray, cfg: AuditConfig) -> tuple[np.ndarray, int]:
    """Grid (when small enough) plus random points in [lo, hi]; returns points and grid size."""
    D = len(lo)
    parts = []
    n_grid = 0
    if cfg.grid ** D <= cfg.max_grid:
        axes = [np.linspace(lo[d], hi[d], cfg.grid) for d in range(D)]
        grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, D)
        parts.append(grid)
        n_grid = len(grid)
    parts.append(np.random.default_rng(cfg.seed).uniform(lo, hi, size=(cfg.samples, D)))
    return np.concatenate(parts), n_grid


def generalized_jacobians(field: Callable, theta: Callable) -> Callable[[torch.Tensor], torch.Tensor]:
    """x ↦ F(x) = ∂(Θ f)/∂x · Θ⁻¹, the Jacobian of f in the metric ΘᵀΘ (∂ẏ/∂y when Θ = ∂y/∂x)."""
    def jacobians(x):
        G = jacobian_of(lambda p: torch.bmm(theta(p), field(p).unsqueeze(-1)).squeeze(-1), x)
        return torch.linalg.solve(theta(x), G, left=False)
    return jacobians


def metric_jacobians(model) -> Callable[[torch.Tensor], torch.Tensor]:
    """F(x) for a model with a ``chart`` (ψ(x), Θ = J_ψ(x))."""
    return generalized_jacobians(model, lambda x: model.chart(x)[1])


def max_sym_eigenvalues(field: Callable[[torch.Tensor], torch.Tensor] | None, points: np.ndarray,
                        batch: int = 4096, jacobians: Callable | None = None, strict: bool = True) -> np.ndarray:
    """λmax(sym ∂f/∂x) at each point, Jacobians by autograd in float64 (or ``jacobians(x)``).

    ``strict=False`` returns NaN where a Jacobian is not finite instead of failing.
    """
    jacobians = jacobians or (lambda x: jacobian_of(field, x))
    out = []
    for chunk in np.array_split(points, max(1, int(np.ceil(len(points) / batch)))):
        J = jacobians(torch.as_tensor(chunk, dtype=torch.float64)).detach()
        bad = ~torch.isfinite(J).flatten(1).all(dim=1)
        if bad.any() and strict:
            raise NCDSError("the field's Jacobian is not finite at some audit points")
        lam = torch.linalg.eigvalsh(0.5 * (J + J.transpose(1, 2)).masked_fill(bad[:, None, None], 0.0))[:, -1]
        out.append(lam.masked_fill(bad, float("nan")).numpy())
    return np.concatenate(out)


def audit_field(field: Callable[[torch.Tensor], torch.Tensor], lo, hi, cfg: AuditConfig | None = None,
                inner: tuple[np.ndarray, np.ndarray] | None = None, jacobians: Callable | None = None) -> dict:
    """Audit any float64 batched field on the box [lo, hi].

    ``inner`` (a smaller box, e.g. the demos' bounding box) splits the report into
    "demo region" and "beyond"; ``jacobians`` replaces ∂f/∂x (e.g. by ``metric_jacobians``).
    """
    cfg = cfg or AuditConfig()
    lo, hi = np.asarray(lo, dtype=np.float64), np.asarray(hi, dtype=np.float64)
    points, n_grid = audit_points(lo, hi, cfg)
    lam = max_sym_eigenvalues(field, points, cfg.batch, jacobians)
    violating = lam >= 0
    order = np.argsort(-lam)[:cfg.worst]
    report = {"points": int(len(points)), "grid_points": n_grid, "random_points": int(len(points) - n_grid),
              "region": {"lo": lo.tolist(), "hi": hi.tolist()}, "config": asdict(cfg),
              "max_eigenvalue": float(lam.max()), "median_eigenvalue": float(np.median(lam)),
              "violation_fraction": float(violating.mean()), "violations": int(violating.sum()),
              "worst": [{"x": points[i].tolist(), "eigenvalue": float(lam[i])} for i in order]}
    if inner is not None:
        ilo, ihi = (np.asarray(b, dtype=np.float64) for b in inner)
        mask = np.all((points >= ilo) & (points <= ihi), axis=1)
        for name, m in (("demo_region", mask), ("beyond", ~mask)):
            report[name] = {"points": int(m.sum()),
                            "max_eigenvalue": float(lam[m].max()) if m.any() else None,
                            "violation_fraction": float(violating[m].mean()) if m.any() else None}
    report["verdict"] = verdict(report)
    return report


def verdict(report: dict) -> str:
    n = report["points"]
    if report["violations"]:
        return (f"NOT CONTRACTING: sym(∂f/∂x) has a non-negative eigenvalue at {report['violations']} of {n} "
                f"sampled points (max {report['max_eigenvalue']:+.3g})")
    return (f"no violation found in {n} sampled points (max eigenvalue {report['max_eigenvalue']:+.3g}); "
            "this is a sampled check, not a proof")


def quadrature_error(skill: Skill, points: np.ndarray) -> dict:
    """max ‖f_K(x) − f_2K(x)‖ over the points: how far the K-node line integral is from converged."""
    s64 = skill.to(torch.float64)
    x = torch.as_tensor(s64.scaling.to_model(points), dtype=torch.float64)
    K = skill.config.nodes
    with torch.no_grad():
        a, b = s64.model(x, "quadrature", K), s64.model(x, "quadrature", 2 * K)
    err = (a - b).norm(dim=1) * skill.scaling.scale
    return {"nodes": K, "max_abs_error": float(err.max()),
            "max_relative_error": float((err / (b.norm(dim=1) * skill.scaling.scale).clamp_min(1e-12)).max())}


def euclidean_constant(skill: Skill, points: np.ndarray) -> float:
    """κ = max σ_max(J_ψ) · max 1/σ_min(J_ψ) over ``points``: two curves of a metric skill that
    stay among them are within κ e^{−μt} of their initial Euclidean distance (sampled, not a bound
    over all of R^D)."""
    x = torch.as_tensor(skill.scaling.to_model(points), dtype=torch.float64)
    with torch.no_grad():
        sigma = torch.cat([torch.linalg.svdvals(skill.model.chart(c)[1]) for c in x.split(4096)])
    return float(sigma[:, 0].max() / sigma[:, -1].min())


def audit_skill(skill: Skill, cfg: AuditConfig | None = None) -> dict:
    """The full contraction audit of a skill (``ncds-drake certify``)."""
    cfg = cfg or AuditConfig()
    box = skill.dataset.bounds()
    lo, hi = enlarge(*box, cfg.enlarge)
    s64 = skill.to(torch.float64)
    jacobians, metric = None, "identity"
    if hasattr(s64.model, "chart"):  # the generalized Jacobian is the same in model and dataset units
        center, scale = (torch.as_tensor(v, dtype=torch.float64) for v in (s64.scaling.center, s64.scaling.scale))
        in_chart = metric_jacobians(s64.model)
        jacobians, metric = (lambda x: in_chart((x - center) / scale)), "J_ψᵀJ_ψ (learned flow ψ)"
    report = audit_field(s64.field, lo, hi, cfg, inner=box, jacobians=jacobians)
    report["metric"] = metric
    if hasattr(s64.model, "chart"):
        report["euclidean_constant"] = euclidean_constant(s64, audit_points(lo, hi, cfg)[0])
    if skill.config.model == "ncds":  # the others have no line integral
        points, _ = audit_points(lo, hi, AuditConfig(grid=2, samples=500, seed=cfg.seed + 1))
        report["quadrature"] = quadrature_error(skill, points)
    certified = getattr(skill.model, "certified_bound", None)
    report["skill"] = {"dataset": skill.metadata.get("dataset"), "dim": skill.dim, "model": skill.config.model,
                       "anchor": skill.config.anchor, "regulariser": skill.config.regulariser,
                       "jacobian": skill.config.jacobian,
                       "designed_bound": certified or ("sym(Ĵ) = −(JᵀJ + diag ε) with ε > 0 "
                                                       f"({skill.config.regulariser}) is negative definite by "
                                                       "construction; the realized field is not covered"),
                       "certified": certified is not None}
    if certified:
        report["verdict"] += f"; by construction: {certified}"
    return report
