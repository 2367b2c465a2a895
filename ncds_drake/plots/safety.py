"""Figures of Riemannian safety regions on the latent plane of a 2-D latent skill (matplotlib,
Agg): the paper's Fig. obstacle_definition (from obstacle to calibrated distance field) and
Fig. toy_example (modulated latent flows around convex and concave obstacles).

Both figures work on a grid over the encoded demonstrations' bounding box, padded by ``pad``
of its size on every side. The latent rollouts of the toy figure integrate ż = f̂(z) =
``field.modulate(z, f(z))`` directly in the latent space with RK4 (batched; the decoder is
only needed for S and ∇S, never for the picture), so they show the modulated latent field
itself, with no transition phase.

A field compiled with ``SafetyField.compile`` specialises to each batch size it sees (tens of
seconds per new size); ``batched`` evaluates any batch in fixed-size chunks (the last one
padded), so a compiled field sees a single size.
"""

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import torch  # noqa: E402
from matplotlib.colors import LogNorm  # noqa: E402

from ncds_drake.errors import NCDSError  # noqa: E402
from ncds_drake.plots.figure import save_figure  # noqa: E402
from ncds_drake.validate import positive, positive_int  # noqa: E402


# Grids, batches and latent rollouts.
def _require_plane(skill) -> None:
    if getattr(skill, "latent_dim", None) != 2:
        raise NCDSError(f"the latent-plane figures need a 2-D latent skill, got latent dimension "
                        f"{getattr(skill, 'latent_dim', None)}")


def demo_codes(skill) -> list[np.ndarray]:
    """The encoded demonstrations, one (T, d) array each."""
    return [skill.encode(p) for p in skill.dataset.positions]


