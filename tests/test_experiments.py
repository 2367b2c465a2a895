"""Experiments: every quick run completes and writes its table; backends; bad input."""

import importlib.util
import json

import pytest

from ncds_drake.errors import NCDSError
from ncds_drake.experiments import EXPERIMENTS, run_experiment
from ncds_drake.experiments.backend import run_tasks

# The quick runs of the long sweeps take 10–100 s each here: they run in the slow suite.
SLOW = {"certified", "ablations", "accuracy", "lasa-contraction", "symmetry", "latent-accuracy"}


@pytest.mark.parametrize("name", [pytest.param(n, marks=pytest.mark.slow) if n in SLOW else n for n in sorted(EXPERIMENTS)])
def test_quick_run_writes_its_report(name, tmp_path):
    path = run_experiment(name, tmp_path / name, quick=True)
    text = path.read_text()
    assert text.startswith("# ") and "| " in text and "paper" in text
    results = json.loads((tmp_path / name / "results.json").read_text())
    assert results and all(r["quick"] for r in results)
    for r in results:
        if r["variant"] == "timing":
            assert r["eager_ms"] > 0
        else:     # the audit of the realized field (of the latent field for a latent skill)
            fraction = r["latent_violation_fraction" if r["latent_dim"] else "realized_violation_fraction"]
            largest = r["latent_audit_max_eigenvalue" if r["latent_dim"] else "audit_max_eigenvalue"]
            assert (fraction == 0.0) == (largest < 0.0)       # no violation exactly when λmax < 0
            if r["model"].get("model") in ("metric", "potential"):   # certified by construction
                assert fraction == 0.0


def test_local_pool_runs_tasks_in_processes():
    assert run_tasks(abs, [-1, -2, 3], backend="local", workers=2, progress=False) == [1, 2, 3]


@pytest.mark.skipif(importlib.util.find_spec("ray") is None, reason="Ray is not installed (pip install ray)")
def test_a_ray_sweep_gives_the_local_results(tmp_path):
    """The quick regularisation sweep (4 trainings, seed 0) on a local Ray instance of 2 CPUs
    and on the local pool of 2 processes: the same results, figure for figure, but run times."""
    import ray

    run_experiment("regularisation", tmp_path / "local", quick=True, backend="local", workers=2)
    try:
        run_experiment("regularisation", tmp_path / "ray", quick=True, backend="ray", workers=2)
        assert ray.cluster_resources()["CPU"] == 2
    finally:
        ray.shutdown()

    def figures(folder):
        results = json.loads((tmp_path / folder / "results.json").read_text())
        return [{k: v for k, v in r.items() if not k.endswith("seconds")} for r in results]
    local, on_ray = figures("local"), figures("ray")
    assert len(local) == 4 and on_ray == local


def test_bad_input(tmp_path):
    with pytest.raises(NCDSError, match="unknown experiment 'accurcy'.*regularisation"):
        run_experiment("accurcy", tmp_path)
    with pytest.raises(NCDSError, match="unknown backend"):
        run_tasks(abs, [1], backend="slurm")
    if importlib.util.find_spec("ray") is None:
        with pytest.raises(NCDSError, match="pip install"):
            run_tasks(abs, [1], backend="ray")
