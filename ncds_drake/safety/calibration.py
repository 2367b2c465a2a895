"""Calibration of the obstacle levels α_k (paper appendix alpha), and the paper's own recipe.

Along latent rays from the code of obstacle k (the latent point decoding nearest to its
centre), bisection finds where the decoded position crosses the sphere ‖μ_P − o_k‖ = r_k;
α_k = ρ × the median volume share V_k/V₀ − 1 there puts S_k = ρ on the real boundary
(:func:`calibrate`). It agrees with the closed form ``SafetyField.analytic_alpha`` to
round-off, which is therefore the default: a moved obstacle needs no recalibration.
:func:`boundary_error` measures where the ρ-level decodes; :func:`paper_recipe` is the
paper's single α on the normalised full-metric volume V̄ = V/V_max, for comparison.
"""

import numpy as np
import torch

from ncds_drake.errors import NCDSError
from ncds_drake.latent.manifold import project_to_manifold


def obstacle_code(field, o) -> np.ndarray:
    """The latent point whose decoding is nearest to o's centre: from the nearest demo
    sample's code, 200 Adam steps on ‖μ_P(z) − o‖²."""
    s, P = field.position_start, len(o.center)
    demos = np.concatenate(field.skill.dataset.positions)
    z0 = field.skill.encode(demos[np.argmin(o.distance(demos[:, s:]))])
    return project_to_manifold(field.skill, np.asarray(o.center)[None], z0[None], slice(s, s + P), iterations=200)[0]


def ray_directions(d: int, rays: int) -> np.ndarray:
    """``rays`` unit directions in R^d: evenly spaced angles in 2-D, seeded Gaussian ones above."""
    if d == 2:
        ang = np.linspace(0, 2 * np.pi, rays, endpoint=False)
        return np.stack([np.cos(ang), np.sin(ang)], axis=1)
    v = np.random.default_rng(0).standard_normal((rays, d))
    return v / np.linalg.norm(v, axis=1, keepdims=True)


def decoded_distance(field, o, z) -> np.ndarray:
    """‖μ_P(z) − o‖ for latent points (…, d)."""
    return o.distance(field.skill.decode(z)[..., field.position_start:]) + o.radius


def bisect(fn, zc, dirs, lo: float, hi: float, iterations: int = 40) -> np.ndarray:
    """Along zc + t·dir, the t in [lo, hi] where fn changes sign; NaN on a ray where
    fn(lo) < 0 < fn(hi) does not hold (no crossing to find)."""
    lo, hi = np.full(len(dirs), lo), np.full(len(dirs), hi)
    valid = (fn(zc + lo[:, None] * dirs) < 0) & (fn(zc + hi[:, None] * dirs) > 0)
    for _ in range(iterations):
        mid = 0.5 * (lo + hi)
        neg = fn(zc + mid[:, None] * dirs) < 0
        lo, hi = np.where(neg, mid, lo), np.where(neg, hi, mid)
    return np.where(valid, 0.5 * (lo + hi), np.nan)


def boundary_points(field, o, rays: int = 16, reach: float = 3.0) -> tuple[np.ndarray, np.ndarray]:
    """(o's code, the latent points (≤ rays, d) where rays from it decode onto o's sphere)."""
    zc = obstacle_code(field, o)
    dirs = ray_directions(len(zc), rays)
    if decoded_distance(field, o, zc[None])[0] >= o.radius:
        raise NCDSError(f"obstacle {list(o.center)} with radius {o.radius} does not meet the skill's decoded "
                        "manifold: no latent point decodes inside it")
    t = bisect(lambda z: decoded_distance(field, o, z) - o.radius, zc, dirs, 0.0, reach)
    ok = np.isfinite(t)
    return zc, zc + t[ok, None] * dirs[ok]


