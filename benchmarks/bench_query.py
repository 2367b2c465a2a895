"""One query of each skill kind: the eager torch query (what the Drake systems called before the
fast paths) beside the float64 numpy query they call now, in one run on one torch thread.

Issue targets on this machine, one state per query: a 2-D query ≤ 0.1 ms, a decoded 8-D latent
query ≤ 0.5 ms, a 44-D one ≤ 2 ms, a modulated safety query ≤ 2 ms.

Skills: the bundled `angle.skill` (the default metric model), `pose.skill`, `panda_v.skill`,
`reach.skill` inside the `safety_region` scenario's safety field (one sphere, as the Drake
run builds it), and latent skills on `lasa8d` and `lasa44` (d = 2) as the `latent-timing`
experiment makes them, untrained: a query's cost is the architecture's, not the weights'.
Each row: the median of single-state calls after a warm-up, and the numpy query's largest
relative error against the eager query in float64 on demonstration samples (what
`fast_query` is checked against when first used).

The 2-D row also has its compiled query (`compile: true`): the default model's field as a
native library (`Skill.compile`, ``compiled.native``), built into a fresh cache and loaded
again, timed through `skill.velocity`.

`--compiled` also times every latent and modulated row's AOTInductor query (`compile: true`),
each built into a fresh cache, and builds `pose.skill`'s query into a fresh cache and loads it
a second time, as a second `simulate` with `compile: true` does: the
start-up a compile cache saves, and the compiled query's time.
Run alone: python benchmarks/bench_query.py [--compiled] [--repeats N]
"""

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np
import torch
from _common import table, write_report

from ncds_drake.data import load_dataset
from ncds_drake.experiments.timing import initialised_latent_skill, per_call_ms
from ncds_drake.export.parity import relative_error
from ncds_drake.skills import load_skill

ROOT = Path(__file__).resolve().parent.parent
SKILLS = ROOT / "models" / "skills"
TARGET_MS = {"angle.skill": 0.1, "lasa8d latent": 0.5, "lasa44 latent": 2.0, "reach.skill in safety_region": 2.0}


def modulated_reach():
    """reach.skill inside the safety_region scenario's safety field, as the Drake chain builds it."""
    from ncds_drake.systems.stations.chain import safety_skill
    from ncds_drake.systems.stations.scenario import load_scenario
    from ncds_drake.systems.stations.station import build_station

    reach = load_skill(SKILLS / "reach.skill")
    return safety_skill(build_station(load_scenario("safety_region"), reach), reach)


def skills() -> list:
    """(name, skill) of every row (module docstring)."""
    rows = [(name, load_skill(SKILLS / name)) for name in ("angle.skill", "pose.skill", "panda_v.skill")]
    rows += [(f"{data} latent", initialised_latent_skill(load_dataset(data), 2)) for data in ("lasa8d", "lasa44")]
    return rows + [("reach.skill in safety_region", modulated_reach())]


def eager_velocity(skill, x: torch.Tensor) -> torch.Tensor:
    """The eager torch query's velocity (a plain skill's field; a modulated one at its own centres)."""
    with torch.no_grad():
        if skill.kind == "plain":
            return skill.field(x)
        if skill.kind == "modulated":
            return skill.query(x, skill.field.centres())[0]
        return skill.query(x)[0]


def fast_error(skill) -> float:
    """The fast path's largest relative error against eager float64 on every 25th demonstration sample."""
    x = np.concatenate([p[::25] for p in skill.dataset.positions])
    expected = eager_velocity(skill.to(torch.float64), torch.from_numpy(x)).numpy()
    return relative_error(skill.velocity(x), expected)


