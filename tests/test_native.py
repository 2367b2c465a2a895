"""The default plain skill compiled to a native library (``Skill.compile``, ``compiled.native``):
the same field as eager float64, built once per machine into the compile cache and checked on
every load, a bad cache entry rebuilt, other models refused, and the Drake system running it."""

import numpy as np
import pytest
import torch
from conftest import SKILLS
from pydrake.systems.analysis import Simulator

from ncds_drake.compiled import Cache
from ncds_drake.compiled.native import SUFFIX
from ncds_drake.errors import NCDSError
from ncds_drake.export.parity import parity_states, relative_error
from ncds_drake.skills import load_skill
from ncds_drake.systems.skill_system import skill_system


@pytest.fixture(scope="module")
def tiny(tiny_default, tmp_path_factory):
    return tiny_default.save(tmp_path_factory.mktemp("native") / "tiny.skill")


def test_the_compiled_field_is_the_eager_float64_field_and_is_cached(tiny, tmp_path):
    cache = Cache(tmp_path)
    skill = load_skill(tiny).compile(cache=cache)
    assert skill.compiled.info["loaded_from_cache"] is False
    states = parity_states(skill, seed=3)
    assert relative_error(skill.velocity(states), skill.to(torch.float64).velocity(states)) <= 1e-12
    assert skill.velocity(states[0]).shape == (2,)
    again = load_skill(tiny).compile(cache=cache)
    assert again.compiled.info["loaded_from_cache"] is True
    np.testing.assert_array_equal(again.velocity(states), skill.velocity(states))


def test_two_skills_in_one_process_keep_their_own_weights(tiny, tmp_path):
    """Two default skills' libraries loaded side by side each compute their own field (the
    header's constants, once GNU unique symbols, made every later library run the first's)."""
    cache = Cache(tmp_path)
    for skill in (load_skill(SKILLS / "angle.skill"), load_skill(tiny)):
        skill.compile(cache=cache)
        states = parity_states(skill, seed=1)
        assert relative_error(skill.velocity(states), skill.to(torch.float64).velocity(states)) <= 1e-12


def test_compiling_leaves_the_skill_as_it_was(tmp_path):
    """The header is written from a float64 copy: the skill's own tensors keep their dtype and
    values, so its eager (autograd) queries still run (the Jacobian)."""
    skill = load_skill(SKILLS / "angle.skill")
    tensors = lambda: [*skill.model.parameters(), *skill.model.buffers()]  # noqa: E731
    before = [t.detach().clone() for t in tensors()]
    skill.compile(cache=Cache(tmp_path))
    after = tensors()
    assert all(a.dtype == b.dtype and torch.equal(a, b) for a, b in zip(after, before))
    assert {t.dtype for t in after if t.is_floating_point()} == {torch.float32}
    assert skill.jacobian(skill.dataset.positions[0][0]).shape == (2, 2)


def test_a_bad_cache_entry_is_rebuilt(tiny, tmp_path):
    good, bad = tmp_path / "good", tmp_path / "bad"
    load_skill(tiny).compile(cache=Cache(good))
    (library,) = good.glob(f"*{SUFFIX}")
    bad.mkdir()
    (bad / library.name).write_bytes(b"not a shared object")       # the entry's record, a broken library
    (record,) = good.glob("*.json")
    (bad / record.name).write_text(record.read_text())
    rebuilt = load_skill(tiny).compile(cache=Cache(bad))
    assert rebuilt.compiled.info["loaded_from_cache"] is False
    assert rebuilt.compiled.info["parity"] <= 1e-12


def test_other_models_are_refused_clearly(line_skill, tmp_path):
    with pytest.raises(NCDSError, match=r"covers plain skills on the metric model with the coupling chart.*"
                                        r"run it without compiling \(compile: false\)"):
        line_skill.compile(cache=Cache(tmp_path))
    assert line_skill.compiled is None