def calibrate(field, rays: int = 16, reach: float = 3.0) -> dict:
    """Set ``field.alphas`` by the appendix's calibration (module docstring) and report the
    decoded radius of each calibrated ρ-level along the rays, relative to r_k."""
    alphas = []
    for k, o in enumerate(field.obstacles):
        _, zb = boundary_points(field, o, rays, reach)
        with torch.no_grad():
            share = field.shares(torch.as_tensor(zb, dtype=torch.float32))[:, 1 + k].numpy()
        if not np.any(np.isfinite(share)):
            raise NCDSError(f"obstacle {k}: no latent ray from its code crosses its boundary within {reach} "
                            "latent units; is it much larger than the demonstrated region?")
        alphas.append(field.config.rho * float(np.nanmedian(share)))
    field.alphas = alphas
    return {"alphas": alphas,
            "boundary_relative_radius": [boundary_error(field, k, rays, reach) for k in range(len(alphas))]}


def boundary_error(field, k: int, rays: int = 16, reach: float = 3.0) -> np.ndarray:
    """Decoded radius ‖μ_P − o_k‖ / r_k where S_k = ρ, along latent rays from o_k's code."""
    o = field.obstacles[k]
    zc = obstacle_code(field, o)
    dirs = ray_directions(len(zc), rays)

    def excess(z):
        with torch.no_grad():
            return field.config.rho - field.fields(torch.as_tensor(z, dtype=torch.float32))[:, 1 + k].numpy()
    t = bisect(lambda z: -excess(z), zc, dirs, 0.0, reach)
    ok = np.isfinite(t)
    out = np.full(len(dirs), np.nan)
    out[ok] = decoded_distance(field, o, zc + t[ok, None] * dirs[ok]) / o.radius
    return out


def paper_recipe(field, k: int, grid_z: torch.Tensor, rays: int = 16, reach: float = 3.0, alpha=None):
    """The paper's recipe (appendix alpha) for obstacle k: V̄ = V/V_max on the latent grid
    (the full metric, J_μ and J_σ terms, the field's obstacles), S = α/V̄, α = ρ × the median
    V̄ on the true boundary (unless given). Along the calibration rays from the obstacle's
    code, the first S = ρ crossing (march of 64 samples out to 3× the boundary, then bisection)
    and its decoded radius ‖μ_P − o‖/r (NaN where the ray never crosses). Returns (α, ratios)."""
    o, rho = field.obstacles[k], field.config.rho
    with torch.no_grad():
        v_max = float(field.metric.volume(grid_z).max())

        def s_of(zz, a):
            return a * v_max / field.metric.volume(torch.as_tensor(zz, dtype=torch.float32)).numpy()

        zc = obstacle_code(field, o)
        dirs = ray_directions(len(zc), rays)
        tb = bisect(lambda zz: decoded_distance(field, o, zz) - o.radius, zc, dirs, 0.0, reach)
        dirs, tb = dirs[np.isfinite(tb)], tb[np.isfinite(tb)]          # rays that meet the true boundary
        rays = len(dirs)
        if alpha is None:
            zb = torch.as_tensor(zc + tb[:, None] * dirs, dtype=torch.float32)
            alpha = rho * float(np.median(field.metric.volume(zb).numpy() / v_max))
        ts = np.linspace(0.0, 3.0, 65)[:, None] * tb[None, :]                # (65, rays)
        S = np.stack([s_of(zc + t[:, None] * dirs, alpha) for t in ts])
        first = np.argmax(S >= rho, axis=0)                                  # first sample at or above ρ
        crosses = (S >= rho).any(axis=0) & (first > 0)
        j = np.arange(rays)
        lo, hi = ts[np.maximum(first - 1, 0), j], ts[first, j]
        for _ in range(30):
            mid = 0.5 * (lo + hi)
            below = s_of(zc + mid[:, None] * dirs, alpha) < rho
            lo, hi = np.where(below, mid, lo), np.where(below, hi, mid)
        ratios = decoded_distance(field, o, zc + 0.5 * (lo + hi)[:, None] * dirs) / o.radius
        ratios = np.where(crosses, ratios, np.nan)
    return alpha, ratios
