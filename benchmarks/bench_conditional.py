"""Conditional NCDS: generalisation, a condition changed mid-run, image labels, vision_grasp.

Uses the bundled skills (models/skills/lasa_target, lasa_shape, vision_grasp, vision_drop).
Writes docs/benchmarks/conditional.md and docs/results/conditional/ (figures, results.json).

1. Target conditioning: rollouts for trained targets, unseen targets inside the trained
   range (target: end within 2 mm) and beyond it; the realized ∂f/∂x along them.
2. The condition changed mid-run: target A → B, Angle → Line, and in Drake an image of one
   position swapped for another mid-grasp (live conditioning).
3. Held-out image labels: the bundled 30 held-out snapshots and 300 fresh renders
   (another seed; target ≥ 98 %).
4. vision_grasp: 10 randomised runs per position (object pose, colour, light, start).
5. The image loop: render + encode + field per period, and the scenario's real-time factor
   with the camera rendered and encoded once a frame (30 Hz) and the field at 100 Hz
   (target: the loop ≥ 30 Hz).
"""

import json
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import table, write_report  # noqa: E402

from ncds_drake.data.conditional import TARGET_GRID  # noqa: E402
from ncds_drake.data.vision import load_vision_set  # noqa: E402
from ncds_drake.evaluation.metrics import paper_dtwd  # noqa: E402
from ncds_drake.plots.conditional import plot_conditional_toy_example, plot_target_generalisation  # noqa: E402
from ncds_drake.skills.plain import Skill  # noqa: E402
from ncds_drake.systems import load_scenario, simulate  # noqa: E402
from ncds_drake.systems.stations.panda import models_dir  # noqa: E402

OUT = Path(__file__).resolve().parent.parent / "docs" / "results" / "conditional"
SKILLS = models_dir() / "skills"
HORIZON = 3000          # rollout steps (LASA dt ≈ 3 ms: about 9 s, twice a demonstration)


def max_rate(skill, x, condition) -> float:
    """The largest eigenvalue of sym ∂f/∂x at the points x (realized field)."""
    J = skill.jacobian(x, condition=condition)
    return float(np.linalg.eigvalsh(0.5 * (J + J.transpose(0, 2, 1))).max())


def target_generalisation(sk) -> tuple[list, dict]:
    base = sk.tasks[TARGET_GRID.index((0.0, 0.0))]
    x0 = np.stack([p[0] for p in base.positions])
    rng = np.random.default_rng(0)
    cases = [("trained", t) for t in TARGET_GRID]
    cases += [("between", tuple(t)) for t in rng.uniform(-10, 10, (20, 2)).round(2)]
    for radius in (15.0, 20.0, 30.0, 40.0):
        for a in np.linspace(0, 2 * np.pi, 8, endpoint=False):
            cases.append((f"beyond r={radius:g}", (round(radius * np.cos(a), 2), round(radius * np.sin(a), 2))))
    targets = np.array([t for _, t in cases], dtype=float)
    n = len(x0)
    starts = (x0[None] + targets[:, None]).reshape(-1, 2)           # every target's 7 starts in one batch
    all_paths = sk.rollout(starts, HORIZON, condition=np.repeat(targets, n, axis=0)).reshape(len(cases), n, HORIZON + 1, 2)
    rows = []
    for (kind, _), t, paths in zip(cases, targets, all_paths):
        err = np.linalg.norm(paths[:, -1] - t, axis=1)
        demo = [p + t for p in base.positions]
        rows.append({"kind": kind, "target": t.tolist(), "end_error_mm": float(err.max()),
                     "paper_dtwd_mm": float(np.mean([paper_dtwd(p[::4], d[::4]) for p, d in zip(paths, demo)])),
                     "rate_max": max_rate(sk, paths[0, ::150], t)})
    summary = {}
    for kind in dict.fromkeys(r["kind"] for r in rows):
        rs = [r for r in rows if r["kind"] == kind]
        summary[kind] = {"targets": len(rs), "end_error_max_mm": max(r["end_error_mm"] for r in rs),
                         "end_error_median_mm": float(np.median([r["end_error_mm"] for r in rs])),
                         "within_2mm": sum(r["end_error_mm"] <= 2.0 for r in rs),
                         "paper_dtwd_mean_mm": float(np.mean([r["paper_dtwd_mm"] for r in rs])),
                         "rate_max": max(r["rate_max"] for r in rs)}
    return rows, summary


