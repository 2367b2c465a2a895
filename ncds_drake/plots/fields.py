"""Figures (matplotlib, Agg): the learned field with demos and integral curves (paper Fig.
example / LASA_Full_Dataset), and heatmaps of contraction rate and spread of the realized
Jacobian. Only the first two coordinates are drawn; other coordinates are held at the
target's values for the field and the heatmaps.
"""

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import torch  # noqa: E402

from ncds_drake.evaluation.metrics import contraction_rate, contraction_spread, enlarge  # noqa: E402
from ncds_drake.plots.figure import save_figure  # noqa: E402
from ncds_drake.skills.plain import Skill  # noqa: E402


def _plane(skill: Skill, n: int, box_enlarge: float):
    lo, hi = enlarge(*skill.dataset.bounds(), box_enlarge)
    gx, gy = np.meshgrid(np.linspace(lo[0], hi[0], n), np.linspace(lo[1], hi[1], n))
    points = np.tile(skill.target, (n * n, 1))
    points[:, 0], points[:, 1] = gx.ravel(), gy.ravel()
    return gx, gy, points, lo, hi


def _demos(ax, skill: Skill):
    for i, p in enumerate(skill.dataset.positions):
        ax.plot(p[:, 0], p[:, 1], color="black", lw=1.2, label="demonstrations" if i == 0 else None)
    ax.plot(*skill.target[:2], marker="*", color="red", ms=12, ls="none", label="target")


def draw_field(ax, skill: Skill, n: int = 60, box_enlarge: float = 0.5, steps: int | None = None,
               title: str | None = None, legend: bool = True) -> None:
    """Streamlines of f, demonstrations (black), integral curves from the demo starts (orange)
    and from the plot corners (green), on ``ax``."""
    gx, gy, points, lo, hi = _plane(skill, n, box_enlarge)
    v = skill.velocity(points)
    speed = np.linalg.norm(v[:, :2], axis=1).reshape(gx.shape)
    ax.streamplot(gx, gy, v[:, 0].reshape(gx.shape), v[:, 1].reshape(gx.shape), color=speed,
                  cmap="Greys", density=1.4, linewidth=0.7, arrowsize=0.8)
    _demos(ax, skill)
    steps = steps or 2 * max(len(p) for p in skill.dataset.positions)
    starts = np.stack([p[0] for p in skill.dataset.positions])
    corners = np.tile(skill.target, (4, 1))
    corners[:, :2] = [[lo[0], lo[1]], [lo[0], hi[1]], [hi[0], lo[1]], [hi[0], hi[1]]]
    for group, color, label in ((starts, "tab:orange", "from demo starts"), (corners, "tab:green", "from corners")):
        curves = skill.rollout(group, steps)
        for i, c in enumerate(curves):
            ax.plot(c[:, 0], c[:, 1], color=color, lw=1.6, label=label if i == 0 else None)
        ax.plot(group[:, 0], group[:, 1], "o", color="magenta", ms=4)
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_aspect("equal")
    ax.set_title(title or f"{skill.metadata.get('dataset', 'skill')}: NCDS field ({skill.config.anchor} anchor)",
                 fontsize=9)
    ax.set_xlabel(f"x₁ [{skill.dataset.units}]")
    ax.set_ylabel(f"x₂ [{skill.dataset.units}]")
    if legend:
        ax.legend(loc="best", fontsize=7)


def plot_field(skill: Skill, path, **kw) -> Path:
    """One skill's field (see :func:`draw_field`) as a PNG."""
    fig, ax = plt.subplots(figsize=(6, 5.4))
    draw_field(ax, skill, **kw)
    return save_figure(fig, path)


def plot_fields(skills: list[Skill], titles: list[str], path, columns: int = 4, caption: str = "") -> Path:
    """Several skills' fields side by side (the paper's ablation figures)."""
    rows = int(np.ceil(len(skills) / columns))
    fig, axes = plt.subplots(rows, columns, figsize=(4 * columns, 3.8 * rows), squeeze=False)
    for ax, skill, title in zip(axes.ravel(), skills, titles):
        draw_field(ax, skill, n=40, title=title, legend=False)
    for ax in axes.ravel()[len(skills):]:
        ax.axis("off")
    if caption:
        fig.text(0.01, 0.005, caption, fontsize=7, color="grey")
    return save_figure(fig, path)


