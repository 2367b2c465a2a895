"""The Cartesian impedance law as a native library: ``impedance_law.cpp`` built once per
machine into the compile cache (``ncds_drake.compiled.cache``, about a second with g++),
loaded through ctypes.

The controller's numpy law costs about 0.1 ms per 1 kHz step in numpy and LAPACK calls;
the library computes the same law after Drake's kinematics in a few microseconds
(docs/benchmarks/profile.md). ``CartesianImpedanceController`` checks a library against its
numpy law on its parity states before using it, every time it loads one; the library holds
no gains (they are the call's ``params``), so one entry serves every controller.
"""

import ctypes
import subprocess
import tempfile
import time
from pathlib import Path

import numpy as np

from ncds_drake.compiled.cache import Cache, entry_key
from ncds_drake.errors import NCDSError
from ncds_drake.export.source import compiler

SOURCE = Path(__file__).with_name("impedance_law.cpp")
SUFFIX = ".so"
FLAGS = ("-std=c++17", "-O2", "-shared", "-fPIC")
ERRORS = {1: "J Jᵀ + δI is not positive definite", 2: "the arm's mass matrix is not positive definite",
          3: "an eigendecomposition did not converge"}
BAD_INPUT = 4       # the library's code for an input it refuses (the caller finds which port)


class NativeLaw:
    """τ and the [scaled, floored] flags from Drake's J (6 × nv), M, gravity forces, the state,
    X_WE and X_des (3 × 4) and V_des (``impedance_law.cpp``'s call), which checks the inputs and
    holds V_des to the Cartesian limits first. The inputs are copied into buffers allocated
    once, so the call passes fixed pointers."""

    def __init__(self, path: Path, params: np.ndarray, dims: tuple[int, int, int], pd_gain: np.ndarray,
                 pd_offset: np.ndarray, driven: np.ndarray, info: dict):
        nq, nv, _ = dims
        self.path, self.info = path, info
        self._function = ctypes.CDLL(str(path)).ncds_impedance_tau
        self._function.argtypes = [ctypes.c_void_p] * 14
        self._function.restype = ctypes.c_int
        self._params = np.ascontiguousarray(params, dtype=np.float64)
        self._dims = np.array(dims, dtype=np.intc)
        self._pd_gain = np.ascontiguousarray(pd_gain, dtype=np.float64)
        self._pd_offset = np.ascontiguousarray(pd_offset, dtype=np.float64)
        self._driven = np.ascontiguousarray(driven, dtype=np.float64)
        self._J, self._M, self._gravity = np.zeros((6, nv)), np.zeros((nv, nv)), np.zeros(nv)
        self._x, self._X_WE, self._X_des, self._V = np.zeros(nq + nv), np.zeros((3, 4)), np.zeros((3, 4)), np.zeros(6)
        self._tau, self._flags = np.zeros(nv), np.zeros(3, dtype=np.intc)
        self.floored = False              # whether the last call took the floored route
        self._pointers = [a.ctypes.data for a in (
            self._params, self._dims, self._J, self._M, self._gravity, self._x, self._X_WE, self._X_des, self._V,
            self._pd_gain, self._pd_offset, self._driven, self._tau, self._flags)]

    def __call__(self, J, M, gravity, x, X_WE, X_des, V_des) -> tuple[np.ndarray, bool, bool] | None:
        """(τ, scaled to the Cartesian or the joints' limits, floored); None for a bad input (a
        state or X_des not finite, V_des beyond the fault bound: nothing computed);
        RuntimeError when the law fails."""
        self._J[:] = J
        self._M[:] = M
        self._gravity[:] = gravity
        self._x[:] = x
        self._X_WE[:] = X_WE
        self._X_des[:] = X_des
        self._V[:] = V_des
        code = self._function(*self._pointers)
        if code == BAD_INPUT:
            return None
        if code != 0:
            raise RuntimeError(f"the native impedance law failed: {ERRORS.get(code, f'code {code}')}")
        self.floored = bool(self._flags[1])
        return self._tau.copy(), bool(self._flags[0] or self._flags[2]), self.floored


def law_key() -> dict:
    """The cache key: the source and the flags it is built with (and the CPU, torch, version)."""
    return entry_key("impedance-law", {"source": SOURCE.read_text(), "flags": list(FLAGS)})


def build(folder: Path) -> Path:
    library = folder / f"impedance_law{SUFFIX}"
    try:
        run = subprocess.run([compiler(), *FLAGS, str(SOURCE), "-o", str(library)], capture_output=True, text=True,
                             timeout=300)
    except (OSError, subprocess.SubprocessError) as exc:
        raise NCDSError(f"building the native impedance law failed: {exc}") from None
    if run.returncode != 0:
        raise NCDSError(f"building the native impedance law failed: {run.stderr.strip()[:300]}")
    return library


def library_path(cache: Cache | None = None) -> tuple[Path, dict]:
    """The built library and its record: from the cache, else built now and kept there.
    NCDSError when no C++ compiler builds it."""
    cache = Cache() if cache is None else cache
    key = law_key()
    found = cache.lookup(key, SUFFIX)
    if found is not None:
        return found[0], {**found[1], "loaded_from_cache": True}
    with tempfile.TemporaryDirectory(prefix="ncds-impedance-") as tmp:
        started = time.perf_counter()
        library = build(Path(tmp))
        info = {"compile_seconds": time.perf_counter() - started, "created": time.strftime("%Y-%m-%dT%H:%M:%S%z")}
        return cache.store(key, library, info, SUFFIX), {**info, "loaded_from_cache": False}


def discard(path: Path, cache: Cache | None = None) -> None:
    """Remove the cache's entry for the library (one that failed its parity check)."""
    cache = Cache() if cache is None else cache
    key = law_key()
    if cache.paths(key, SUFFIX)[0] == path:
        cache.discard(key, SUFFIX)