def test_the_field_system_runs_the_compiled_field(tiny, tmp_path, monkeypatch):
    monkeypatch.setenv("NCDS_DRAKE_CACHE", str(tmp_path))
    skill = load_skill(tiny)
    system = skill_system(skill, 100.0, compile=True)
    assert skill.compiled is not None
    simulator = Simulator(system)
    context = simulator.get_mutable_context()
    x = skill.dataset.positions[0][10]
    system.GetInputPort("state").FixValue(context, x)
    simulator.AdvanceTo(0.02)
    expected = skill.to(torch.float64).velocity(x)
    np.testing.assert_allclose(system.GetOutputPort("velocity").Eval(context), expected, rtol=1e-12)


def test_compile_auto_runs_a_default_skill_natively_and_others_in_numpy(tiny, line_skill, pose_latent, tmp_path,
                                                                         monkeypatch):
    """A scenario's default ``compile: auto``: the default plain skill's native library, the
    numpy query of every other skill, and where no compiler builds it, numpy said once."""
    import logging

    import ncds_drake.systems.stations.chain as chain
    from ncds_drake.systems import load_scenario
    monkeypatch.setenv("NCDS_DRAKE_CACHE", str(tmp_path / "cache"))
    assert load_scenario("draw_lasa").compile == "auto"
    skill = load_skill(tiny)
    assert chain.compiled_query("auto", skill) and skill.compiled is not None
    assert not chain.compiled_query("auto", line_skill) and line_skill.compiled is None   # the NCDS model
    assert not chain.compiled_query("auto", pose_latent)           # AOTInductor only with compile: true
    assert not chain.compiled_query(False, load_skill(tiny))
    monkeypatch.setenv("CXX", "false")
    monkeypatch.setenv("NCDS_DRAKE_CACHE", str(tmp_path / "empty"))
    monkeypatch.setattr(chain, "_WARNED", False)
    records = []
    handler = logging.Handler()
    handler.emit = records.append
    chain.log.addHandler(handler)
    try:
        assert not chain.compiled_query("auto", load_skill(tiny))
        assert not chain.compiled_query("auto", load_skill(tiny))
    finally:
        chain.log.removeHandler(handler)
    assert len(records) == 1 and "numpy query (compile: auto)" in records[0].getMessage()


@pytest.mark.parametrize("value", ["yes", 1.5])
def test_compile_takes_true_false_or_auto(value):
    import dataclasses

    from ncds_drake.systems import load_scenario
    with pytest.raises(NCDSError, match="compile must be true, false or 'auto'"):
        dataclasses.replace(load_scenario("draw_lasa"), compile=value)


def test_compile_auto_takes_a_latent_package_only_from_the_cache(pose_latent, pose_modulated, tmp_path, monkeypatch):
    """A latent or modulated skill's AOTInductor package takes minutes to build, so ``auto``
    runs it only when the cache holds one (never among moving obstacles: it has no velocity
    input). An entry is faked here; loading it (and checking it) is the systems' job."""
    import ncds_drake.systems.stations.chain as chain
    from ncds_drake.compiled.cache import entry_key
    from ncds_drake.compiled.query import content, is_cached
    cache = Cache(tmp_path / "cache")
    monkeypatch.setenv("NCDS_DRAKE_CACHE", str(cache.folder))
    assert not chain.compiled_query("auto", pose_latent) and not chain.compiled_query("auto", pose_modulated)
    assert chain.compiled_query(True, pose_latent)
    package = tmp_path / "package.pt2"
    package.write_bytes(b"stand-in")
    for skill in (pose_latent, pose_modulated):
        cache.store(entry_key(f"{skill.kind}-query", content(skill)), package, {})
        assert is_cached(skill, cache)
    assert chain.compiled_query("auto", pose_latent) and chain.compiled_query("auto", pose_modulated)
    assert not chain.compiled_query("auto", pose_modulated, moving_obstacles=True)
    assert not chain.compiled_query(False, pose_latent)
