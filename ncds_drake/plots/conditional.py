"""Figures of conditional skills: the paper's Fig. conditional_toy_example and the target
generalisation map (how far from the asked target a rollout ends, for targets between and
beyond the trained ones)."""

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from ncds_drake.plots.fields import draw_field
from ncds_drake.plots.figure import save_figure  # noqa: E402


def plot_conditional_toy_example(shape_skill, target_skill, targets, path) -> Path:
    """Four panels from two networks: (a, b) shape conditioning at ϖ = 0 (Angle) and 1 (Line);
    (c, d) target conditioning at the two ``targets`` [x*, y*] (LASA mm)."""
    fig, axes = plt.subplots(1, 4, figsize=(17, 4.3))
    panels = [(shape_skill.bind(shape_skill.condition_of(k)), f"({'ab'[k]}) shape ϖ = {k:g}: "
               f"{shape_skill.task_names[k]}") for k in range(2)]
    panels += [(target_skill.bind(np.asarray(t, float)), f"({'cd'[i]}) target ϖ = ({t[0]:g}, {t[1]:g}) mm")
               for i, t in enumerate(targets)]
    for ax, (skill, title) in zip(axes, panels):
        draw_field(ax, skill, n=40, title=title, legend=False)
    fig.text(0.01, 0.01, "one shape-conditioned and one target-conditioned NCDS; black: the demonstrations "
             "(translated to the asked target in c, d), orange: rollouts from their starts, green: from the corners",
             fontsize=8, color="grey")
    return save_figure(fig, path)


def plot_target_generalisation(rows: list[dict], trained, path) -> Path:
    """End error of rollouts for each asked target (colour, log scale), trained targets marked."""
    fig, ax = plt.subplots(figsize=(6.2, 5.2))
    t = np.array([r["target"] for r in rows])
    err = np.array([max(r["end_error_mm"], 1e-3) for r in rows])
    sc = ax.scatter(t[:, 0], t[:, 1], c=np.log10(err), cmap="viridis", s=60, edgecolors="k", linewidths=0.4)
    cb = fig.colorbar(sc, ax=ax)
    cb.set_label("log₁₀ end error [mm]")
    trained = np.asarray(trained)
    ax.plot(trained[:, 0], trained[:, 1], "r+", ms=12, mew=2, label="trained targets")
    lo, hi = trained.min(axis=0), trained.max(axis=0)
    ax.add_patch(plt.Rectangle(lo, *(hi - lo), fill=False, ls="--", color="red", lw=1, label="trained range"))
    ax.set_xlabel("x* [mm]")
    ax.set_ylabel("y* [mm]")
    ax.set_aspect("equal")
    ax.legend(loc="upper left", fontsize=8)
    ax.set_title("target conditioning: where rollouts end vs the asked target", fontsize=10)
    return save_figure(fig, path)
