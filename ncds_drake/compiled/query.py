"""A skill's query compiled once (AOTInductor, ``export.compile``), cached on disk, checked every load.

``compile_query(skill)`` returns a :class:`CompiledQuery`: for a plain skill x ↦ ẋ, for a
latent one x ↦ [ẋ, u], for a modulated one [x, o] ↦ [ẋ, u, S_D, S_O] (``modules``), one
state per call, float64. The first call for a skill on a machine compiles (minutes) and
stores the package in the cache (``cache``); later calls, in any process, load it (about a
second). Loaded or fresh, the package is run on states of the demonstrations' box grown by
50% and on demonstration samples and compared with the eager query in float64; an entry
that fails to load or to match is discarded and rebuilt, and a fresh build that fails to
match is refused (NCDSError): the query a Drake system calls is never an unchecked one.
"""

import dataclasses
import tempfile
import time
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from ncds_drake.compiled.cache import Cache, entry_key
from ncds_drake.compiled.modules import query_module
from ncds_drake.errors import NCDSError
from ncds_drake.export.compile import compile_package
from ncds_drake.export.parity import parity_states, relative_error

TOLERANCE = 1e-5     # largest relative error (each output part) against the eager query in float64
STATES = 200         # random states of the parity check, besides every 25th demonstration sample


class CompiledQuery:
    """A compiled query loaded: ``query(x)`` for a C-contiguous float64 (B, n_in) array →
    (B, n_out), one state per package call. ``info`` says how it was made and checked."""

    def __init__(self, loader, n_in: int, path: Path, info: dict):
        self.loader, self.n_in, self.path, self.info = loader, n_in, path, info

    def __call__(self, x: np.ndarray) -> np.ndarray:
        x = torch.from_numpy(x)
        if len(x) == 1:
            return self.loader.run([x])[0].numpy()
        return torch.cat([self.loader.run([row])[0] for row in x.split(1)]).numpy()


def content(skill) -> dict:
    """What decides a skill's compiled query: its payload, for a modulated skill without the
    obstacle centres (an input) but with the field's variance, α, radii and weights."""
    if skill.kind != "modulated":
        return skill.payload()
    f = skill.field
    return {"latent": skill.skill.payload(), "config": dataclasses.asdict(f.config), "alphas": list(f.alphas),
            "alpha_data": f.alpha_data, "radii": [o.radius for o in f.obstacles],
            "weights": [o.weight for o in f.obstacles], "position_start": f.position_start,
            "position_dim": f.position_dim, "variance": f.metric.variance.to_dict()}


def inputs(skill) -> np.ndarray:
    """The parity check's inputs (B, n_in): random states of the demonstrations' box grown by
    50% and every 25th demonstration sample; a modulated skill's with its own obstacle centres."""
    x = np.concatenate([parity_states(skill, STATES), *[p[::25] for p in skill.dataset.positions]])
    if skill.kind == "modulated":
        x = np.concatenate([x, np.broadcast_to(skill.field.centres().reshape(1, -1), (len(x), skill.obstacle_size))],
                           -1)
    return np.ascontiguousarray(x)


def eager_reference(skill, xo: np.ndarray) -> list[np.ndarray]:
    """The eager query in float64 at the parity inputs, as the compiled query's parts."""
    reference = skill.to(torch.float64)
    x = torch.from_numpy(xo[:, :skill.dim])
    with torch.no_grad():
        if skill.kind == "modulated":
            v, u, S = reference.query(x, skill.field.centres())
            return [v.numpy(), u.numpy(), S.numpy()]
        if skill.kind == "latent":
            v, u = reference.query(x)
            return [v.numpy(), u.numpy()]
        return [reference.field(x).numpy()]


def parity(query: CompiledQuery, xo: np.ndarray, reference: list[np.ndarray]) -> float:
    """The largest relative error of any part of the compiled output (``export.parity``)."""
    out, errors, start = query(xo), [], 0
    for part in reference:
        errors.append(relative_error(out[:, start:start + part.shape[1]], part))
        start += part.shape[1]
    return max(errors)


def load_package(path: Path):
    import torch._inductor  # a slow import, only when a compiled query is used

    return torch._inductor.aoti_load_package(str(path), run_single_threaded=True).loader


def is_cached(skill, cache: Cache | None = None) -> bool:
    """Whether the compile cache holds a package for ``skill``'s query (loading it still checks
    it); False for a skill whose query has no compiled form."""
    try:
        query_module(skill)
    except NCDSError:
        return False
    return (Cache() if cache is None else cache).lookup(entry_key(f"{skill.kind}-query", content(skill))) is not None


def compile_query(skill, *, tolerance: float = TOLERANCE, cache: Cache | None = None,
                  progress: bool = False) -> CompiledQuery:
    """The skill's compiled query (module docstring), from the cache when it holds a good one.

    Arguments:
        skill: A plain, latent or modulated skill (the tangential field is not compiled).
        tolerance: The largest relative error allowed against the eager float64 query.
        cache: Where packages are kept (default: ``Cache()``, ``cache.cache_folder()``).
        progress: A progress bar while compiling.
    """
    cache = Cache() if cache is None else cache
    module = query_module(skill)            # refuses what has no fixed graph, before any work
    key = entry_key(f"{skill.kind}-query", content(skill))
    xo = inputs(skill)
    reference = eager_reference(skill, xo)
    n_in = xo.shape[1]
    found = cache.lookup(key)
    if found is not None:
        try:
            query = CompiledQuery(load_package(found[0]), n_in, found[0], found[1])
            error = parity(query, xo, reference)
        except Exception:  # noqa: BLE001 - an entry that does not load is a stale one, whatever it says
            error = float("inf")
        if error <= tolerance:
            query.info = {**found[1], "parity": error, "loaded_from_cache": True}
            return query
        cache.discard(key)
    with tqdm(total=2, desc=f"compiling the {skill.kind} query", disable=not progress) as bar, \
            tempfile.TemporaryDirectory(prefix="ncds-compile-") as tmp:
        started = time.perf_counter()
        package = Path(tmp) / "query.pt2"
        try:
            compile_package(module, n_in, package, {"format": key["format"], "kind": key["kind"]})
        except Exception as exc:  # noqa: BLE001 - a failed trace or C++ compile is one line, whatever failed
            first = (str(exc).strip().splitlines() or [""])[0][:300]
            raise NCDSError(f"compiling the {skill.kind} skill's query with AOTInductor failed ({type(exc).__name__}: "
                            f"{first}); it needs a C++ compiler (g++); run without compiling") from None
        seconds = time.perf_counter() - started
        bar.update()
        error = parity(CompiledQuery(load_package(package), n_in, package, {}), xo, reference)
        if not error <= tolerance:
            raise NCDSError(f"the compiled {skill.kind} query differs from the eager one in float64 by {error:.3g} "
                            f"(relative, tolerance {tolerance:g}); run without compiling")
        info = {"parity": error, "parity_states": len(xo), "compile_seconds": seconds,
                "created": time.strftime("%Y-%m-%dT%H:%M:%S%z")}
        kept = cache.store(key, package, info)
        bar.update()
    return CompiledQuery(load_package(kept), n_in, kept, {**info, "loaded_from_cache": False})
