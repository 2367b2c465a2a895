"""Exported skills for a real-time controller: single-query latency beside the Python path, and parity.

Issue targets on this machine, one state per query: an exported 2-D default skill ≤ 0.1 ms,
an exported 8-D latent skill ≤ 0.5 ms; parity with the skill ≤ 1e-5 (relative, 1000 random
states of the demonstrations' box grown by 50%; every export checks it before writing).

Skills: the bundled `angle.skill` (the default metric model, coupling chart, 8 layers × 64)
and an 8-D latent skill on `lasa8d` (d = 2, the default latent field), trained here on a
small budget (query time depends on the architecture, not on the training) and cached under
/tmp; `--skill-8d FILE` uses yours. Each row times, in one run on one torch thread:

- the Python path, `skill.velocity(x)` (for both, the float64 numpy query the Drake systems
  call: the default skill's fast field, the latent skill's `fast_query`);
- the exported package from Python (`load_exported(path).velocity(x)`, with its input checks,
  and the bare `loader.run`);
- the exported package from C++ (`examples/exported_field.cpp`, built here with g++ against
  the torch wheel's libtorch), what a real-time controller calls;
- for the 2-D default skill, the dependency-free C++ header (`ncds-drake export SKILL --out
  field.hpp`) called from `examples/field_source.cpp`, built with g++ -O2 and with
  -O3 -march=native (a controller built for its own machine).

For the choice of format, the 2-D skill is also exported with its matrix products left to
BLAS and, through the same traceable form, to ONNX (torch's TorchScript-based exporter) run
by onnxruntime on one thread.
Run alone: python benchmarks/bench_export.py [--quick]   (--quick: a smoke run, nothing written)
"""

import argparse
import subprocess
import tempfile
import time
from pathlib import Path

import numpy as np
import torch
from _common import table, write_report

from ncds_drake.data import load_dataset
from ncds_drake.errors import NCDSError
from ncds_drake.experiments.timing import per_call_ms
from ncds_drake.export import export_skill
from ncds_drake.export.compile import compile_package
from ncds_drake.export.graph import field_module
from ncds_drake.export.package import ExportedField, describe
from ncds_drake.export.parity import parity_states, relative_error
from ncds_drake.export.source import check_exportable, export_source
from ncds_drake.skills import load_skill
from ncds_drake.training.latent import train_latent_skill
from ncds_drake.training.loop import TrainConfig

ROOT = Path(__file__).resolve().parent.parent
CACHE = Path("/tmp/ncds-drake-bench")
TARGET_MS = {"plain": 0.1, "latent": 0.5}


def latent_8d(path: Path, quick: bool):
    """An 8-D latent skill on lasa8d (d = 2), trained once and cached at ``path``."""
    if path.is_file():
        return load_skill(path)
    epochs = (5, 10) if quick else (30, 60)
    skill = train_latent_skill(load_dataset("lasa8d"), 2, None, TrainConfig(epochs=epochs[0]),
                               vae_train=TrainConfig(epochs=epochs[1], subsample=2))
    return load_skill(skill.save(path))


def cpp_binary(folder: Path) -> tuple[Path | None, str]:
    """examples/exported_field.cpp built against the torch wheel's libtorch, or None and why not."""
    torch_dir = Path(torch.__file__).parent
    binary = folder / "exported_field"
    try:
        run = subprocess.run(["g++", "-std=c++20", "-O2", str(ROOT / "examples" / "exported_field.cpp"), "-o",
                              str(binary), f"-I{torch_dir / 'include'}", f"-L{torch_dir / 'lib'}", "-ltorch",
                              "-ltorch_cpu", "-lc10", f"-Wl,-rpath,{torch_dir / 'lib'}"],
                             capture_output=True, text=True, timeout=900)
    except (OSError, subprocess.TimeoutExpired) as exc:
        return None, f"g++ failed: {type(exc).__name__}"
    return (binary, "") if run.returncode == 0 else (None, run.stderr.strip().splitlines()[-1][:200])


def cpp_ms(binary: Path | None, package: Path) -> float | None:
    """One query from C++ (the example's median of 2000 single queries)."""
    if binary is None:
        return None
    run = subprocess.run([str(binary), str(package), "0"], capture_output=True, text=True, timeout=600)
    if run.returncode != 0:
        raise RuntimeError(run.stderr)
    return float(run.stdout.split("one query ")[1].split()[0]) / 1e3


