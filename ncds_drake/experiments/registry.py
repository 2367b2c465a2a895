"""The experiments: which tasks each one runs and how its results become a report.

Paper figures are quoted from the extended NCDS paper's tables; the report sets ours
beside them, mean ± std over seeds, and names the command that made it.
"""

from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from ncds_drake.errors import NCDSError
from ncds_drake.experiments.backend import run_tasks
from ncds_drake.experiments.journal import Journal
from ncds_drake.experiments.run import run_task
from ncds_drake.experiments.task import Task, skill_path
from ncds_drake.files import atomic_write

FIVE = ["Angle", "Multi_Models_1", "Line", "Sharpc", "Sine"]
REGS = ["constant", "state-independent", "state-dependent", "eigenvalue"]


@dataclass
class Experiment:
    title: str
    tasks: Callable[[int, bool], list[Task]]
    report: Callable[[list[dict], Path], str]
    runner: Callable[[Task], dict] = run_task
    serial: bool = False      # timings: one task at a time, whatever --workers says


def _ms(values) -> str:
    v = np.asarray([x for x in values if x is not None], dtype=float)
    return "–" if v.size == 0 else f"{v.mean():.3g} ± {v.std():.2g}"


def _group(results, *keys):
    out = {}
    for r in results:
        out.setdefault(tuple(r[k] for k in keys), []).append(r)
    return out