def measure(name: str, skill, repeats: int) -> dict:
    x = skill.dataset.positions[0][len(skill.dataset.positions[0]) // 3][None]
    fast = skill.velocity if skill.kind == "plain" else (lambda x: skill.fast_query(x))
    fast(x)                                             # the first call builds and checks the fast path
    return {"skill": name, "kind": skill.kind, "dim": skill.dim,
            "eager_ms": per_call_ms(lambda: eager_velocity(skill, torch.as_tensor(x, dtype=skill.dtype)), repeats),
            "fast_ms": per_call_ms(lambda: fast(x), repeats), "fast_error": fast_error(skill)}


def native_row(skill, repeats: int) -> dict:
    """The default 2-D skill compiled (``Skill.compile``: its native library) into a fresh cache:
    the build, a load from the cache, one query through ``velocity``, parity against eager float64."""
    from ncds_drake.compiled import Cache

    x = skill.dataset.positions[0][len(skill.dataset.positions[0]) // 3][None]
    with tempfile.TemporaryDirectory() as folder:
        start = time.perf_counter()
        skill.compile(cache=Cache(Path(folder)))
        cold = time.perf_counter() - start
        start = time.perf_counter()
        again = load_skill(SKILLS / "angle.skill").compile(cache=Cache(Path(folder)))
        warm = time.perf_counter() - start
        row = {"native_build_seconds": cold, "native_load_seconds": warm, "compiled_ms": per_call_ms(
            lambda: again.velocity(x), repeats), "compiled_error": fast_error(again)}
    skill.compiled = None
    return row


def compiled_row(skill, repeats: int) -> dict:
    """A latent or modulated skill's AOTInductor query (``compile: true``) built into a fresh
    cache: the build time, one query through ``fast_query``, parity against eager float64."""
    from ncds_drake.compiled import Cache

    x = np.ascontiguousarray(skill.dataset.positions[0][len(skill.dataset.positions[0]) // 3][None])
    with tempfile.TemporaryDirectory() as folder:
        start = time.perf_counter()
        skill.compile(cache=Cache(Path(folder)))
        build = time.perf_counter() - start
        row = {"compile_seconds": build, "compiled_ms": per_call_ms(lambda: skill.fast_query(x), repeats),
               "compiled_error": fast_error(skill)}
    skill.compiled = None
    return row


def compiled_start_up(repeats: int) -> dict:
    """pose.skill's AOTInductor query: built into a fresh cache, then loaded from it."""
    from ncds_drake.compiled import Cache, compile_query

    skill = load_skill(SKILLS / "pose.skill")
    x = np.ascontiguousarray(skill.dataset.positions[0][len(skill.dataset.positions[0]) // 3][None])
    with tempfile.TemporaryDirectory() as folder:
        cache = Cache(Path(folder))
        start = time.perf_counter()
        compile_query(skill, cache=cache)
        cold = time.perf_counter() - start
        start = time.perf_counter()
        query = compile_query(load_skill(SKILLS / "pose.skill"), cache=cache)
        warm = time.perf_counter() - start
        return {"cold_seconds": cold, "warm_seconds": warm, "compiled_ms": per_call_ms(lambda: query(x), repeats),
                "parity": query.info["parity"]}


def verdict(name: str, ms: float) -> str:
    if name not in TARGET_MS:
        return ""
    target = TARGET_MS[name]
    return f"≤ {target:g}: " + ("met" if ms <= target else f"MISSED ({ms / target:.1f}×)")


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--repeats", type=int, default=300, help="calls per timing (default 300)")
    p.add_argument("--compiled", action="store_true", help="also compile every latent and modulated row (AOTInductor), "
                   "and build and reload pose.skill's query")
    a = p.parse_args()
    torch.set_num_threads(1)
    rows = []
    for name, skill in skills():
        rows.append(measure(name, skill, a.repeats))
        if name == "angle.skill":
            rows[-1].update(native_row(skill, 10 * a.repeats))
        elif a.compiled:
            rows[-1].update(compiled_row(skill, a.repeats))
    body = table(["skill", "kind", "D", "eager torch query [ms] (before)", "numpy float64 query [ms] (default)",
                  "compiled query [ms] (`compile: true`)", "speed-up", "target", "vs eager float64 (relative)"],
                 [[r["skill"], r["kind"], r["dim"], f"{r['eager_ms']:.3f}", f"{r['fast_ms']:.3f}",
                   f"{r['compiled_ms']:.4f}" if "compiled_ms" in r else "",
                   f"{r['eager_ms'] / min(r['fast_ms'], r.get('compiled_ms', np.inf)):.1f}×",
                   verdict(r["skill"], min(r["fast_ms"], r.get("compiled_ms", np.inf))),
                   f"{r['fast_error']:.1e}" + (f" / {r['compiled_error']:.1e}" if "compiled_error" in r else "")]
                  for r in rows])
    native = rows[0]
    body += ("\n\nOne torch thread; each time the median of single-state calls after a warm-up. `eager` is "
             "`skill.query` (a plain skill's `skill.field`) under `torch.no_grad` in the skill's float32, what the "
             "Drake systems called before; `numpy` is `fast_query` (the 2-D default skill's `velocity`), what they "
             "call now. The compiled 2-D query is `Skill.compile()`: the default model's field as a native library "
             f"(the C++ of `ncds-drake export --out field.hpp`, built with -O3 -march=native in "
             f"{native['native_build_seconds']:.1f} s into an empty cache, loaded from it in "
             f"{native['native_load_seconds']:.2f} s with its parity check), called through `skill.velocity` "
             "(input checks included). The speed-up and the target take the faster path.")
    if a.compiled:
        body += (" With `--compiled` every latent and modulated row also has its AOTInductor query, built into "
                 "an empty cache (" + ", ".join(f"{r['skill']} {r['compile_seconds']:.0f} s" for r in rows
                                                if "compile_seconds" in r)
                 + ") and called through `fast_query`.")
    raw = {"rows": rows}
    if a.compiled:
        c = compiled_start_up(a.repeats)
        raw["compiled"] = c
        body += (f"\n\n`pose.skill` compiled with AOTInductor (`compile: true`): built into an empty cache in "
                 f"{c['cold_seconds']:.0f} s, loaded from it in {c['warm_seconds']:.1f} s (the start-up of a second "
                 f"run; target ≤ 10 s: {'met' if c['warm_seconds'] <= 10 else 'MISSED'}); one compiled query "
                 f"{c['compiled_ms']:.3f} ms, parity {c['parity']:.1e}.")
    write_report("query", "One query of each skill kind: eager before, numpy now", body, raw)


if __name__ == "__main__":
    main()
