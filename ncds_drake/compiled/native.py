"""The default plain skill's query as a native library: the C++ header of ``export.source``
built into a shared object once per skill and machine, kept in the compile cache, called
through ctypes.

For the default model (``metric`` on the coupling chart) that is the whole field in C++
with fixed sizes (``export/source.py``): one 2-D query costs microseconds where the numpy
path pays a few dozen numpy calls. The library is built with ``-O3 -march=native`` (the
cache key holds the CPU), in seconds, and, loaded or fresh, is checked against the eager
float64 field on the parity inputs (``query.inputs``) before anything calls it; an entry
that fails is discarded and rebuilt, and a fresh build that fails is an NCDSError.
"""

import ctypes
import subprocess
import tempfile
import time
from pathlib import Path

import numpy as np
from tqdm import tqdm

from ncds_drake.compiled.cache import Cache, entry_key
from ncds_drake.compiled.query import TOLERANCE, eager_reference, inputs
from ncds_drake.errors import NCDSError
from ncds_drake.export.parity import relative_error
from ncds_drake.export.source import check_exportable, compiler, source_text

SUFFIX = ".so"
WRAPPER = """#include "field.hpp"
extern "C" __attribute__((visibility("default"))) int ncds_velocity(const double* x, double* xdot) {
  return ncds_drake_field::Velocity(x, xdot) ? 0 : 1;
}
"""
# Hidden visibility: every library keeps its own weights. The header's inline constants would
# otherwise be GNU unique symbols, which the dynamic linker binds to the first library loaded
# with them, so a second skill's library would run the first skill's weights.
FLAGS = ("-std=c++17", "-O3", "-march=native", "-shared", "-fPIC", "-fvisibility=hidden")


class NativeQuery:
    """x (B, D) float64 → ẋ (B, D), one library call per state; ``info`` says how it was made."""

    def __init__(self, path: Path, dim: int, info: dict):
        self.path, self.dim, self.info = path, dim, info
        self._library = ctypes.CDLL(str(path))
        self._velocity = self._library.ncds_velocity
        self._velocity.argtypes = [ctypes.c_void_p, ctypes.c_void_p]
        self._velocity.restype = ctypes.c_int

    def __call__(self, x: np.ndarray) -> np.ndarray:
        x = np.ascontiguousarray(x, dtype=np.float64)
        out = np.empty_like(x)
        if len(x) == 1:                     # the Drake system's case: skip the loop
            self._velocity(x.ctypes.data, out.ctypes.data)
            return out
        for row, result in zip(x, out):
            self._velocity(row.ctypes.data, result.ctypes.data)
        return out


def build(skill, folder: Path) -> Path:
    (folder / "field.hpp").write_text(source_text(skill, "field.hpp"))
    (folder / "wrapper.cpp").write_text(WRAPPER)
    library = folder / f"field{SUFFIX}"
    run = subprocess.run([compiler(), *FLAGS, str(folder / "wrapper.cpp"), "-o", str(library)], capture_output=True,
                         text=True, timeout=600)
    if run.returncode != 0:
        raise NCDSError(f"building the skill's native query failed: {run.stderr.strip()[:300]}; run without compiling")
    return library


def native_query(skill, *, tolerance: float = TOLERANCE, cache: Cache | None = None,
                 progress: bool = False) -> NativeQuery:
    """The checked native query of a default plain skill (module docstring), from the cache
    when it holds a good one."""
    try:
        check_exportable(skill)
    except NCDSError:
        model = type(getattr(skill, "model", None)).__name__
        raise NCDSError(f"a compiled (native) query covers plain skills on the metric model with the coupling chart, "
                        f"the default; this is a {skill.kind} skill ({model}): run it without compiling "
                        "(compile: false)") from None
    cache = Cache() if cache is None else cache
    key = entry_key("plain-native", {"skill": skill.payload(), "flags": list(FLAGS)})
    x = inputs(skill)
    reference = eager_reference(skill, x)[0]
    found = cache.lookup(key, SUFFIX)
    if found is not None:
        try:
            query = NativeQuery(found[0], skill.dim, found[1])
            error = relative_error(query(x), reference)
        except OSError:                 # a library that does not load is a stale entry
            error = float("inf")
        if error <= tolerance:
            query.info = {**found[1], "parity": error, "loaded_from_cache": True}
            return query
        cache.discard(key, SUFFIX)
    with tqdm(total=1, desc="building the native query", disable=not progress) as bar, \
            tempfile.TemporaryDirectory(prefix="ncds-native-") as tmp:
        started = time.perf_counter()
        library = build(skill, Path(tmp))
        seconds = time.perf_counter() - started
        error = relative_error(NativeQuery(library, skill.dim, {})(x), reference)
        if not error <= tolerance:
            raise NCDSError(f"the native query differs from the eager one in float64 by {error:.3g} (relative, "
                            f"tolerance {tolerance:g}); run without compiling")
        info = {"parity": error, "parity_states": len(x), "compile_seconds": seconds,
                "created": time.strftime("%Y-%m-%dT%H:%M:%S%z")}
        kept = cache.store(key, library, info, SUFFIX)
        bar.update()
    return NativeQuery(kept, skill.dim, {**info, "loaded_from_cache": False})