def _table(header, rows) -> str:
    return "\n".join(["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
                     + ["| " + " | ".join(str(c) for c in row) + " |" for row in rows])


def _violin(results, by: str, labels: list[str], title: str, path: Path, command: str) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    data = [np.concatenate([r["time_inside"] for r in results if r[by] == lab]) for lab in labels]
    fig, ax = plt.subplots(figsize=(1.8 * len(labels) + 2, 4))
    ax.violinplot(data, showmedians=True)
    for i, d in enumerate(data, start=1):
        ax.plot(np.full(len(d), i) + np.random.default_rng(i).uniform(-0.08, 0.08, len(d)), d, "k.", ms=2)
    ax.set_xticks(range(1, len(labels) + 1), labels)
    ax.set_ylabel("time steps inside the demonstration region")
    ax.set_title(title, fontsize=10)
    fig.text(0.01, 0.01, command, fontsize=6, color="grey")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


# regularisation: paper Table contraction_reg_metric and Fig. regularization_comparison_violin.
PAPER_REG = {"constant": (-0.010, 1.393), "state-independent": (-0.012, 2.489),
             "state-dependent": (-1e-4, 0.796), "eigenvalue": (-1e-4, 0.801)}


def _reg_tasks(seeds, quick):
    return [Task("lasa:Angle", reg, {"regulariser": reg}, s, quick) for reg in REGS for s in range(seeds)]


def _reg_report(results, out: Path, command: str) -> str:
    rows = []
    for reg in REGS:
        rs = [r for r in results if r["variant"] == reg]
        rate, spread = PAPER_REG[reg]
        rows.append([reg, _ms(r["designed_rate_max"] for r in rs), rate, _ms(r["designed_spread_max"] for r in rs),
                     spread, _ms(np.mean(r["time_inside"]) for r in rs), _ms(r["paper_dtwd"] for r in rs),
                     _ms(r["realized_rate_max"] for r in rs), _ms(r["realized_violation_fraction"] for r in rs)])
    _violin(results, "variant", REGS, "LASA Angle: time inside the demo region per integral curve",
            out / "time_inside_violin.png", command)
    return _table(["regulariser", "rate (Ĵ, max)", "paper", "spread (Ĵ, max)", "paper", "time inside (mean)",
                   "paper 'DTWD' [mm]", "realized λmax (∂f/∂x)", "realized violating fraction"], rows) + (
        "\n\nRate and spread are of the designed Ĵ on a grid over the demo box grown by 50% (1/s, the same in model and "
        "dataset units), as in the paper's table; the last two columns audit the field the code computes. The paper reports "
        "time inside only relative to constant (+276%, +100%, +13%). Figure: time_inside_violin.png.")


# lasa-contraction: paper Table contraction_comparison (time steps outside, 100 curves × 1000 points).
PAPER_OUTSIDE = {"constant": [516, 436, 445, 490, 439], "state-independent": [135, 105, 255, 209, 176]}


def _lc_tasks(seeds, quick):
    return [Task(f"lasa:{shape}", reg, {"regulariser": reg}, s, quick)
            for reg in PAPER_OUTSIDE for shape in FIVE for s in range(seeds)]


def _lc_report(results, out: Path, command: str) -> str:
    rows = []
    for reg, paper in PAPER_OUTSIDE.items():
        cells = []
        for shape, p in zip(FIVE, paper):
            rs = [r for r in results if r["variant"] == reg and r["data"] == f"lasa:{shape}"]
            cells.append(f"{_ms(r['time_outside_mean'] for r in rs)} ({p})")
        rows.append([reg, *cells])
    accuracy = [[reg, *[_ms(r["paper_dtwd"] for r in results if r["variant"] == reg and r["data"] == f"lasa:{s}")
                        for s in FIVE]] for reg in PAPER_OUTSIDE]
    _violin(results, "variant", list(PAPER_OUTSIDE), "Five LASA shapes: time inside per integral curve",
            out / "time_inside_violin.png", command)
    return (_table(["regulariser", *FIVE], rows)
            + "\n\nAverage time steps outside the data region (lower is better); the paper's figure in brackets.\n\n"
            + _table(["paper 'DTWD' [mm]", *FIVE], accuracy))


# symmetry: paper Table contraction_asy_metric.
PAPER_SYM = {("Angle", "symmetric"): (-0.034, 2.489), ("Angle", "asymmetric"): (-0.006, 0.362),
             ("Sine", "symmetric"): (-0.042, 1.457), ("Sine", "asymmetric"): (-0.003, 0.439)}


def _sym_tasks(seeds, quick):
    return [Task(f"lasa:{shape}", form, {"jacobian": form, "regulariser": "state-independent"}, s, quick)
            for (shape, form) in PAPER_SYM for s in range(seeds)]


def _sym_report(results, out: Path, command: str) -> str:
    rows = []
    for (shape, form), (rate, spread) in PAPER_SYM.items():
        rs = [r for r in results if r["variant"] == form and r["data"] == f"lasa:{shape}"]
        rows.append([f"{shape} ({form})", _ms(r["designed_rate_max"] for r in rs), rate,
                     _ms(r["designed_spread_max"] for r in rs), spread, _ms(np.mean(r["time_inside"]) for r in rs),
                     _ms(r["paper_dtwd"] for r in rs), _ms(r["realized_violation_fraction"] for r in rs)])
    return _table(["shape (Jacobian)", "rate (Ĵ sym, max)", "paper", "spread (Ĵ sym, max)", "paper",
                   "time inside (mean)", "paper 'DTWD' [mm]", "realized violating fraction"], rows)


# accuracy: paper Table comparison_results ("DTWD", rollouts from the demo starts).
PAPER_ACC = {"Euclideanizing flow": (0.72, 3.23, 10.22), "Imitation flow": (0.80, 0.79, 4.69),
             "SEDS": (1.60, 3.08, 4.85), "NCDS (paper)": (1.37, 0.98, 2.28)}
ACC_DATA = {"LASA-2D": [f"lasa:{s}" for s in FIVE], "LASA-4D": ["lasa:Angle,Sine", "lasa:Line,Sharpc"],
            "LASA-8D": ["lasa:Angle,Sine,Line,Sharpc"]}
ACC_MODELS = {"ncds-drake default (metric)": {"model": "metric"},
              "NCDS (state-independent)": {"regulariser": "state-independent"},
              "unconstrained Jacobian": {"jacobian": "unconstrained"},
              "MLP": {"model": "mlp"}, "Neural ODE": {"model": "node"}}


def _acc_tasks(seeds, quick):
    return [Task(data, label, model, s, quick) for label, model in ACC_MODELS.items()
            for sets in ACC_DATA.values() for data in sets for s in range(seeds)]


def _acc_report(results, out: Path, command: str) -> str:
    rows = []
    for label in ACC_MODELS:
        cells = [_ms(r["paper_dtwd"] for r in results if r["variant"] == label and r["data"] in sets)
                 for sets in ACC_DATA.values()]
        viol = _ms(r["realized_violation_fraction"] for r in results if r["variant"] == label)
        rows.append([label, *cells, viol])
    rows += [[f"{name} (paper's figure)", *[f"{v:.2f}" for v in values], ""] for name, values in PAPER_ACC.items()]
    return (_table(["model", *ACC_DATA, "realized violating fraction"], rows)
            + "\n\nPaper 'DTWD' in LASA mm (a Chamfer distance; see README), rollouts from each demonstration's "
              "start for its duration. LASA-4D: Angle+Sine and Line+Sharpc; LASA-8D: Angle+Sine+Line+Sharpc. "
              "The paper does not say which shapes it stacked.")


# ablations: ε values, activations, and the unconstrained / MLP / Neural ODE fields on Angle.
ABLATIONS = {**{f"ε={e:g}": {"epsilon": e} for e in (1e-4, 1e-3, 1e-2, 1e-1, 1.0, 10.0)},
             **{a: {"activation": a} for a in ("tanh", "softplus", "sigmoid")},
             "unconstrained": {"jacobian": "unconstrained"}, "MLP": {"model": "mlp"}, "Neural ODE": {"model": "node"}}


def _abl_tasks(seeds, quick):
    return [Task("lasa:Angle", label, model, s, quick) for label, model in ABLATIONS.items() for s in range(seeds)]


def _abl_report(results, out: Path, command: str) -> str:
    from ncds_drake.plots.fields import plot_fields
    from ncds_drake.skills.plain import Skill

    rows = [[label, _ms(r["paper_dtwd"] for r in results if r["variant"] == label),
             _ms(np.mean(r["time_inside"]) for r in results if r["variant"] == label),
             _ms(r["realized_violation_fraction"] for r in results if r["variant"] == label)]
            for label in ABLATIONS]
    seed0 = {r["variant"]: r for r in results if r["seed"] == 0}
    skills = [Skill.load(skill_path(Task(**{k: seed0[label][k] for k in Task.__dataclass_fields__})))
              for label in ABLATIONS]
    plot_fields(skills, list(ABLATIONS), out / "integral_curves.png", caption=command)
    return (_table(["variant (Angle)", "paper 'DTWD' [mm]", "time inside (mean of 1000)", "realized violating fraction"],
                   rows) + "\n\nFigure: integral_curves.png (the paper's ablation figures: ε values, activations, "
                           "unconstrained / MLP / Neural ODE).")


# certified: NCDS against the certified variants (potential, metric) on the five shapes.
CERTIFIED = {"NCDS (constant)": {"regulariser": "constant"},
             "NCDS (state-independent)": {"regulariser": "state-independent"},
             "potential": {"model": "potential"}, "metric": {"model": "metric"}}


def _cert_tasks(seeds, quick):
    shapes = ["Angle", "Line"] if quick else FIVE  # the metric model's rollouts dominate a quick run
    return [Task(f"lasa:{shape}", label, model, s, quick) for label, model in CERTIFIED.items()
            for shape in shapes for s in range(seeds)]


def _cert_bars(results, out: Path, command: str) -> None:
    """Grouped bars per shape: paper "DTWD" and the audit's largest eigenvalue, per model."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    panels = [("paper_dtwd", "paper 'DTWD' [mm] (log)"), ("audit_max_eigenvalue", "audit: max λ(sym ∂f/∂x) [1/s]")]
    fig, axes = plt.subplots(1, 2, figsize=(12, 4))
    width = 0.8 / len(CERTIFIED)
    for ax, (key, label) in zip(axes, panels):
        for j, model in enumerate(CERTIFIED):
            means = [np.mean([r[key] for r in results if r["variant"] == model and r["data"] == f"lasa:{s}"] or [np.nan])
                     for s in FIVE]
            ax.bar(np.arange(len(FIVE)) + (j - (len(CERTIFIED) - 1) / 2) * width, means, width, label=model)
        ax.set_xticks(range(len(FIVE)), FIVE, fontsize=8)
        ax.set_ylabel(label)
        if key == "paper_dtwd":
            ax.set_yscale("log")
        else:
            ax.axhline(0, color="k", lw=0.8)
    axes[0].legend(fontsize=7)
    fig.suptitle("NCDS vs the certified variants on five LASA shapes: accuracy and realized contraction", fontsize=10)
    fig.text(0.01, 0.01, command, fontsize=6, color="grey")
    fig.tight_layout()
    out.mkdir(parents=True, exist_ok=True)
    fig.savefig(out / "accuracy_and_audit.png", dpi=110)
    plt.close(fig)


def _cert_report(results, out: Path, command: str) -> str:
    def cells(key, label):
        return [_ms(r[key] for r in results if r["variant"] == label and r["data"] == f"lasa:{s}") for s in FIVE]

    sections = [("Paper 'DTWD' [mm] (lower is better)", "paper_dtwd"),
                ("Average time steps outside the data region, of 1000 (lower is better)", "time_outside_mean"),
                ("Audit: largest eigenvalue of sym(∂f/∂x) (in the model's metric), demo box grown by 50%",
                 "audit_max_eigenvalue"),
                ("Audit: fraction of violating points", "realized_violation_fraction"),
                ("Neighbouring curve pairs whose Euclidean distance grows at some step", "pairs_that_separate"),
                ("Training time [s]", "train_seconds")]
    paper = {"paper_dtwd": ["paper's NCDS (one mean over its LASA-2D shapes)", "1.37", "", "", "", ""],
             "time_outside_mean": ["paper's NCDS (state-independent)", *map(str, PAPER_OUTSIDE["state-independent"])]}
    text = []
    for title, key in sections:
        rows = [[label, *cells(key, label)] for label in CERTIFIED]
        if key in paper:
            rows.append(paper[key])
        text.append(f"### {title}\n\n" + _table(["model", *FIVE], rows))
    _cert_bars(results, out, command)
    return ("\n\n".join(text) + "\n\nFigure: accuracy_and_audit.png. `potential` contracts in the identity metric "
            "(∂f/∂x = −∇²φ ≼ −μI); `metric` "
            "contracts in M(x) = J_ψᵀJ_ψ, so its audit row is the generalized Jacobian in that metric and its "
            "Euclidean neighbour distances may grow for a while. Audit: 40×40 grid plus 1000 random points; "
            "a clean row is no violation at those points, the certified rows also hold by construction.")


# latent-accuracy: paper Table comparison_results, columns LASA-4D, LASA-8D and 7 DoF robot.
LATENT_DATA = {"LASA-4D": ["lasa:Angle,Sine", "lasa:Line,Sharpc"], "LASA-8D": ["lasa8d"], "robot (panda-v)": ["panda-v"]}
LATENT_MODELS = {"latent NCDS (d = 2)": (2, {}), "latent metric model (d = 2)": (2, {"model": "metric"}),
                 "NCDS in the ambient space": (0, {})}
PAPER_LATENT = {"NCDS (paper)": ("0.98", "2.28", "1.18"), "Imitation flow (paper)": ("0.79", "4.69", "2.63"),
                "Euclideanizing flow (paper)": ("3.23", "10.22", "5.11"), "SEDS (paper)": ("3.08", "4.85", "2.69")}


def _latent_tasks(seeds, quick):
    # Ambient NCDS on LASA-4D/8D: see the accuracy experiment. A quick run takes one set per
    # column and leaves out the metric model (its eager field makes rollouts slow).
    models = {k: v for k, v in LATENT_MODELS.items() if not (quick and v[1])}
    return [Task(data, label, model, s, quick, latent_dim=d) for label, (d, model) in models.items()
            for sets in LATENT_DATA.values() for data in (sets[:1] if quick else sets) for s in range(seeds)
            if d or data == "panda-v"]


def _latent_report(results, out: Path, command: str) -> str:
    def cell(label, sets, key):
        return _ms(r[key] for r in results if r["variant"] == label and r["data"] in sets)

    rows = [[label, *[cell(label, sets, "paper_dtwd") for sets in LATENT_DATA.values()]] for label in LATENT_MODELS]
    rows += [[name, *values] for name, values in PAPER_LATENT.items()]
    fit = [[f"{label}: {col}", cell(label, sets, "reconstruction_mean"), cell(label, sets, "reconstruction_max"),
            cell(label, sets, "final_distance_to_target"), cell(label, sets, "latent_violation_fraction"),
            cell(label, sets, "vae_seconds"), cell(label, sets, "train_seconds")]
           for label, (d, _model) in LATENT_MODELS.items() if d for col, sets in LATENT_DATA.items()]
    return (_table(["model", *LATENT_DATA], rows)
            + "\n\nPaper 'DTWD' (a Chamfer distance; see README) of rollouts from each demonstration's start, in the "
              "dataset's units: LASA mm, panda-v rad (joint space; the paper does not state its robot units). "
              "Ambient NCDS on LASA-4D/8D is in docs/results/accuracy.\n\n"
            + _table(["latent model: data", "demo reconstruction, mean", "max",
                      "largest distance to the target at the demo's end time", "latent audit: violating fraction",
                      "VAE training [s]", "total training [s]"], fit)
            + "\n\nReconstruction: ‖μ(m(x)) − x‖ over the demonstration samples; distances in the dataset's units. "
              "The rollouts last as long as each demonstration, so a distance at the end "
              "time may only mean a slow arrival. The metric model contracts by construction (in the metric of its "
              "learned chart), so it has no equilibrium but the target's; NCDS's realized latent field violates "
              "contraction (violating fraction), and on the Panda V its rollouts stop 0.47–0.54 rad short.")


# latent-timing: paper Table time_comp.
def _timing_tasks(seeds, quick):
    from ncds_drake.experiments.timing import CASES
    return [Task(spec, "timing", {}, 0, quick, latent_dim=d) for d, spec in CASES]


def timing_table(results) -> str:
    from ncds_drake.experiments.timing import PAPER_MS, TARGET_MS
    rows = []
    for r in results:
        key = (r["latent_dim"], r["dim"])
        best = min(r["eager_ms"], r.get("compiled_ms", r["eager_ms"]))
        target = TARGET_MS.get(key)
        verdict = "" if target is None else ("met" if best <= target else f"missed ({best / target:.1f}×)")
        rows.append([r["data"], r["dim"], f"VAE, d = {r['latent_dim']}" if r["latent_dim"] else "none",
                     f"{r['eager_ms']:.2f}", f"{r['compiled_ms']:.2f}" if "compiled_ms" in r else "",
                     f"{r['compile_seconds']:.0f}" if "compile_seconds" in r else "", PAPER_MS.get(key, ""),
                     f"≤ {target}" if target else "", verdict])
    return (_table(["data", "D", "latent space", "eager [ms]", "compiled [ms]", "compile [s]", "paper [ms]",
                    "target [ms]", ""], rows)
            + "\n\nOne query: a single state in, its velocity out (`skill.velocity(x)`), median of 300 calls, one "
              "torch thread. For a latent skill it includes the encoding Φ⁻¹(x), the latent NCDS field "
              "(Gauss–Legendre, 16 nodes) and the decoder's forward-mode JVP. The paper's figures are per "
              "integration step on its own CPU and GPU.")


def _timing_report(results, out: Path, command: str) -> str:
    return timing_table(results)


def _time(task):
    from ncds_drake.experiments.timing import time_task
    return time_task(task)


EXPERIMENTS = {
    "regularisation": Experiment("Regularisers of ε on LASA Angle", _reg_tasks, _reg_report),
    "lasa-contraction": Experiment("Time outside the data region: constant vs state-independent ε",
                                   _lc_tasks, _lc_report),
    "symmetry": Experiment("Symmetric vs asymmetric Jacobian", _sym_tasks, _sym_report),
    "accuracy": Experiment("Accuracy on LASA-2D/4D/8D: NCDS and the ablation models", _acc_tasks, _acc_report),
    "ablations": Experiment("Ablations on LASA Angle: ε, activation, model", _abl_tasks, _abl_report),
    "certified": Experiment("NCDS against the certified variants (potential, metric)", _cert_tasks, _cert_report),
    "latent-accuracy": Experiment("Latent NCDS: accuracy on LASA-4D/8D and the Panda V (joint space)",
                                  _latent_tasks, _latent_report),
    "latent-timing": Experiment("Latent NCDS: time of one velocity query", _timing_tasks, _timing_report,
                                runner=_time, serial=True),
}


def run_experiment(name: str, out, seeds: int = 1, backend: str = "local", workers: int = 1,
                   quick: bool = False, address: str | None = None, command: str = "", log=print) -> Path:
    """Run an experiment's sweep and write results.json, README.md (the table) and figures to ``out``.

    results.json is the sweep's journal (``journal.py``): each task's result is added as it
    finishes, and tasks whose results it already holds (an interrupted run's) are not run
    again; the report is made from the journal, so it is the same either way."""
    if name not in EXPERIMENTS:
        raise NCDSError(f"unknown experiment {name!r}; expected one of {sorted(EXPERIMENTS)}")
    if seeds < 1:
        raise NCDSError(f"seeds must be >= 1, got {seeds}")
    exp = EXPERIMENTS[name]
    out = Path(out)
    tasks = exp.tasks(seeds, quick)
    for t in tasks:
        t.save_to = str(out / "skills") if name == "ablations" else ""
    journal = Journal(out / "results.json", tasks)
    todo = journal.pending()
    if len(todo) < len(tasks):
        log(f"{name}: {len(tasks) - len(todo)} of {len(tasks)} tasks are done in {journal.path}; "
            f"running the other {len(todo)}")
    run_tasks(exp.runner, [tasks[i] for i in todo], backend, 1 if exp.serial else workers, address,
              done=lambda j, result: journal.add(todo[j], result))
    results = journal.results()
    command = command or f"ncds-drake experiment {name}"
    table = exp.report(results, out, command)
    journal.write(complete=True)
    text = (f"# {exp.title}\n\nMade by `{command}`{' (quick smoke run: tiny networks, few epochs)' if quick else ''}; "
            f"{seeds} seed(s) per cell, mean ± std.\n\n{table}\n")
    atomic_write(out / "README.md", lambda f: f.write(text))
    return out / "README.md"