def contraction_per_task(skills: dict, points: int = 400) -> list:
    """Designed Ĵ and realized sym ∂f/∂x (largest eigenvalues) at random states in each
    task's demo box (grown by half), every bundled conditional skill."""
    from ncds_drake.evaluation.metrics import enlarge
    rows = []
    rng = np.random.default_rng(1)
    vision = load_vision_set()
    for name, sk in skills.items():
        for k, task in enumerate(sk.tasks):
            lo, hi = enlarge(*task.bounds(), 0.5)
            x = rng.uniform(lo, hi, (points, sk.dim))
            cond = (vision.images[np.flatnonzero(vision.labels == k)[0]] if sk.condition_config.kind == "image"
                    else sk.condition_of(k))
            Jh = sk.jacobian_hat(x, condition=cond)
            J = sk.jacobian(x, condition=cond)
            realized = np.linalg.eigvalsh(0.5 * (J + J.transpose(0, 2, 1))).max(axis=1)
            rows.append({"skill": name, "task": sk.task_names[k],
                         "designed_max": float(np.linalg.eigvalsh(0.5 * (Jh + Jh.transpose(0, 2, 1))).max()),
                         "realized_max": float(realized.max()), "realized_share_nonneg": float((realized >= 0).mean())})
    return rows


def switched_rollout(sk, x0, first, second, steps_first: int, steps_second: int) -> np.ndarray:
    """Rollout at ``first`` for ``steps_first`` steps, then at ``second``: (B, T, D)."""
    a = sk.rollout(x0, steps_first, condition=first)
    b = sk.rollout(a[:, -1], steps_second, condition=second)
    return np.concatenate([a, b[:, 1:]], axis=1)


def condition_switch(target_sk, shape_sk) -> list:
    rows = []
    base = target_sk.tasks[TARGET_GRID.index((-10.0, -10.0))]
    x0 = np.stack([p[0] for p in base.positions])
    A, B = np.array([-10.0, -10.0]), np.array([10.0, 10.0])
    steps = {"early (10%)": 100, "mid (40%)": 400, "late (80%)": 800}
    dt = base.dt
    for when, n in steps.items():
        path = switched_rollout(target_sk, x0, A, B, n, HORIZON)
        err = np.linalg.norm(path[:, -1] - B, axis=1)
        d = np.linalg.norm(path[:, n:] - B, axis=2)
        settle = [(np.flatnonzero(di > 2.0)[-1] + 1) * dt if (di > 2.0).any() else 0.0 for di in d]
        overshoot = float((d.max(axis=1) - d[:, 0]).max())
        rows.append({"case": f"target (−10,−10) → (10,10), {when}", "final_error_mm": float(err.max()),
                     "settle_s": float(max(settle)), "distance_growth_mm": overshoot})
    for k_from, k_to in ((0, 1), (1, 0)):
        task = shape_sk.tasks[k_from]
        x0 = np.stack([p[0] for p in task.positions])
        n = int(0.4 * min(len(p) for p in task.positions))
        path = switched_rollout(shape_sk, x0, shape_sk.condition_of(k_from), shape_sk.condition_of(k_to), n, HORIZON)
        err = np.linalg.norm(path[:, -1] - shape_sk.tasks[k_to].target, axis=1)
        rows.append({"case": f"shape {shape_sk.task_names[k_from]} → {shape_sk.task_names[k_to]} at 40%",
                     "final_error_mm": float(err.max()), "settle_s": None, "distance_growth_mm": None})
    return rows


def shape_reproduction(sk) -> list:
    rows = []
    for k, task in enumerate(sk.tasks):
        x0 = np.stack([p[0] for p in task.positions])
        paths = sk.rollout(x0, HORIZON, condition=sk.condition_of(k))
        own = np.mean([paper_dtwd(p, d) for p, d in zip(paths, task.positions)])
        other = np.mean([paper_dtwd(p, d) for p, d in zip(paths, sk.tasks[1 - k].positions)])
        rows.append({"condition": float(sk.condition_of(k)[0]), "shape": sk.task_names[k], "own_dtwd_mm": float(own),
                     "other_dtwd_mm": float(other),
                     "end_error_mm": float(np.linalg.norm(paths[:, -1] - task.target, axis=1).max())})
    return rows


