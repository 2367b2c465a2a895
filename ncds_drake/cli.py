"""The ``ncds-drake`` command line: train, evaluate, certify, plot, simulate, datasets.

User errors (bad input, unknown names, unreadable files) print one line and exit 1;
unknown options exit 2. Files are only written once their content is complete.
"""

import argparse
import json
import os
import signal
import sys
import threading
from pathlib import Path

from ncds_drake.errors import NCDSError
from ncds_drake.files import atomic_write, check_output_file, check_output_folder


class _Parser(argparse.ArgumentParser):
    def error(self, message):
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def _hidden(text: str) -> tuple[int, ...]:
    try:
        widths = tuple(int(h) for h in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated layer widths like 256,256, got {text!r}")
    if not widths or min(widths) < 1:
        raise argparse.ArgumentTypeError(f"layer widths must be positive, got {text!r}")
    return widths


def _default(cls, name: str):
    """The dataclass default, so the CLI and the Python API cannot drift apart."""
    return cls.__dataclass_fields__[name].default


def write_json(data: dict, path) -> None:
    """Write JSON atomically (a failure leaves no partial file)."""
    atomic_write(path, lambda f: json.dump(data, f, indent=2))


# `train`'s options for --data file:PATH (the keywords of data.load_demonstrations).
FILE_OPTIONS = ("columns", "obs", "quaternion_columns", "quaternion_order", "rotation_columns", "rate", "smooth",
                "still_speed", "end_speed", "align_tolerance", "units")


def cmd_train(a) -> int:
    from ncds_drake.data import load_dataset
    from ncds_drake.data.specs import BUNDLED_DROP_FIRST
    from ncds_drake.fields.config import FieldConfig, default_config
    from ncds_drake.training.loop import TrainConfig
    from ncds_drake.training.plain import train_skill

    check_output_file(a.out, "my.skill")
    file_options = {k: getattr(a, k) for k in FILE_OPTIONS if getattr(a, k) is not None}
    if file_options and not a.data.startswith("file:"):
        flags = ", ".join("--" + k.replace("_", "-") for k in file_options)
        raise NCDSError(f"{flags}: for --data file:PATH only, not for the bundled dataset {a.data!r}")
    dataset = load_dataset(a.data, drop_first=a.drop_first, **file_options)
    if a.latent_dim and not 1 <= a.latent_dim < dataset.dim:
        raise NCDSError(f"--latent-dim must satisfy 1 <= d < D = {dataset.dim} for {a.data}, got {a.latent_dim}")
    options = dict(hidden=a.hidden, activation=a.activation, regulariser=a.reg, beta=a.beta,
                   spread_cap=a.spread_cap, epsilon_floor=a.epsilon_floor, jacobian=a.jacobian, model=a.model,
                   anchor=a.anchor, integrator=a.integrator, nodes=a.nodes,
                   **({} if a.epsilon is None else {"epsilon": a.epsilon}))
    if a.latent_dim:   # the latent field's rate is set from the encoded demonstrations
        mcfg = FieldConfig(dim=a.latent_dim, **options) if "epsilon" in options or a.model != "metric" else None
    else:
        mcfg = default_config(dataset, **options)
    tcfg = TrainConfig(epochs=a.epochs, batch_size=a.batch_size, lr=a.lr, seed=a.seed, patience=a.patience,
                       max_time=a.max_time, device=a.device, scale=not a.no_scale, subsample=a.subsample,
                       progress=not a.quiet, funnel=a.funnel, funnel_rate=a.funnel_rate)
    if a.latent_dim:
        from ncds_drake.training.latent import train_latent_skill
        vcfg = TrainConfig(epochs=a.vae_epochs, batch_size=a.batch_size, lr=a.lr, seed=a.seed, patience=200,
                           max_time=a.max_time, device=a.device, subsample=2, progress=not a.quiet)
        skill = train_latent_skill(dataset, a.latent_dim, mcfg, tcfg, vae_train=vcfg,
                                   transition_rate=a.transition_rate)
    else:
        skill = train_skill(dataset, mcfg, tcfg)
    skill.metadata["drop_first"] = a.drop_first if a.drop_first is not None else \
        (0 if a.data.startswith("file:") else BUNDLED_DROP_FIRST)
    if file_options:
        skill.metadata["file_options"] = file_options
    path = skill.save(a.out)
    m = skill.metadata
    if a.latent_dim:
        print(f"trained {m['dataset']} (D={skill.dim}) through a {a.latent_dim}-D latent space in "
              f"{m['training_seconds']:.1f} s (VAE {m['vae_seconds']:.1f} s, {m['vae_epochs']} epochs; latent field "
              f"({skill.latent.config.model}) {m['latent_training_seconds']:.1f} s); manifold tolerance "
              f"r0 = {skill.manifold_tolerance:.3g} -> {path}")
        return 0
    print(f"trained {m['dataset']} (D={skill.dim}) in {m['training_seconds']:.1f} s, {m['epochs']} epochs, "
          f"final loss {m['final_loss']:.3e} -> {path}")
    return 0


def _tasks(skill, task):
    """[(label, skill)]: a task-conditional skill bound to each task (or only ``task``), else itself."""
    if not skill.is_conditional or skill.kind == "modulated":
        if task is not None:
            raise NCDSError(f"--task is for task-conditional skills; this one is a {skill.kind} skill")
        return [(None, skill.bind(None))]
    n = len(skill.tasks)
    if task is not None and not 0 <= task < n:
        raise NCDSError(f"--task must be in 0..{n - 1} for this skill, got {task}")
    return [(f"task {k} ({skill.task_names[k]})", skill.bind(skill.condition_of(k)))
            for k in (range(n) if task is None else [task])]


def _per_task(a, run) -> int:
    """Run ``run(a_k, skill_k)`` per task of a conditional skill (JSON files get a suffix)."""
    from ncds_drake.skills import load_skill
    if a.json:
        check_output_file(a.json, "result.json")
    from ncds_drake.threads import EVALUATION_ROWS, choose_threads, parameters_of, torch_threads
    tasks = _tasks(load_skill(a.skill), a.task)
    threads = choose_threads(parameters_of(tasks[0][1]), EVALUATION_ROWS, a.command)
    print(threads)
    for k, (label, skill) in enumerate(tasks):
        if label is not None:
            print(f"{label}:")
        json_k = a.json
        if a.json and len(tasks) > 1:
            json_k = str(Path(a.json).with_suffix(f".task{k if a.task is None else a.task}.json"))
        with torch_threads(threads):
            code = run(argparse.Namespace(**{**vars(a), "json": json_k}), skill)
        if code:
            return code
    return 0


def cmd_evaluate(a) -> int:
    return _per_task(a, _evaluate)


def _evaluate(a, skill) -> int:
    from ncds_drake.evaluation.evaluate import EvalConfig, evaluate, evaluate_latent

    if skill.is_latent:
        return _evaluate_latent(a, evaluate_latent(skill, EvalConfig(curves=a.curves, steps=a.steps)))
    result = evaluate(skill, EvalConfig(curves=a.curves, steps=a.steps))
    acc, c = result["accuracy"], result["contraction"]
    u = acc["units"]
    print(f"{a.skill}: {result['skill']} (D={result['dim']})")
    print(f"  paper 'DTWD' (Chamfer): {acc['paper_dtwd_mean']:.3f} ± {acc['paper_dtwd_std']:.3f} {u}   "
          f"DTW: {acc['dtw_mean']:.1f} {u}")
    if "time_inside" in result:
        t = result["time_inside"]
        print(f"  time inside demo region: {t['mean']:.0f} of {t['steps']} steps (outside {t['outside_mean']:.0f})")
    print(f"  realized ∂f/∂x: rate max {c['realized_rate_max']:+.3g}, spread max {c['realized_spread_max']:.3g}; "
          f"designed Ĵ rate max {c['designed_rate_max']:+.3g}")
    print(f"  neighbouring curves: {result['nearby']['pairs_that_ever_separate']:.0%} of pairs separate at some "
          f"step; max distance ratio {result['nearby']['max_ratio']:.3g}")
    if a.json:
        write_json(result, a.json)
    return 0


def _evaluate_latent(a, result: dict) -> int:
    acc, m, c = result["accuracy"], result["manifold"], result["latent"]["contraction"]
    u = acc["units"]
    print(f"{a.skill}: {result['skill']} (D={result['dim']}, latent d={result['latent_dim']})")
    print(f"  paper 'DTWD' (Chamfer): {acc['paper_dtwd_mean']:.3f} ± {acc['paper_dtwd_std']:.3f} {u}   "
          f"DTW: {acc['dtw_mean']:.1f} {u}")
    print(f"  decoder manifold: reconstruction of the demos {m['reconstruction_mean']:.3g} mean, "
          f"{m['reconstruction_max']:.3g} max {u}; ‖z_e‖ up to {m['demo_distance_max']:.3g} (tolerance r0)")
    print(f"  latent field: realized ∂f/∂z rate max {c['realized_rate_max']:+.3g}; designed Ĵ rate max "
          f"{c['designed_rate_max']:+.3g}")
    if a.json:
        write_json(result, a.json)
    return 0


def cmd_certify(a) -> int:
    return _per_task(a, _certify)


def _certify(a, skill) -> int:
    from ncds_drake.evaluation.audit import AuditConfig, audit_skill

    cfg = AuditConfig(enlarge=a.enlarge, grid=a.grid, samples=a.samples, seed=a.seed)
    if skill.is_latent:
        return _certify_latent(a, skill, cfg)
    report = audit_skill(skill, cfg)
    _print_audit(a, report)
    if a.json:
        write_json(report, a.json)
    return 3 if (a.strict and report["violations"]) else 0


def _certify_latent(a, skill, cfg) -> int:
    from ncds_drake.evaluation.latent_audit import audit_latent_skill

    if skill.kind == "modulated":
        print(f"{a.skill}: a modulated skill; auditing its latent skill without the obstacles "
              "(the modulation G_O is not a contraction and is not audited)")
        skill = skill.skill
    report = audit_latent_skill(skill, cfg)
    print(f"{a.skill}: a latent skill (D={skill.dim}, d={skill.latent_dim})")
    print(f"  latent field ż = f(z): {report['latent']['verdict']}")
    _print_audit(a, report["latent"], header=False)
    print(f"  decoded field: {report['verdict']}")
    if a.json:
        write_json(report, a.json)
    failed = report["latent"]["violations"] or report["chart"]["violations"] or report["chart"]["non_finite"]
    return 3 if (a.strict and failed) else 0


def _print_audit(a, report: dict, header: bool = True) -> None:
    if header:
        print(f"{a.skill}: {report['verdict']}")
    for name in ("demo_region", "beyond"):
        r = report.get(name)
        if r and r["points"]:
            print(f"  {name:11s}: {r['points']} points, max eigenvalue {r['max_eigenvalue']:+.3g}, "
                  f"violating {r['violation_fraction']:.1%}")
    for w in report["worst"][:3]:
        print(f"  worst at x = {[round(v, 3) for v in w['x']]}: {w['eigenvalue']:+.3g}")
    q = report.get("quadrature")
    if q:
        print(f"  quadrature K={q['nodes']} vs 2K: max |Δf| = {q['max_abs_error']:.2e} "
              f"({q['max_relative_error']:.1e} relative)")
    if report["skill"]["certified"]:
        print(f"  certified in the metric {report['metric']}: {report['skill']['designed_bound']}")
        if "euclidean_constant" in report:
            print(f"  Euclidean: curves that stay in the audited box are within κ e^(−μt) of their initial distance, "
                  f"κ = max‖J_ψ‖ · max‖J_ψ⁻¹‖ = {report['euclidean_constant']:.3g} over the audit points (sampled)")
    else:
        print(f"  by construction: {report['skill']['designed_bound']}")


def cmd_plot(a) -> int:
    from ncds_drake.plots.fields import plot_fields, plot_loss
    from ncds_drake.skills import load_skill

    check_output_folder(a.out)
    skill = load_skill(a.skill)
    tasks, out = _tasks(skill, a.task), Path(a.out)
    if len(tasks) == 1:
        return _plot(a, tasks[0][1], out)
    # A conditional skill: every task's field in one figure (planar), or the latent plots per task.
    first = tasks[0][1]
    if first.is_latent:
        for k, (_label, s) in enumerate(tasks):
            _plot(a, s, out / f"task{k}")
        return 0
    if first.dim == 2:
        print(plot_fields([s for _, s in tasks], [label for label, _ in tasks], out / "tasks.png",
                          columns=min(3, len(tasks)), caption=f"{skill.metadata.get('dataset')}: one network, "
                          "the field at each task's condition"))
    print(plot_loss(first, out / "loss.png"))
    print("(--task K plots one task's field and contraction in full)")
    return 0


def _plot(a, skill, out) -> int:
    from ncds_drake.plots.fields import plot_contraction, plot_field, plot_latent, plot_loss
    if skill.is_latent:
        print(plot_latent(skill, out / "latent.png"))
        if skill.latent_dim != 2:
            return 0
        print(f"{a.skill}: a latent skill; the field and contraction plots show its latent field (d = 2)")
        skill = skill.latent
    for p in (plot_field(skill, out / "field.png"), plot_contraction(skill, out / "contraction.png"),
              plot_loss(skill, out / "loss.png")):
        print(p)
    return 0


def _configs(a, dim: int):
    from ncds_drake.fields.config import FieldConfig
    from ncds_drake.training.loop import TrainConfig
    mcfg = FieldConfig(dim=dim, hidden=a.hidden, activation=a.activation,
                      epsilon=_default(FieldConfig, "epsilon") if a.epsilon is None else a.epsilon,
                      regulariser=a.reg, beta=a.beta, spread_cap=a.spread_cap,
                      epsilon_floor=a.epsilon_floor, jacobian=a.jacobian, model=a.model,
                      anchor=a.anchor, integrator=a.integrator, nodes=a.nodes)
    tcfg = TrainConfig(epochs=a.epochs, batch_size=a.batch_size, lr=a.lr, seed=a.seed, patience=a.patience,
                       max_time=a.max_time, subsample=a.subsample, progress=not a.quiet)
    return mcfg, tcfg


def cmd_train_conditional(a) -> int:
    from ncds_drake.data.conditional import ConditionalDataset, load_conditional
    from ncds_drake.training.conditional import default_condition, train_conditional_skill

    check_output_file(a.out, "my.skill")
    data = load_conditional(a.data)
    if a.condition == "label" and data.kind == "vector":
        data = ConditionalDataset(data.name, data.tasks, "label", task_names=data.task_names)
    elif a.condition not in (None, data.kind):
        raise NCDSError(f"{a.data} is conditioned on {data.kind}s; --condition {a.condition} does not apply")
    options = {k: v for k, v in (("embedding", a.embedding), ("backbone", a.backbone),
                                 ("head_hidden", a.head_hidden), ("ce_weight", a.ce_weight)) if v is not None}
    if data.kind == "vector" and set(options) - {"ce_weight"}:
        raise NCDSError(f"--embedding/--backbone/--head-hidden are for label or image conditions, not {a.data}")
    mcfg, tcfg = _configs(a, a.latent_dim or data.dim)
    if a.latent_dim:
        from ncds_drake.training.conditional import train_conditional_latent_skill
        vcfg = _configs(a, a.latent_dim)[1]
        vcfg.epochs, vcfg.subsample, vcfg.patience = a.vae_epochs, 2, 200
        skill = train_conditional_latent_skill(data, a.latent_dim, mcfg, tcfg, vae_train=vcfg,
                                               equilibrium=a.equilibrium)
    else:
        skill = train_conditional_skill(data, mcfg, tcfg, condition=default_condition(data, **options),
                                        equilibrium=a.equilibrium, holdout=a.holdout)
    path = skill.save(a.out)
    m = skill.metadata if not a.latent_dim else skill.latent.metadata
    line = (f"trained {data.name}: {data.n_tasks} tasks, {data.kind} condition, D={data.dim}, in "
            f"{skill.metadata['training_seconds']:.1f} s, {m['epochs']} epochs, final loss {m['final_loss']:.3e}")
    if "heldout_label_accuracy" in m:
        line += f"; held-out label accuracy {100 * m['heldout_label_accuracy']:.1f}% ({m['heldout_images']} images)"
    print(line + f" -> {path}")
    return 0


def cmd_simulate(a) -> int:
    import dataclasses

    from ncds_drake.skills import load_skill
    from ncds_drake.systems.stations.scenario import load_scenario
    from ncds_drake.systems.stations.simulate import simulate

    for path, example in ((a.html, "replay.html"), (a.json, "run.json")):
        if path:
            check_output_file(path, example)
    scenario = load_scenario(a.scenario)
    if a.on_fault:
        scenario = dataclasses.replace(scenario, on_fault=a.on_fault)
    if a.compile:
        scenario = dataclasses.replace(scenario, compile={"true": True, "false": False}.get(a.compile, a.compile))
    vision_options = {k: v for k, v in (("position", a.position), ("seed", a.seed), ("hold", a.hold)) if v is not None}
    if scenario.vision is not None and vision_options:
        scenario = dataclasses.replace(scenario, vision=dataclasses.replace(scenario.vision, **vision_options))
    elif vision_options:
        raise NCDSError(f"--position/--seed/--hold are for a vision scenario; {scenario.name!r} has no camera")
    drop = load_skill(a.drop) if a.drop else None
    if drop is not None and scenario.vision is None:
        raise NCDSError(f"--drop is for a vision scenario; {scenario.name!r} has no camera")
    r = simulate(scenario, load_skill(a.skill), a.duration, html=a.html, meshcat=a.meshcat, drop=drop)
    print_run(r)
    if a.json:
        write_json(r, a.json)
    return 0


def print_run(r: dict) -> None:
    """The lines a simulation's result deserves, by what it measured."""
    if "meshcat_url" in r:
        print(f"Meshcat: {r['meshcat_url']}")
    threads = f", {r['torch_threads']} torch thread{'s' if r['torch_threads'] > 1 else ''}" if "torch_threads" in r else ""
    print(f"{r['scenario']}: {r['duration']:.1f} s simulated in {r['wall_seconds']:.1f} s "
          f"(real-time factor {r['real_time_factor']:.2f}; the {r['kind']} skill at {r['field_rate_hz']:g} Hz{threads})")
    if r.get("velocity_limited_fraction"):
        print(f"  the skill asked for more than the arm can follow in {100 * r['velocity_limited_fraction']:.1f}% "
              "of the samples (Franka's Cartesian limits, or 80 % of a joint's velocity limit): the controller "
              "scaled the command down to them there")
    if r.get("faults"):
        print("  SAFE STOP (a bad input; zero velocity, the arm braked to rest): "
              + ", ".join(f"{name} at {t:.3f} s" for name, t in r["faults"].items()))
    if "final_error_mm" in r:
        print(f"  final error {r['final_error_mm']:.1f} mm from the mapped target; path vs mapped demo "
              f"(paper 'DTWD') {r['path_paper_dtwd_mm']:.1f} mm")
    if "predicted_at_start" in r:
        print(f"  image → task {r['predicted_at_start']} at the start, {r['predicted_final']} at the end (condition "
              f"{r['hold']}); the hand went to object {r['went_to']}, ending the grasp {r['grasp_error_mm']:.1f} mm "
              f"from the toy at position {r['position']}: "
              f"{'reached the right object' if r['reached_right_object'] else 'MISSED'}")
        if "drop_final_error_mm" in r:
            print(f"  grasp reached at {r['grasp_seconds']:.2f} s, then dropped: {r['drop_final_error_mm']:.1f} mm "
                  "from the drop pose")
    elif "final_orientation_error_deg" in r:
        print(f"  final error {r['final_position_error_mm']:.2f} mm and {r['final_orientation_error_deg']:.2f}° "
              f"from the target pose; TCP path vs demo (paper 'DTWD') {r['path_paper_dtwd_mm']:.1f} mm")
    if "final_joint_error_rad" in r:
        print(f"  final error {r['final_joint_error_rad']:.4f} rad in joint space, {r['final_tcp_error_mm']:.2f} mm "
              f"at the TCP; TCP path vs demo (paper 'DTWD') {r['path_paper_dtwd_mm']:.1f} mm")
    if "manifold_distance_max" in r:
        print(f"  distance to the manifold the skill attracts to (‖z_e − e(z)‖): up to {r['manifold_distance_max']:.3g}, "
              f"final {r['manifold_distance_final']:.3g} (flow units)")
    if r.get("min_clearance_m") is not None:
        print(f"  minimum obstacle clearance {1e3 * r['min_clearance_m']:.1f} mm")
    if "html" in r:
        print(f"  replay: {r['html']}")


def cmd_record(a) -> int:
    from ncds_drake.systems.stations.record import record_interactive

    record_interactive(a.scenario, a.out, rate=a.rate)
    return 0


def cmd_sim_driver(a) -> int:
    import dataclasses

    import torch

    from ncds_drake.skills import load_skill
    from ncds_drake.systems.stations.lcm_station import describe_url, open_lcm
    from ncds_drake.systems.stations.scenario import load_scenario
    from ncds_drake.systems.stations.sim_driver import build_sim_driver, serve
    from ncds_drake.systems.stations.station import build_station

    if a.json:
        check_output_file(a.json, "driver.json")
    torch.set_num_threads(1)
    scenario = load_scenario(a.scenario)
    link = scenario.lcm
    if link.url.startswith("memq://"):
        raise NCDSError(f"scenario {scenario.name!r}: lcm.url memq:// is in-process only; the stand-in serves another "
                        "process on a udpm:// URL (`simulate` runs its own stand-in for memq://)")
    if a.duration is not None and not a.duration > 0:
        raise NCDSError(f"--duration must be a positive number of seconds, got {a.duration}")
    lcm = open_lcm(link.url)
    world = build_station(dataclasses.replace(scenario, hardware="sim"), load_skill(a.skill))
    driver = build_sim_driver(world, lcm, a.expire_sec)
    print(f"sim-driver: the simulated Panda of {scenario.name!r} on {describe_url(lcm)}: {link.status_channel} out "
          f"every {1e3 * scenario.time_step:g} ms, {link.command_channel} in (torque mode, gravity {link.gravity}, "
          f"commands older than {a.expire_sec:g} s dropped); "
          + (f"{a.duration:g} s" if a.duration else "Ctrl-C stops it"), flush=True)
    stats = serve(driver, a.duration, on_ready=lambda: print("sim-driver: ready", flush=True))
    age = "" if stats["command_age_mean_ms"] is None else \
        f"; age mean {stats['command_age_mean_ms']:.2f} ms, p99 {stats['command_age_p99_ms']:.2f} ms"
    print(f"sim-driver: {stats['seconds']:.1f} s, {stats['steps']} steps; of the {stats['commanded_steps']} from the "
          f"first command to the last, {100 * stats['applied_share']:.1f}% applied one, "
          f"{100 * stats['fresh_share']:.1f}% a fresh one{age}")
    if a.json:
        write_json(stats, a.json)
    return 0


def cmd_export(a) -> int:
    from ncds_drake.export import export_skill
    from ncds_drake.export.parity import STATES
    from ncds_drake.export.source import SOURCE_SUFFIXES, export_source
    from ncds_drake.skills import load_skill

    if Path(a.out).suffix in SOURCE_SUFFIXES:
        skill = load_skill(a.skill)
        check_output_file(a.out, "field.hpp")
        error = export_source(skill, a.out, tolerance=a.tolerance, seed=a.seed)
        print(f"exported the {skill.kind} skill {a.skill} (D={skill.dim}, {skill.units}) -> {a.out}: C++17 header, "
              f"no dependencies, float64; parity {error:.3e} (relative, {STATES} states, compiled and run here)")
        return 0
    exported = export_skill(load_skill(a.skill), a.out, tolerance=a.tolerance, seed=a.seed, progress=not a.quiet)
    m = exported.metadata
    print(f"exported the {m['kind']} skill {a.skill} ({m['model']}, D={m['dim']}, {m['units']}) -> {a.out}: "
          f"AOTInductor package, float64, one state per call; parity {m['parity']} (relative, {m['parity_states']} "
          f"states); compiled in {m['compile_seconds']} s")
    return 0


def cmd_experiment(a) -> int:
    from ncds_drake.experiments import run_experiment

    out = check_output_folder(a.out or f"docs/results/{a.name}")
    command = " ".join(["ncds-drake", "experiment", a.name] + (["--quick"] if a.quick else [])
                       + ([f"--seeds {a.seeds}"] if a.seeds != 1 else []))
    try:
        path = run_experiment(a.name, out, seeds=a.seeds, backend=a.backend, workers=a.workers, quick=a.quick,
                              address=a.address, command=command)
    except KeyboardInterrupt as exc:
        exc.add_note(f"the finished tasks are kept in {out / 'results.json'}; the same command resumes from them")
        raise
    print(path.read_text())
    print(f"written to {Path(out)}/")
    return 0


def cmd_datasets(_a) -> int:
    from ncds_drake.data import lasa_names

    print("LASA-2D shapes (use --data lasa:NAME; stack 2 or 4 as lasa:A,B or lasa:A,B,C,D for LASA-4D/8D):")
    for name in lasa_names():
        print(f"  {name}")
    print("Stacks and robot sets (for latent skills, --latent-dim d):")
    print("  lasa4d, lasa8d    Angle+Sine, Angle+Sine+Line+Sharpc (or lasa4d:A,B / lasa8d:A,B,C,D)")
    print("  lasa44            the first 22 shapes stacked, 44-D (stands in for the paper's human motion data)")
    print("  pose[:P,O]        synthetic R³×SO(3): shape P for position (m), shape O on S³ for orientation;")
    print("                    state [p; Log R] in R⁶ (m, rad); default pose:Angle,Sine")
    print("  panda-v           Panda joint-space V drawings made with Drake's InverseKinematics (7-D, rad)")
    print("  reach             the Panda's hand reaching down to a grasp pose from 6 starts (6-D pose, m and rad)")
    print("Your own demonstrations (train --data file:PATH; options --columns, --rate, ... in docs/data.md):")
    print("  file:PATH         a .npz (demo_0, demo_1, ...), a robomimic .h5 (--obs KEY), a .csv file or a folder")
    print("                    of .csv files (one demo each, a header naming the columns, t the times)")
    print("Conditional sets (ncds-drake train-conditional --data ...):")
    print("  lasa-cond:shape         Angle (ϖ = 0) and Line (ϖ = 1), one network (paper Fig. conditional_toy_example a-b)")
    print("  lasa-cond:target        Angle translated to a 3×3 grid of targets, ϖ = [x*, y*] in mm (c-d)")
    print("  lasa-cond:shape-target  both: ϖ = [shape, x*, y*]")
    print("  vision-grasp:grasp|drop Drake-rendered camera images (64×64) of a soft toy at 3 table positions, 50 each,")
    print("                          with IK-made grasp / drop pose demos (6-D, m and rad); condition: the image")
    return 0


def _add_model_arguments(t, N, T) -> None:
    """The NCDS and training options ``train`` and ``train-conditional`` share."""
    from ncds_drake.fields.config import ANCHORS, JACOBIANS, MODELS
    from ncds_drake.fields.contraction import ACTIVATIONS
    from ncds_drake.fields.regularisation import REGULARISERS
    t.add_argument("--hidden", type=_hidden, default=_default(N, "hidden"),
                   help="hidden layer widths, comma-separated (default %(default)s)")
    t.add_argument("--activation", default=_default(N, "activation"), choices=sorted(ACTIVATIONS))
    t.add_argument("--epsilon", type=float, default=None,
                   help=f"constant ε in Ĵ = −(JᵀJ + εI) (default {_default(N, 'epsilon')}); for potential/metric "
                        "the certified rate μ in 1/s (default 4 / mean demonstration duration)")
    t.add_argument("--model", default=_default(N, "model"), choices=MODELS,
                   help="the model: metric (certified, the default of `train`), ncds (the paper's; does not "
                        "contract in D >= 2, the default of `train-conditional`), potential (certified), or "
                        "the ablation baselines mlp / node (Neural ODE)")
    t.add_argument("--reg", default=_default(N, "regulariser"), choices=REGULARISERS,
                   help="regularisation of ε (default %(default)s)")
    t.add_argument("--beta", type=float, default=_default(N, "beta"), help="weight β of the spread loss")
    t.add_argument("--spread-cap", type=float, default=_default(N, "spread_cap"),
                   help="cap of each spread-loss term (keeps the loss bounded below)")
    t.add_argument("--epsilon-floor", type=float, default=_default(N, "epsilon_floor"),
                   help="lower bound of a learned ε (default %(default)g, the paper's)")
    t.add_argument("--jacobian", default=_default(N, "jacobian"), choices=JACOBIANS,
                   help="symmetric (default), asymmetric (+ skew part) or unconstrained (ablation)")
    t.add_argument("--anchor", default=_default(N, "anchor"), choices=ANCHORS,
                   help="line-integral anchor (default %(default)s; see README)")
    t.add_argument("--integrator", default=_default(N, "integrator"),
                   help="'quadrature' (Gauss–Legendre, default) or a torchdiffeq method (dopri5, rk4, ...)")
    t.add_argument("--nodes", type=int, default=_default(N, "nodes"), help="quadrature nodes K (default %(default)s)")
    t.add_argument("--epochs", type=int, default=_default(T, "epochs"))
    t.add_argument("--batch-size", type=int, default=_default(T, "batch_size"),
                   help="minibatch size (default 128; 256 for metric)")
    t.add_argument("--lr", type=float, default=_default(T, "lr"))
    t.add_argument("--seed", type=int, default=0)
    t.add_argument("--patience", type=int, default=_default(T, "patience"), help="early-stopping patience in epochs")
    t.add_argument("--max-time", type=float, default=0.0, help="wall-clock budget in seconds (0: none)")
    t.add_argument("--subsample", type=int, default=_default(T, "subsample"),
                   help="train on every k-th sample (default 4; 8 for metric, which adds a funnel twin of each)")


def _add_file_arguments(t) -> None:
    """``train``'s options for ``--data file:PATH`` (docs/data.md); each None unless given."""
    import inspect

    from ncds_drake.data import load_demonstrations
    default = {k: v.default for k, v in inspect.signature(load_demonstrations).parameters.items()}
    f = t.add_argument_group("your demonstrations (--data file:PATH)")
    f.add_argument("--columns", help="state columns, comma-separated (default: all but t and v_NAME velocities)")
    f.add_argument("--obs", help="robomimic .h5: the observation key(s) data/demo_k/obs/KEY, comma-separated")
    f.add_argument("--quaternion-columns", help="a quaternion's 4 columns (e.g. qw,qx,qy,qz), turned into the "
                                                "first-cover rotation vector; needs --quaternion-order")
    f.add_argument("--quaternion-order", choices=["wxyz", "xyzw"],
                   help="the quaternion columns' order: wxyz (Drake, Eigen) or xyzw (ROS, scipy, robosuite)")
    f.add_argument("--rotation-columns", help="rotation-vector columns (3 each, ‖r‖ <= π), e.g. rx,ry,rz")
    f.add_argument("--rate", type=float, help="resample to this rate in Hz, linearly (or: the sample rate of a "
                                              "file without times); default: as recorded")
    f.add_argument("--smooth", type=int, help="Savitzky–Golay window (odd, order 3) for velocities by finite "
                                              "differences; default: none")
    f.add_argument("--still-speed", type=float, help="trim the still start: speed below this fraction of the "
                                                     f"demo's peak (default {default['still_speed']})")
    f.add_argument("--end-speed", type=float, help="trim the still end, keeping the arrival sample "
                                                   f"(default {default['end_speed']})")
    f.add_argument("--align-tolerance", type=float, help="the demos must end within this fraction of their extent "
                                                         f"of their mean end point (default {default['align_tolerance']})")
    f.add_argument("--units", help="the state's units (default: the file's, else unitless)")


def build_parser() -> argparse.ArgumentParser:
    from ncds_drake.evaluation.audit import AuditConfig
    from ncds_drake.evaluation.evaluate import EvalConfig
    from ncds_drake.export.parity import TOLERANCE
    from ncds_drake.fields.config import FieldConfig as N
    from ncds_drake.training.loop import TrainConfig as T

    p = _Parser(prog="ncds-drake", description="Learn contractive motion skills (NCDS) and audit them.")
    p.add_argument("--threads", type=int, help="torch threads for the command (default: 1 for small networks, "
                                                "the cores for large work; also NCDS_THREADS)")
    sub = p.add_subparsers(dest="command", required=True, parser_class=_Parser)

    t = sub.add_parser("train", help="learn a skill from demonstrations")
    t.add_argument("--data", required=True, help="dataset: lasa:NAME, lasa:A,B[,...] (stacked), lasa4d, lasa8d, "
                                                  "lasa44, pose[:P,O], panda-v, reach, or your own demonstrations "
                                                  "file:PATH (.npz, robomimic .h5, .csv or a folder of .csv; "
                                                  "docs/data.md) (see `ncds-drake datasets`)")
    t.add_argument("--latent-dim", type=int, default=0,
                   help="learn NCDS in a d-dimensional latent space of an injective-flow VAE (0: no VAE)")
    t.add_argument("--vae-epochs", type=int, default=800, help="VAE epochs (latent skills; early stopping)")
    t.add_argument("--transition-rate", type=float, default=None,
                   help="rate k of the return to the decoder's manifold, 1/s (default 10 / demo duration)")
    t.add_argument("--out", required=True, help="skill file to write (only written if training succeeds)")
    _add_model_arguments(t, N, T)
    t.add_argument("--funnel", type=float, default=None,
                   help="σ of the funnel samples beside the demos, model units (default 0.05 for metric, 0 otherwise)")
    t.add_argument("--funnel-rate", type=float, default=_default(T, "funnel_rate"),
                   help="their pull-back rate, per mean demonstration duration (default %(default)s)")
    t.add_argument("--drop-first", type=int, default=None,
                   help="samples dropped at each demo's start (default 10 for the bundled sets, 0 for files)")
    _add_file_arguments(t)
    t.add_argument("--device", default="cpu", help="cpu (default) or cuda")
    t.add_argument("--no-scale", action="store_true", help="train in the dataset's units, unscaled")
    t.add_argument("--quiet", action="store_true", help="no progress bar")
    t.set_defaults(func=cmd_train, model="metric")

    tc = sub.add_parser("train-conditional", help="learn one conditional skill for several tasks (CNCDS)")
    tc.add_argument("--data", required=True, help="lasa-cond:shape, lasa-cond:target, lasa-cond:shape-target, "
                                                  "vision-grasp:grasp or vision-grasp:drop")
    tc.add_argument("--out", required=True, help="skill file to write (only written if training succeeds)")
    tc.add_argument("--condition", choices=["vector", "label", "image"],
                    help="condition kind (default: the dataset's; a vector set may be trained on labels)")
    tc.add_argument("--equilibrium", choices=["common", "condition", "task"],
                    help="where x*(ϖ) comes from (default: implied by the dataset)")
    tc.add_argument("--embedding", type=int, help="label/image embedding size E (default 3)")
    tc.add_argument("--backbone", help="frozen image backbone: small-cnn (default) or torchvision:NAME (local weights)")
    tc.add_argument("--head-hidden", type=int, help="image head's hidden layer (default 1000, the paper's)")
    tc.add_argument("--ce-weight", type=float, help="weight of the cross-entropy loss (image; default 1)")
    tc.add_argument("--holdout", type=float, default=0.2, help="share of each task's images held out (default 0.2)")
    tc.add_argument("--latent-dim", type=int, default=0, help="d > 0: a conditional latent NCDS (VAE + flow decoder)")
    tc.add_argument("--vae-epochs", type=int, default=800, help="VAE epochs (latent skills)")
    _add_model_arguments(tc, N, T)
    tc.add_argument("--quiet", action="store_true", help="no progress bar")
    tc.set_defaults(func=cmd_train_conditional)

    e = sub.add_parser("evaluate", help="accuracy, time inside the demo region, contraction metrics")
    e.add_argument("skill")
    e.add_argument("--json", help="also write the full result as JSON")
    e.add_argument("--task", type=int, help="conditional skill: only this task (default: every task)")
    e.add_argument("--curves", type=int, default=_default(EvalConfig, "curves"), help="grid integral curves")
    e.add_argument("--steps", type=int, default=_default(EvalConfig, "steps"), help="points per grid curve")
    e.set_defaults(func=cmd_evaluate)

    c = sub.add_parser("certify", help="contraction audit of the realized field ∂f/∂x")
    c.add_argument("skill")
    c.add_argument("--json", help="also write the full report as JSON")
    c.add_argument("--task", type=int, help="conditional skill: only this task (default: every task)")
    c.add_argument("--grid", type=int, default=_default(AuditConfig, "grid"), help="grid points per axis")
    c.add_argument("--samples", type=int, default=_default(AuditConfig, "samples"), help="random points")
    c.add_argument("--enlarge", type=float, default=_default(AuditConfig, "enlarge"),
                   help="grow the demo box by this fraction")
    c.add_argument("--seed", type=int, default=0)
    c.add_argument("--strict", action="store_true", help="exit 3 when a violation is found")
    c.set_defaults(func=cmd_certify)

    pl = sub.add_parser("plot", help="field, contraction heatmaps and loss curve as PNG")
    pl.add_argument("skill")
    pl.add_argument("--out", required=True, help="output folder")
    pl.add_argument("--task", type=int, help="conditional skill: this task's field and contraction in full")
    pl.set_defaults(func=cmd_plot)

    s = sub.add_parser("simulate", help="run a skill on the simulated Panda (Drake)")
    s.add_argument("--skill", required=True, help="a skill file: planar (D=2) for the drawing scenarios, "
                                                  "6-D pose for full_pose, 7-D joint for joint_space")
    s.add_argument("--scenario", default="draw_lasa",
                   help="a bundled scenario (models/scenarios: draw_lasa, push_recovery, obstacle for planar skills; "
                        "full_pose, safety_region for 6-D pose skills; joint_space for 7-D joint skills; "
                        "vision_grasp for image-conditioned pose skills) or your own scenario YAML file")
    s.add_argument("--duration", type=float, help="simulated seconds (default: the scenario's)")
    s.add_argument("--drop", help="vision scenarios: the image-conditioned drop skill, run once the grasp is reached "
                                  "(default: the scenario's)")
    s.add_argument("--position", type=int, help="vision scenarios: where the toy lies, 0-2 (default: the scenario's)")
    s.add_argument("--seed", type=int, help="vision scenarios: seed of the scene variation and start")
    s.add_argument("--hold", choices=["first", "live"],
                   help="vision scenarios: condition on the first image (the paper's) or on every frame")
    s.add_argument("--on-fault", choices=["raise", "stop"],
                   help="a NaN, inf or over-limit input: end the run with the error (raise), or send the safe stop "
                        "(zero velocity, the arm braked to rest) and report when (stop); default: the scenario's "
                        "on_fault (stop with hardware: lcm, else raise)")
    s.add_argument("--compile", choices=["auto", "true", "false"],
                   help="how the skill's query runs (default: the scenario's, auto): auto, a plain default skill's "
                        "native library and a latent skill's AOTInductor package if the compile cache holds one; "
                        "true, also build that package (minutes, once per machine; a latent query 3-4x faster); false, "
                        "numpy everywhere")
    s.add_argument("--html", help="write a standalone Meshcat replay here")
    s.add_argument("--json", help="write the results (TCP path, errors, clearance, real-time factor)")
    s.add_argument("--meshcat", action="store_true", help="serve Meshcat while simulating")
    s.set_defaults(func=cmd_simulate)

    sd = sub.add_parser("sim-driver", help="the stand-in Franka driver: the simulated Panda on LCM (torque mode)")
    sd.add_argument("--skill", required=True, help="the skill the scenario is placed for (the arm starts at its start)")
    sd.add_argument("--scenario", default="draw_lasa",
                    help="a bundled scenario or your own YAML; its lcm block gives the URL, channels and gravity "
                         "convention (the same file `simulate` gets with hardware: lcm)")
    sd.add_argument("--duration", type=float, help="simulated seconds, paced to the wall clock (default: until Ctrl-C)")
    sd.add_argument("--expire-sec", type=float, default=0.1,
                    help="drop commands older than this (drake-franka-driver's --expire_sec, default %(default)s)")
    sd.add_argument("--json", help="write the driver's command statistics here at the end")
    sd.set_defaults(func=cmd_sim_driver)

    r = sub.add_parser("record", help="teleoperate the simulated Panda's TCP in Meshcat and record demonstrations")
    r.add_argument("--scenario", default="draw_lasa",
                   help="a planar scenario (draw_lasa, push_recovery; records x, y in table metres about the "
                        "scenario's centre) or a pose one (full_pose; the 6-D pose state), or your own YAML file "
                        "(default %(default)s)")
    r.add_argument("--out", required=True, help="the .npz demonstration file to write (checked before the session "
                                                "starts; written on Finish or Ctrl-C, only if a demo was recorded)")
    r.add_argument("--rate", type=float, default=100.0, help="samples per second (default %(default)g)")
    r.set_defaults(func=cmd_record)

    x = sub.add_parser("experiment", help="run one of the paper's experiments (a sweep) and write its report")
    x.add_argument("name", help="regularisation, lasa-contraction, symmetry, accuracy, ablations or certified")
    x.add_argument("--seeds", type=int, default=1)
    x.add_argument("--backend", default="local", choices=["local", "ray"])
    x.add_argument("--workers", type=int, default=1, help="local processes, or the CPUs of a local Ray instance "
                   "(default 1: torch uses all cores)")
    x.add_argument("--address", help="Ray cluster address, e.g. auto or ray://HEAD:10001 (default: a local Ray "
                   "instance of --workers CPUs)")
    x.add_argument("--out", help="output folder (default docs/results/NAME)")
    x.add_argument("--quick", action="store_true", help="a minutes-long smoke run with tiny networks")
    x.set_defaults(func=cmd_experiment)

    v = sub.add_parser("variance", help="fit a latent skill's decoder variance σ(z) for safety regions")
    v.add_argument("skill")
    v.add_argument("--out", help="write the skill here (default: update SKILL in place, atomically)")
    v.add_argument("--centres", type=int, default=64, help="radial-basis centres along the demonstrations")
    v.add_argument("--bandwidth", type=float, help="h in latent units (default 0.15 × the codes' box diagonal)")
    v.set_defaults(func=cmd_variance)

    ex = sub.add_parser("export", help="a skill's velocity field for a C++ real-time controller (.pt2 or .hpp)")
    ex.add_argument("skill", help="a plain or latent skill file")
    ex.add_argument("--out", required=True,
                    help="FILE.pt2: an AOTInductor package (libtorch loads it; plain and latent skills); FILE.hpp: "
                         "a dependency-free C++17 header (the default metric-coupling plain skill); either is written "
                         "only if its parity check passes")
    ex.add_argument("--tolerance", type=float, default=TOLERANCE,
                    help="largest relative error against the skill on 1000 random states (default %(default)g)")
    ex.add_argument("--seed", type=int, default=0, help="seed of the parity states")
    ex.add_argument("--quiet", action="store_true", help="no progress bar")
    ex.set_defaults(func=cmd_export)

    d = sub.add_parser("datasets", help="list the available datasets")
    d.set_defaults(func=cmd_datasets)
    return p


def cmd_variance(a) -> int:
    from ncds_drake.safety.riemann import fit_decoder_variance
    from ncds_drake.skills import load_skill
    check_output_file(a.out or a.skill, "my.skill")
    skill = load_skill(a.skill)
    if skill.kind != "latent":
        raise NCDSError(f"{a.skill} is not a latent skill; a decoder variance only exists for latent skills "
                        "(train with --latent-dim)")
    skill.variance = fit_decoder_variance(skill, centres=a.centres, bandwidth=a.bandwidth)
    out = a.out or a.skill
    skill.save(out)
    sd = ", ".join(f"{v:.3g}" for v in skill.variance.to_dict()["sigma_data"].tolist())
    print(f"decoder variance: {len(skill.variance.centres)} centres, h = {skill.variance.bandwidth:.3g}, "
          f"σ_d = [{sd}] → {out}")
    return 0


class Interrupted(KeyboardInterrupt):
    """SIGINT or SIGTERM, raised in the main thread as Ctrl-C raises KeyboardInterrupt, so the
    work unwinds alike: atomic writes remove their temporary files, worker pools stop."""

    def __init__(self, signum: int):
        super().__init__(signal.Signals(signum).name)
        self.signum = signum


def _raise_interrupted(signum, _frame):
    raise Interrupted(signum)


def _leave(code: int) -> None:
    """End the process now. An interrupted command has cleaned up by the time it gets here,
    and Python's own teardown of the modules torch and Drake load took 2-3 s on a busy
    2-core machine (measured), longer than a stop may take."""
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)


def main(argv=None) -> int:
    """Run one command (module docstring). SIGINT (Ctrl-C) and SIGTERM stop it with one line
    and exit 130 and 143; called without ``argv`` (as the ``ncds-drake`` command), the
    process then ends at once."""
    stop = (signal.SIGINT, signal.SIGTERM)
    main_thread = threading.current_thread() is threading.main_thread()
    previous = {s: signal.signal(s, _raise_interrupted) for s in stop} if main_thread else {}
    command = "ncds-drake"
    try:
        args = build_parser().parse_args(argv)
        command = f"ncds-drake {args.command}"
        from ncds_drake.threads import overridden
        with overridden(args.threads):
            return args.func(args)
    except NCDSError as exc:
        print(f"{command}: error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt as exc:
        signum = getattr(exc, "signum", signal.SIGINT)
        notes = "".join(f"; {note}" for note in getattr(exc, "__notes__", []))
        print(f"{command}: interrupted by {signal.Signals(signum).name}{notes}", file=sys.stderr)
        if argv is None:
            _leave(128 + signum)
        return 128 + signum
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)


if __name__ == "__main__":
    sys.exit(main())
