"""The impedance law's native library: built once into the compile cache, loaded from it after,
checked against the numpy law before use, and a library that cannot be built or that
disagrees never drives the arm (tests/test_speed_chain.py checks both laws against the
reference law)."""

import logging
import shutil
import subprocess
import sys

import numpy as np
import pytest

import ncds_drake.systems.controller as controller_module
from ncds_drake.compiled.cache import Cache
from ncds_drake.errors import NCDSError
from ncds_drake.export.source import compiler
from ncds_drake.systems import impedance_native
from ncds_drake.systems.controller import CartesianImpedanceController


@pytest.fixture(scope="module")
def plant(panda_plant):
    return panda_plant


@pytest.fixture
def cache(tmp_path, monkeypatch):
    monkeypatch.setenv("NCDS_DRAKE_CACHE", str(tmp_path / "cache"))
    monkeypatch.setattr(controller_module, "_WARNED", False)
    return Cache(tmp_path / "cache")


def test_built_once_then_loaded_from_the_cache(plant, cache):
    first = CartesianImpedanceController(plant)
    assert first.native and first._law.info["loaded_from_cache"] is False
    assert first._law.info["compile_seconds"] > 0 and first._law.info["parity"] <= controller_module.PARITY
    assert first._law.path.parent == cache.folder
    second = CartesianImpedanceController(plant)
    assert second._law.info["loaded_from_cache"] is True and second._law.path == first._law.path
    assert CartesianImpedanceController(plant, native=False).native is False


def test_without_a_compiler_the_numpy_law_runs_and_says_so(plant, cache, monkeypatch, caplog):
    monkeypatch.setenv("CXX", shutil.which("false"))
    with caplog.at_level(logging.WARNING, logger=controller_module.__name__):
        controller = CartesianImpedanceController(plant)
        CartesianImpedanceController(plant)
    assert controller.native is False
    warnings = [r for r in caplog.records if "numpy law" in r.getMessage()]
    assert len(warnings) == 1 and "building the native impedance law failed" in warnings[0].getMessage()
    with pytest.raises(NCDSError, match=r"native=True.*building the native impedance law failed"):
        CartesianImpedanceController(plant, native=True)
    with pytest.raises(NCDSError, match="native must be True, False or None"):
        CartesianImpedanceController(plant, native="yes")


def test_a_library_that_disagrees_is_refused_and_discarded(plant, cache, tmp_path):
    """A cached library built from a law with one sign flipped (the spring's) fails the parity
    check: refused, and its entry removed so the next process builds a good one."""
    source = impedance_native.SOURCE.read_text()
    wrong = source.replace("force[r] += k[r] * e[r];", "force[r] -= k[r] * e[r];")
    assert wrong != source
    (tmp_path / "wrong.cpp").write_text(wrong)
    library = tmp_path / "wrong.so"
    subprocess.run([compiler(), *impedance_native.FLAGS, str(tmp_path / "wrong.cpp"), "-o", str(library)], check=True)
    key = impedance_native.law_key()
    cache.store(key, library, {"compile_seconds": 0.0}, impedance_native.SUFFIX)
    with pytest.raises(NCDSError, match="differs from the numpy law"):
        CartesianImpedanceController(plant, native=True)
    assert cache.lookup(key, impedance_native.SUFFIX) is None
    # The next process builds a good one (this one has the wrong library loaded under that path).
    script = ("from pydrake.multibody.plant import MultibodyPlant\n"
              "from ncds_drake.systems.controller import CartesianImpedanceController\n"
              "from ncds_drake.systems.stations.panda import add_panda\n"
              "p = MultibodyPlant(1e-3); add_panda(p); p.Finalize()\n"
              "print(CartesianImpedanceController(p, native=True)._law.info['loaded_from_cache'])\n")
    run = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr[-2000:]
    assert run.stdout.strip() == "False" and cache.lookup(key, impedance_native.SUFFIX) is not None


def test_a_failing_law_raises_naming_the_failure(plant, cache):
    """A mass matrix that is not positive definite (a broken model) is an error, not a torque."""
    controller = CartesianImpedanceController(plant, native=True)
    law, nv = controller._law, plant.num_velocities()
    J, X = np.ones((6, nv)), np.eye(4)[:3]
    with pytest.raises(RuntimeError, match="the arm's mass matrix is not positive definite"):
        law(J, -np.eye(nv), np.zeros(nv), np.zeros(2 * nv), X, X, np.zeros(6))
