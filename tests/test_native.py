"""The default plain skill compiled to a native library (``Skill.compile``, ``compiled.native``):
the same field as eager float64, built once per machine into the compile cache and checked on
every load, a bad cache entry rebuilt, other models refused, and the Drake system running it."""

import numpy as np
import pytest
import torch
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