def plot_contraction(skill: Skill, path, n: int = 50, box_enlarge: float = 0.5) -> Path:
    """Heatmaps of λmax(sym ∂f/∂x) (red where ≥ 0: expanding) and of the spread λmax − λmin."""
    gx, gy, points, lo, hi = _plane(skill, n, box_enlarge)
    J = skill.to(torch.float64).jacobian(points)
    rate = contraction_rate(J).reshape(gx.shape)
    spread = contraction_spread(J).reshape(gx.shape)
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.6))
    bound = max(abs(rate.min()), abs(rate.max()), 1e-12)
    for ax, data, cmap, name, kw in ((axes[0], rate, "RdBu_r", "λmax of sym ∂f/∂x  (≥ 0: not contracting)",
                                      {"vmin": -bound, "vmax": bound}),
                                     (axes[1], spread, "viridis", "contraction spread λmax − λmin", {})):
        im = ax.pcolormesh(gx, gy, data, cmap=cmap, shading="auto", **kw)
        fig.colorbar(im, ax=ax)
        if data is rate and (rate >= 0).any():
            ax.contour(gx, gy, rate, levels=[0.0], colors="red", linewidths=1.2)
        _demos(ax, skill)
        ax.set_title(name, fontsize=10)
        ax.set_aspect("equal")
    fig.suptitle(f"{skill.metadata.get('dataset', 'skill')}: realized Jacobian on the plane "
                 f"({(rate >= 0).mean():.1%} of grid points not contracting)", fontsize=10)
    return save_figure(fig, path)


def plot_loss(skill: Skill, path) -> Path:
    """Training loss per epoch (log scale)."""
    fig, ax = plt.subplots(figsize=(5, 3.4))
    ax.semilogy(skill.metadata.get("loss_history", []))
    ax.set_xlabel("epoch")
    ax.set_ylabel("velocity MSE (model units)")
    ax.set_title("training loss")
    return save_figure(fig, path)


def plot_latent(skill, path, panels: int = 3) -> Path:
    """A latent skill: its latent field with the encoded demonstrations (left), then the
    demonstrations (black) and the decoded rollouts from their starts (orange) in the first
    ``panels`` pairs of ambient coordinates."""
    from ncds_drake.evaluation.evaluate import reproduce_demos
    pairs = [(i, i + 1) for i in range(0, skill.dim - 1, 2)][:panels]
    fig, axes = plt.subplots(1, 1 + len(pairs), figsize=(4.2 * (1 + len(pairs)), 4.2))
    if skill.latent_dim == 2:
        draw_field(axes[0], skill.latent, title="latent field ż = f(z), d = 2", legend=False)
    else:
        for z in skill.latent.dataset.positions:
            axes[0].plot(z[:, 0], z[:, 1], "k-", lw=1)
        axes[0].set_title(f"encoded demos, z₁ and z₂ of d = {skill.latent_dim}", fontsize=9)
    rollouts = reproduce_demos(skill)
    units = skill.dataset.units
    for ax, (i, j) in zip(axes[1:], pairs):
        for k, (p, r) in enumerate(zip(skill.dataset.positions, rollouts)):
            ax.plot(p[:, i], p[:, j], color="black", lw=1.2, label="demonstrations" if k == 0 else None)
            ax.plot(r[:, i], r[:, j], color="tab:orange", lw=1.2, label="decoded rollouts" if k == 0 else None)
        ax.plot(skill.target[i], skill.target[j], marker="*", color="red", ms=12, ls="none")
        ax.set_xlabel(f"x{i + 1} [{units}]")
        ax.set_ylabel(f"x{j + 1} [{units}]")
        ax.set_title(f"{skill.metadata.get('dataset', 'skill')}: coordinates {i + 1}, {j + 1}", fontsize=9)
    axes[1].legend(fontsize=7, loc="best")
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