def image_labels(grasp) -> dict:
    from ncds_drake.systems.stations.vision_scene import render_snapshot, sample_variation
    vision = load_vision_set()
    held = np.array(grasp.metadata["heldout_indices"])
    pred = grasp.classify(vision.images[held]).argmax(1)
    out = {"bundled_heldout": int(len(held)), "bundled_heldout_accuracy": float((pred == vision.labels[held]).mean())}
    rng = np.random.default_rng(2024)
    d = np.load(models_dir() / "demos" / "vision_grasp.npz")
    firsts = np.concatenate([[0], np.cumsum(d["grasp_lengths"])[:-1]])[d["grasp_labels"] == 0]
    postures = [np.r_[d["grasp_q"][i], d["home_q"][7:]] for i in firsts]
    images, labels = [], []
    for k in range(3):
        for _ in range(100):
            images.append(render_snapshot(sample_variation(rng, k), postures[rng.integers(len(postures))]))
            labels.append(k)
    p = grasp.classify(np.stack(images))
    labels = np.array(labels)
    out.update(fresh=int(len(labels)), fresh_accuracy=float((p.argmax(1) == labels).mean()),
               fresh_true_probability_min=float(p[np.arange(len(p)), labels].min()),
               fresh_confusion=[[int(((labels == i) & (p.argmax(1) == j)).sum()) for j in range(3)] for i in range(3)])
    return out


def vision_scenario(duration: float, **options):
    """The bundled vision_grasp scenario with its vision options replaced (no drop skill unless given)."""
    import dataclasses
    sc = load_scenario("vision_grasp")
    return dataclasses.replace(sc, duration=duration, vision=dataclasses.replace(sc.vision, drop_skill="", **options))


def vision_runs(grasp, drop, runs: int, hold: str, duration: float) -> list:
    rows = []
    for pos in range(3):
        for seed in range(runs):
            r = simulate(vision_scenario(duration, position=pos, seed=1000 * pos + seed, hold=hold), grasp, drop=drop)
            rows.append({k: r.get(k) for k in ("position", "reached_right_object", "went_to", "grasp_error_mm",
                                                "predicted_at_start", "probability_true_min", "grasp_seconds",
                                                "drop_final_error_mm", "real_time_factor")})
            print(pos, seed, hold, rows[-1], flush=True)
    return rows