def source_ms(skill, folder: Path) -> dict:
    """The C++ header's one query (the example's median of 2000), by compiler flags; {} if the
    skill has no source export or g++ fails."""
    try:
        check_exportable(skill)
    except NCDSError:
        return {}
    export_source(skill, folder / "field.hpp")
    times = {}
    for flags in ("-O2", "-O3 -march=native"):
        binary = folder / "field_source"
        build = subprocess.run(["g++", "-std=c++17", *flags.split(), f"-I{folder}",
                                str(ROOT / "examples" / "field_source.cpp"), "-o", str(binary)],
                               capture_output=True, text=True, timeout=600)
        if build.returncode != 0:
            return {}
        run = subprocess.run([str(binary), "0"], capture_output=True, text=True, timeout=600)
        times[flags] = float(run.stdout.split("one query: median ")[1].split()[0])
    return times


def measure(name: str, skill, folder: Path, binary, repeats: int) -> dict:
    """Export ``skill`` and time one query every way (module docstring)."""
    started = time.perf_counter()
    exported = export_skill(skill, folder / f"{name}.pt2")
    seconds = time.perf_counter() - started
    x = skill.dataset.positions[0][len(skill.dataset.positions[0]) // 3]
    xt = torch.as_tensor(x[None])
    states = parity_states(skill, seed=1)
    return {"skill": name, "kind": skill.kind, "model": exported.metadata["model"], "dim": skill.dim,
            "python_ms": per_call_ms(lambda: skill.velocity(x), max(20, repeats // 10)),
            "exported_python_ms": per_call_ms(lambda: exported.velocity(x), repeats),
            "exported_run_ms": per_call_ms(lambda: exported.loader.run([xt]), repeats),
            "exported_cpp_ms": cpp_ms(binary, exported.path), "source_cpp_ms": source_ms(skill, folder),
            "export_seconds": seconds,
            "parity_at_export": float(exported.metadata["parity"]),
            "parity_fresh_states": relative_error(exported.velocity(states),
                                                  skill.to(torch.float64).velocity(states)),
            "float32_python_vs_float64": relative_error(skill.velocity(states),
                                                        skill.to(torch.float64).velocity(states))}


def blas_products_ms(skill, folder: Path, repeats: int) -> float:
    """The same package with its matrix products left to BLAS, one query from Python (``loader.run``)."""
    package = folder / "blas.pt2"
    compile_package(field_module(skill), skill.dim, package, describe(skill), small_products=False)
    loader = ExportedField.load(package).loader
    xt = torch.as_tensor(skill.dataset.positions[0][:1])
    return per_call_ms(lambda: loader.run([xt]), repeats)


def onnx_ms(skill, folder: Path, repeats: int) -> dict:
    """The same traceable form through ONNX and onnxruntime (one thread), if installed."""
    try:
        import onnx
        import onnxruntime as ort
    except ImportError:
        return {"note": "onnx / onnxruntime not installed"}
    path, optimized = folder / "field.onnx", folder / "field.opt.onnx"
    x = np.ascontiguousarray(skill.dataset.positions[0][:1])
    torch.onnx.export(field_module(skill), (torch.as_tensor(x),), str(path), dynamo=False, input_names=["x"],
                      output_names=["v"], opset_version=17)
    options = ort.SessionOptions()
    options.intra_op_num_threads = options.inter_op_num_threads = 1
    options.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    options.optimized_model_filepath = str(optimized)
    session = ort.InferenceSession(str(path), options, providers=["CPUExecutionProvider"])
    error = relative_error(session.run(None, {"x": x})[0], skill.velocity(x))
    return {"ms": per_call_ms(lambda: session.run(None, {"x": x}), repeats), "nodes": len(onnx.load(path).graph.node),
            "optimized_nodes": len(onnx.load(optimized).graph.node), "relative_error": error}


def fmt(ms) -> str:
    return "" if ms is None else f"{ms:.4f}"


def report(rows: list[dict], blas: float, onnx: dict, cpp_note: str) -> str:
    lines = []
    for r in rows:
        options = [t for t in (r["exported_cpp_ms"], *r["source_cpp_ms"].values()) if t is not None]
        best = min(options) if options else r["exported_run_ms"]
        target = TARGET_MS[r["kind"]]
        source = " / ".join(fmt(t) for t in r["source_cpp_ms"].values()) or "(no source export)"
        lines.append([f"{r['skill']} ({r['kind']}, {r['model']})", r["dim"], fmt(r["python_ms"]),
                      fmt(r["exported_python_ms"]), fmt(r["exported_run_ms"]), fmt(r["exported_cpp_ms"]), source,
                      f"≤ {target}", "met" if best <= target else f"MISSED ({best / target:.1f}×)",
                      f"{r['parity_fresh_states']:.1e}", f"{r['export_seconds']:.0f}"])
    body = table(["skill", "D", "Python `skill.velocity` [ms]", "exported, Python `velocity` [ms]",
                  "exported, bare `loader.run` [ms]", "exported, C++ [ms]",
                  "C++ header, -O2 / -O3 -march=native [ms]", "target", "",
                  "parity (1000 fresh states)", "export [s]"], lines)
    two = rows[0]
    choice = [["AOTInductor, products as fused loops (the export)", fmt(two["exported_run_ms"]), ""],
              ["AOTInductor, products left to BLAS", fmt(blas), ""]]
    if "ms" in onnx:
        choice.append([f"ONNX + onnxruntime, same form ({onnx['nodes']} nodes, {onnx['optimized_nodes']} after "
                       f"ORT_ENABLE_ALL)", fmt(onnx["ms"]), f"{onnx['relative_error']:.1e}"])
    body += ("\n\nThe choice of format, on the 2-D default skill (one query from Python, so each row carries "
             "the same call overhead):\n\n" + table(["format", "one query [ms]", "parity"], choice))
    notes = [f"One torch thread, one onnxruntime thread; each time is the median of single calls after a warm-up "
             f"(C++ too, over 2000 calls). The parity column is against the skill in float64 "
             f"(`skill.to(torch.float64).velocity`); the skills' own Python paths differ from it by "
             f"{rows[0]['float32_python_vs_float64']:.1e} (2-D: float32 weights) and "
             f"{rows[-1]['float32_python_vs_float64']:.1e} (latent: its float64 numpy query). The C++ header "
             f"is the default model written out (`ncds_drake/export/source.py`): no libtorch, no allocation; it "
             f"covers plain metric-coupling skills, so the latent row has none. The target column takes the "
             f"fastest C++ way."]
    if cpp_note:
        notes.append(f"The C++ example did not build here ({cpp_note}), so no C++ column.")
    return body + "\n\n" + "\n".join(notes)


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--repeats", type=int, default=2000)
    p.add_argument("--skill-8d", type=Path, help="an 8-D latent skill file (default: train one, cached under /tmp)")
    p.add_argument("--quick", action="store_true", help="a smoke run: few repeats, a tiny training budget")
    a = p.parse_args()
    torch.set_num_threads(1)
    repeats = 50 if a.quick else a.repeats
    CACHE.mkdir(parents=True, exist_ok=True)
    eight = load_skill(a.skill_8d) if a.skill_8d else latent_8d(CACHE / f"lasa8d_latent{'_quick' if a.quick else ''}"
                                                                      ".skill", a.quick)
    with tempfile.TemporaryDirectory(prefix="bench-export-") as tmp:
        folder = Path(tmp)
        binary, cpp_note = cpp_binary(folder)
        angle = load_skill(ROOT / "models" / "skills" / "angle.skill")
        rows = [measure("angle.skill", angle, folder, binary, repeats), measure("lasa8d latent", eight, folder, binary,
                                                                                 repeats)]
        blas = blas_products_ms(angle, folder, repeats)
        onnx = onnx_ms(angle, folder, repeats)
    body = report(rows, blas, onnx, cpp_note)
    if a.quick:
        print(body)
        return
    write_report("export", "Exported skills: one query beside the Python path", body,
                 {"rows": rows, "blas_products_ms": blas, "onnx": onnx, "threads": 1})


if __name__ == "__main__":
    main()