def latent_box(skill, pad: float = 0.25, scale: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """Corners of the encoded demonstrations' box, scaled by ``scale`` about its centre and
    padded by ``pad`` of its size on every side."""
    z = np.concatenate(demo_codes(skill))
    lo, hi = z.min(axis=0), z.max(axis=0)
    mid, half = 0.5 * (lo + hi), 0.5 * (hi - lo) * scale * (1.0 + 2.0 * pad)
    return mid - half, mid + half


def latent_grid(skill, n: int, pad: float = 0.25):
    """(gx, gy, z): an n × n grid over the padded demo box; z (n², 2) float32."""
    n = positive_int(n, "grid size n")
    lo, hi = latent_box(skill, pad)
    gx, gy = np.meshgrid(np.linspace(lo[0], hi[0], n), np.linspace(lo[1], hi[1], n))
    return gx, gy, torch.as_tensor(np.stack([gx.ravel(), gy.ravel()], axis=1), dtype=torch.float32)


def batched(fn, z: torch.Tensor, batch: int | None = None):
    """fn on the rows of z in chunks of ``batch`` rows (the last chunk padded with copies of
    its last row), concatenated: one batch size for a compiled field. fn returns a tensor or
    a tuple of tensors with the batch first. ``batch=None``: one call on all of z."""
    if batch is None or len(z) == batch:
        return fn(z)
    batch = positive_int(batch, "batch")
    chunks = []
    for start in range(0, len(z), batch):
        part = z[start:start + batch]
        rows = len(part)
        if rows < batch:
            part = torch.cat([part, part[-1:].expand(batch - rows, *part.shape[1:])])
        out = fn(part)
        chunks.append(tuple(o[:rows] for o in out) if isinstance(out, tuple) else out[:rows])
    if isinstance(chunks[0], tuple):
        return tuple(torch.cat(c) for c in zip(*chunks))
    return torch.cat(chunks)


def modulated_velocity(field, z: torch.Tensor) -> torch.Tensor:
    """f̂(z) = G_M(z)(f(z) + β g(z)), the modulated latent field (B, d)."""
    return field.modulate(z, field.skill.latent_field(z))[0]


def latent_rollout(field, z0, steps: int, dt: float, batch: int | None = None) -> np.ndarray:
    """RK4 integral curves of ż = f̂(z) from latent starts z0 (B, d): (B, steps + 1, d)."""
    steps, dt = positive_int(steps, "steps"), positive(dt, "dt")
    z = torch.as_tensor(np.asarray(z0), dtype=field.skill.dtype)

    def v(q):
        return batched(lambda b: modulated_velocity(field, b), q, batch)

    out = [z]
    with torch.no_grad():
        for _ in range(steps):
            k1 = v(z)
            k2 = v(z + 0.5 * dt * k1)
            k3 = v(z + 0.5 * dt * k2)
            k4 = v(z + dt * k3)
            z = z + dt / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
            out.append(z)
    path = torch.stack(out, dim=1).double().numpy()
    if not np.all(np.isfinite(path)):
        raise NCDSError(f"the latent rollout left the finite range (dt={dt} may be too large)")
    return path


def default_horizon(skill) -> tuple[int, float]:
    """(steps, dt): about three mean demonstration durations at four demo sampling steps."""
    ds = skill.dataset
    dt = 4.0 * ds.dt
    duration = float(np.mean([t[-1] - t[0] for t in ds.times]))
    return max(1, int(round(3.0 * duration / dt))), dt


# Drawing helpers.
def _decoration(ax, skill, codes, lo, hi, legend: bool = False):
    for i, z in enumerate(codes):
        ax.plot(z[:, 0], z[:, 1], color="black", lw=0.8, alpha=0.8, label="encoded demos" if i == 0 else None)
    zt = skill.encode(skill.target)
    ax.plot(zt[0], zt[1], marker="*", color="red", mec="white", ms=13, ls="none", label="target m(x*)")
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_aspect("equal")
    ax.set_xlabel("z₁")
    ax.set_ylabel("z₂")
    if legend:
        ax.legend(loc="lower left", fontsize=6, framealpha=0.7)


def _contour(ax, gx, gy, data, level, **kw):
    """A contour line at ``level`` when the data cross it (matplotlib warns otherwise)."""
    data = np.asarray(data).reshape(gx.shape)
    if np.nanmin(data) < level < np.nanmax(data):
        ax.contour(gx, gy, data, levels=[level], **kw)


def _log_norm(data, floor: float, ceiling: float) -> LogNorm:
    d = np.clip(np.asarray(data), floor, ceiling)
    return LogNorm(vmin=max(float(d.min()), floor), vmax=max(float(d.max()), floor * 10))




# Fig. obstacle_definition.
def obstacle_maps(field, n: int = 60, pad: float = 0.25, obstacle: int = 0) -> dict:
    """The four maps of Fig. obstacle_definition on the latent grid: the decoded distance
    ‖μ_P(z) − o‖, the full metric volume V(z) (all of the field's obstacles, J_μ and J_σ
    terms), the obstacle's volume share V_o/V₀ − 1 (before α) and its calibrated S_o."""
    _require_plane(field.skill)
    gx, gy, z = latent_grid(field.skill, n, pad)
    o = field.obstacles[obstacle]
    s = field.metric.ambient.position_start
    with torch.no_grad():
        x = field.decode(z)
        volume = field.metric.volume(z).numpy()
        share = field.shares(z)[:, 1 + obstacle].numpy()
        calibrated = field.fields(z)[:, 1 + obstacle].numpy()
    distance = o.distance(x.numpy()[:, s:]) + o.radius
    return {"gx": gx, "gy": gy, "distance": distance, "volume": volume, "share": share, "S": calibrated,
            "radius": o.radius, "alpha": field.alphas[obstacle]}


def plot_obstacle_definition(field, path, n: int = 60, pad: float = 0.25, obstacle: int = 0) -> Path:
    """Fig. obstacle_definition for obstacle ``obstacle`` of a calibrated ``SafetyField`` of a
    2-D latent skill, four panels on the latent plane:

    (1) the obstacle: the decoded distance ‖μ_P(z) − o‖ and the real boundary (= r, white);
    (2) the metric volume V(z) = √det M(z) with the obstacle (log scale): its bump sits on
        the obstacle, on top of the obstacle-free volume that varies across the plane;
    (3) the inverted volume before α: 1/(V_o/V₀ − 1), the obstacle's volume normalised by
        the obstacle-free one V₀ (the code's per-cause normalisation, see ``safety.py``;
        the paper normalises by the grid's extreme volumes), with the real boundary (white)
        and its uncalibrated ρ-level (red, α = 1);
    (4) the calibrated S_o = α/(V_o/V₀ − 1): its ρ-level (red, dashed) lies on the real
        boundary (white)."""
    m = obstacle_maps(field, n, pad, obstacle)
    gx, gy, r = m["gx"], m["gy"], m["radius"]
    rho, nu = field.config.rho, field.config.nu
    codes = demo_codes(field.skill)
    lo, hi = latent_box(field.skill, pad)
    fig, axes = plt.subplots(1, 4, figsize=(19, 4.9))
    inverse = 1.0 / np.maximum(m["share"], 1e-12)
    panels = [
        (m["distance"], "viridis", None, f"(1) obstacle: decoded distance ‖μ_P(z) − o‖ [{field.skill.dataset.units}]"
                                         f"\nwhite: real boundary r = {r:.3g}"),
        (m["volume"], "magma", _log_norm(m["volume"], 1e-300, np.inf), "(2) metric volume V(z) = √det M(z)\n"
                                                                        "with the obstacle (log scale)"),
        (inverse, "cividis", _log_norm(inverse, 1e-3 * rho, 1e3 * nu),
         "(3) inverted volume before α: 1/(V_o/V₀ − 1)\nwhite: real boundary, red: its level ρ (α = 1)"),
        (m["S"], "cividis", _log_norm(m["S"], 1e-2 * rho, 10 * nu),
         f"(4) calibrated S_o = α/(V_o/V₀ − 1), α = {m['alpha']:.3g}\nred dashed: S_o = ρ, white: real boundary"),
    ]
    for ax, (data, cmap, norm, title) in zip(axes, panels):
        shown = data if norm is None else np.clip(data, norm.vmin, norm.vmax)
        im = ax.pcolormesh(gx, gy, shown.reshape(gx.shape), cmap=cmap, norm=norm, shading="auto")
        fig.colorbar(im, ax=ax, fraction=0.046, pad=0.03)
        _contour(ax, gx, gy, m["distance"], r, colors="white", linewidths=2.2)
        ax.set_title(title, fontsize=8.5)
        _decoration(ax, field.skill, codes, lo, hi, legend=ax is axes[0])
    _contour(axes[2], gx, gy, inverse, rho, colors="red", linewidths=1.4)
    _contour(axes[3], gx, gy, m["S"], rho, colors="red", linewidths=1.4, linestyles="--")
    fig.suptitle(f"{field.skill.metadata.get('dataset', 'latent skill')}: from obstacle to scaled distance field "
                 f"(obstacle {obstacle}, centre {np.round(field.obstacles[obstacle].center, 3).tolist()})", fontsize=10)
    return save_figure(fig, path)


# Fig. toy_example.
def plot_toy_example(panels, path, n: int = 40, pad: float = 0.25, steps: int | None = None,
                     dt: float | None = None, batch: int | None = None, tolerance: float | None = None) -> Path:
    """Fig. toy_example: modulated latent flows, one panel per entry of ``panels``.

    Each entry is a dict: ``field`` (a calibrated ``SafetyField`` of a 2-D latent skill; its
    config and ``guide`` decide the tangential field), ``title``, and optionally ``starts``
    (latent starts (B, 2); default: the demos' first codes). Drawn: min(S_D, S_O) (log
    colour), the unsafe boundary S = ρ (white), streamlines of f̂ (grey), the RK4 latent
    rollouts from the starts (``latent_rollout``: ``steps`` × ``dt``, default about three demo
    durations), their ends (green dot: within ``tolerance`` of the target's code, default 2%
    of the box diagonal; red cross: not), the guide's geodesic (dashed), demos and target.
    The paper's four panels are (a) convex, no tangential field, (b) concave, none, (c) and
    (d) concave with the left and the right tangential field."""
    panels = list(panels)
    if not panels:
        raise NCDSError("plot_toy_example needs at least one panel")
    skill = panels[0]["field"].skill
    _require_plane(skill)
    default_steps, default_dt = default_horizon(skill)
    steps = steps or default_steps
    dt = dt or default_dt
    gx, gy, z = latent_grid(skill, n, pad)
    lo, hi = latent_box(skill, pad)
    tolerance = tolerance or 0.02 * float(np.linalg.norm(hi - lo))
    codes = demo_codes(skill)
    zt = skill.encode(skill.target)
    fig, axes = plt.subplots(1, len(panels), figsize=(4.9 * len(panels), 4.9), squeeze=False)
    for ax, panel in zip(axes[0], panels):
        field = panel["field"]
        rho, nu = field.config.rho, field.config.nu
        with torch.no_grad():
            guards = field.guards(z).numpy()
            v = batched(lambda b: modulated_velocity(field, b), z, batch).numpy()
        S = guards.min(axis=1)
        norm = _log_norm(S, 1e-2 * rho, 10 * nu)
        im = ax.pcolormesh(gx, gy, np.clip(S, norm.vmin, norm.vmax).reshape(gx.shape), cmap="Blues_r",
                           norm=norm, shading="auto")
        fig.colorbar(im, ax=ax, fraction=0.046, pad=0.03, label="min(S_D, S_O)")
        ax.streamplot(gx, gy, v[:, 0].reshape(gx.shape), v[:, 1].reshape(gx.shape), color="0.55",
                      density=1.0, linewidth=0.6, arrowsize=0.7)
        _contour(ax, gx, gy, S, rho, colors="white", linewidths=2.0)
        starts = np.asarray(panel.get("starts", np.stack([c[0] for c in codes])), dtype=np.float64)
        paths = latent_rollout(field, starts, steps, dt, batch)
        reached = np.linalg.norm(paths[:, -1] - zt, axis=1) <= tolerance
        for i, p in enumerate(paths):
            ax.plot(p[:, 0], p[:, 1], color="tab:orange", lw=1.3, label="modulated rollouts" if i == 0 else None)
        ax.plot(starts[:, 0], starts[:, 1], "o", color="magenta", ms=3.5, ls="none")
        ax.plot(paths[reached, -1, 0], paths[reached, -1, 1], "o", color="limegreen", ms=5, ls="none")
        ax.plot(paths[~reached, -1, 0], paths[~reached, -1, 1], "x", color="red", ms=8, mew=2, ls="none",
                label="stopped short" if (~reached).any() else None)
        if field.guide is not None:
            g = field.guide.path.numpy()
            ax.plot(g[:, 0], g[:, 1], "--", color="tab:green", lw=1.6, label="geodesic guide")
        _decoration(ax, skill, codes, lo, hi, legend=True)
        ax.set_title(f"{panel.get('title', '')}\n{int(reached.sum())}/{len(reached)} reach the target", fontsize=9)
        panel["paths"], panel["reached"] = paths, reached
    return save_figure(fig, path)