def swap_runs(grasp, runs: int) -> list:
    """The object 'moved' mid-grasp (the image swapped for one of another position)."""
    rows = []
    for hold in ("live", "first"):
        for t_swap in (0.5, 1.5, 2.5):
            for seed in range(runs):
                a, b = seed % 3, (seed + 1 + seed // 3) % 3
                r = simulate(vision_scenario(8.0, position=a, seed=50 + seed, hold=hold, swap_time=t_swap,
                                             swap_position=b), grasp)
                rows.append({"hold": hold, "swap_s": t_swap, "from": a, "to": b, "went_to": r["went_to"],
                             "reached_new": r["reached_right_object"], "grasp_error_mm": r["grasp_error_mm"]})
                print("swap", rows[-1], flush=True)
    return rows


def loop_timing(grasp, repeats: int = 200) -> dict:
    """Per period: render the 64×64 image (plant moved), encode it, evaluate the field."""
    from pydrake.multibody.parsing import Parser
    from pydrake.multibody.plant import AddMultibodyPlantSceneGraph
    from pydrake.systems.framework import DiagramBuilder

    from ncds_drake.systems.conditional_system import rgb_of
    from ncds_drake.systems.stations.panda import HOME_Q, add_panda, add_table
    from ncds_drake.systems.stations.vision_scene import SceneVariation, add_camera, add_soft_object
    builder = DiagramBuilder()
    plant, sg = AddMultibodyPlantSceneGraph(builder, 1e-3)
    add_panda(plant, Parser(plant))
    add_table(plant, Parser(plant))
    add_soft_object(plant, SceneVariation.nominal(1))
    plant.Finalize()
    cam = add_camera(builder, sg, SceneVariation.nominal(1))
    diagram = builder.Build()
    ctx = diagram.CreateDefaultContext()
    pctx, cctx = plant.GetMyMutableContextFromRoot(ctx), cam.GetMyContextFromRoot(ctx)
    x = grasp.tasks[1].positions[0][0]
    t_render, t_encode, t_field = [], [], []
    for i in range(repeats):
        q = np.array(HOME_Q)
        q[0] += 1e-3 * i
        plant.SetPositions(pctx, q)
        t0 = time.perf_counter()
        image = rgb_of(cam.color_image_output_port().Eval(cctx))
        t1 = time.perf_counter()
        encoded, x_star = grasp.encode_condition(image)
        t2 = time.perf_counter()
        grasp.velocity_at(x, encoded, x_star)
        t3 = time.perf_counter()
        t_render.append(t1 - t0)
        t_encode.append(t2 - t1)
        t_field.append(t3 - t2)
    med = lambda v: 1e3 * float(np.median(v[10:]))  # noqa: E731
    total = med(np.add(np.add(t_render, t_encode), t_field))
    return {"render_ms": med(t_render), "encode_ms": med(t_encode), "field_ms": med(t_field), "total_ms": total,
            "loop_hz": 1e3 / total}


def main() -> int:
    torch.set_num_threads(1)
    OUT.mkdir(parents=True, exist_ok=True)
    quick = "--quick" in sys.argv
    runs = 2 if quick else 10
    target_sk, shape_sk = Skill.load(SKILLS / "lasa_target.skill"), Skill.load(SKILLS / "lasa_shape.skill")
    grasp, drop = Skill.load(SKILLS / "vision_grasp.skill"), Skill.load(SKILLS / "vision_drop.skill")
    started = time.perf_counter()

    print(plot_conditional_toy_example(shape_sk, target_sk, [(-10.0, 10.0), (10.0, -10.0)],
                                       OUT / "conditional_toy_example.png"))
    gen_rows, gen = target_generalisation(target_sk)
    print(plot_target_generalisation(gen_rows, TARGET_GRID, OUT / "target_generalisation.png"))
    switch = condition_switch(target_sk, shape_sk)
    shapes = shape_reproduction(shape_sk)
    labels = image_labels(grasp)
    timing = loop_timing(grasp)
    first = vision_runs(grasp, drop, runs, "first", 12.0)
    live = vision_runs(grasp, None, runs, "live", 6.0)
    swaps = swap_runs(grasp, 3 if quick else 6)
    contraction = contraction_per_task({"lasa_target": target_sk, "lasa_shape": shape_sk, "vision_grasp": grasp,
                                        "vision_drop": drop})
    results = {"contraction": contraction, "swaps": swaps, "generalisation": gen, "generalisation_rows": gen_rows,
               "switch": switch, "shapes": shapes,
               "labels": labels, "timing": timing, "vision_first": first, "vision_live": live,
               "seconds": time.perf_counter() - started}
    (OUT / "results.json").write_text(json.dumps(results, indent=1))

    body = ["Bundled skills: `models/skills/lasa_target.skill` (Angle translated to a 3×3 grid of targets "
            "−10…10 mm, ϖ = [x*, y*], pinned anchor), `lasa_shape.skill` (Angle ϖ = 0, Line ϖ = 1), "
            "`vision_grasp.skill` / `vision_drop.skill` (6-D pose, image condition, small-cnn backbone frozen, "
            "1000-node head, target anchor, ε = 1, demos without their slow first samples). "
            f"Rollouts: RK4, {HORIZON} steps of the demos' dt (≈ 9 s, twice a demonstration). "
            f"Figures: `docs/results/conditional/`.",
            "\n## 1. Target conditioning: between and beyond the trained targets\n",
            table(["targets", "n", "end error max [mm]", "median [mm]", "within 2 mm", "paper 'DTWD' to the "
                   "translated demos [mm]", "max λ(sym ∂f/∂x) along the rollouts"],
                  [[k, v["targets"], f"{v['end_error_max_mm']:.3f}", f"{v['end_error_median_mm']:.3f}",
                    f"{v['within_2mm']}/{v['targets']}", f"{v['paper_dtwd_mean_mm']:.2f}", f"{v['rate_max']:+.2f}"]
                   for k, v in gen.items()]),
            "\n## 2. Shape conditioning: both shapes from one network\n",
            table(["ϖ", "shape", "paper 'DTWD' to own demos [mm]", "to the other shape's [mm]", "end error [mm]"],
                  [[f"{r['condition']:g}", r["shape"], f"{r['own_dtwd_mm']:.2f}", f"{r['other_dtwd_mm']:.2f}",
                    f"{r['end_error_mm']:.3f}"] for r in shapes]),
            "\n## 3. The condition changed mid-run\n",
            table(["case", "final error [mm]", "settles within 2 mm after [s]", "distance to the new target grows by [mm]"],
                  [[r["case"], f"{r['final_error_mm']:.3f}", "—" if r["settle_s"] is None else f"{r['settle_s']:.2f}",
                    "—" if r["distance_growth_mm"] is None else f"{r['distance_growth_mm']:.2f}"] for r in switch]),
            "\n## 4. Image task labels (held out)\n",
            table(["set", "images", "accuracy", "target"],
                  [["bundled held-out snapshots", labels["bundled_heldout"],
                    f"{100 * labels['bundled_heldout_accuracy']:.1f}%", "≥ 98%"],
                   ["fresh renders (seed 2024, start postures)", labels["fresh"],
                    f"{100 * labels['fresh_accuracy']:.1f}%", "≥ 98%"]]),
            f"\nFresh renders: smallest probability of the true task {labels['fresh_true_probability_min']:.3f}; "
            f"confusion (rows true, columns predicted) {labels['fresh_confusion']}.",
            "\n## 5. vision_grasp: randomised runs\n"]
    vis_rows = []
    for name, rows in (("first image (default), grasp then drop, 12 s", first), ("live, every frame, grasp, 6 s", live)):
        for pos in range(3):
            rs = [r for r in rows if r["position"] == pos]
            ok = sum(bool(r["reached_right_object"]) for r in rs)
            drops = [r["drop_final_error_mm"] for r in rs if r.get("drop_final_error_mm") is not None]
            vis_rows.append([name, pos, f"{ok}/{len(rs)}",
                             f"{max(r['grasp_error_mm'] for r in rs):.1f}",
                             f"{min(r['probability_true_min'] for r in rs):.3f}",
                             f"{max(drops):.1f}" if drops else "—",
                             f"{np.mean([r['real_time_factor'] for r in rs]):.2f}"])
    body.append(table(["conditioning", "position", "reached the right object", "worst grasp error [mm]",
                       "lowest p(true task) during the run", "drop: worst final error [mm]", "real-time factor"],
                      vis_rows))
    body.append("\n## 5b. The object moved mid-grasp (the image swapped for one of another position)\n")
    swap_rows = []
    for hold in ("live", "first"):
        for t_swap in (0.5, 1.5, 2.5):
            rs = [r for r in swaps if r["hold"] == hold and r["swap_s"] == t_swap]
            swap_rows.append([hold, f"{t_swap:g}", f"{sum(r['reached_new'] for r in rs)}/{len(rs)}",
                              f"{sum(r['went_to'] == r['from'] for r in rs)}/{len(rs)}",
                              f"{max(r['grasp_error_mm'] for r in rs):.1f}"])
    body.append(table(["conditioning", "swap at [s]", "reached the moved object", "went to the old place",
                       "worst error to the moved object [mm]"], swap_rows))
    body.append("\n## 6. The image loop (render + encode + field)\n")
    body.append(table(["render 64×64 [ms]", "encode [ms]", "field [ms]", "total [ms]", "loop rate [Hz]", "target"],
                      [[f"{timing['render_ms']:.2f}", f"{timing['encode_ms']:.2f}", f"{timing['field_ms']:.2f}",
                        f"{timing['total_ms']:.2f}", f"{timing['loop_hz']:.0f}", "≥ 30 Hz"]]))
    body.append("\nIn Drake, `vision_grasp` with live conditioning renders and encodes once a camera frame "
                "(`vision.camera_rate`, 30 Hz) and evaluates the field at the scenario's `field_rate` (100 Hz); "
                "its real-time factor is in table 5 (≥ 1 means the loop keeps those rates in real time).\n"
                "\n## 7. Contraction of the realized fields, per task\n\n"
                + table(["skill", "task", "designed Ĵ: max eigenvalue (model units)", "realized sym ∂f/∂x: max eigenvalue",
                         "share of points not contracting"],
                        [[r["skill"], r["task"], f"{r['designed_max']:+.3g}", f"{r['realized_max']:+.3g}",
                          f"{100 * r['realized_share_nonneg']:.1f}%"] for r in contraction])
                + "\n\n400 random states per task in its demos' box grown by half; the designed bound is "
                  "−ε by construction, the realized field is what the rollouts follow.\n"
                f"\nTotal benchmark time {results['seconds'] / 60:.1f} min.")
    write_report("conditional", "Conditional NCDS: generalisation, condition changes, vision grasp", "\n".join(body))
    return 0


if __name__ == "__main__":
    sys.exit(main())
