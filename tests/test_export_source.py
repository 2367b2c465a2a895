"""Export as C++ source (``ncds-drake export SKILL --out field.hpp``): the generated header,
compiled here, is the skill's field on fresh states, the example program follows it, and
what cannot be exported (or checked) is refused with nothing written."""

import json
import subprocess
from pathlib import Path

import numpy as np
import pytest
import torch
from conftest import cli_export

from ncds_drake.cli import main
from ncds_drake.errors import NCDSError
from ncds_drake.export import source
from ncds_drake.export.parity import parity_states, relative_error
from ncds_drake.export.source import compiled_velocity, export_source

ROOT = Path(__file__).resolve().parent.parent
STEPS = 600


@pytest.fixture(scope="module")
def tiny(tiny_default):
    return tiny_default


@pytest.fixture(scope="module")
def header(tiny, tmp_path_factory):
    _, path, code, printed = cli_export(tiny, tmp_path_factory.mktemp("source"), "field.hpp")
    assert code == 0
    assert "C++17 header, no dependencies" in printed and "parity" in printed
    return path


def test_the_header_is_the_skills_field_on_fresh_states(tiny, header, tmp_path):
    states = parity_states(tiny, seed=7)
    velocity = compiled_velocity(header.read_text(), states, tmp_path)
    assert relative_error(velocity, tiny.to(torch.float64).velocity(states)) <= 1e-12
    text = header.read_text()
    assert "kind plain, model metric (coupling chart), D = 2, units mm" in text and "#include <cmath>" in text
    assert text.count("#include") == 1                       # nothing but the standard library


def test_the_example_program_follows_the_field(tiny, header, tmp_path):
    binary = tmp_path / "field_source"
    build = subprocess.run(["g++", "-std=c++17", "-O2", f"-I{header.parent}", str(ROOT / "examples" / "field_source.cpp"),
                            "-o", str(binary)], capture_output=True, text=True, timeout=600)
    assert build.returncode == 0, build.stderr[-2000:]
    run = subprocess.run([str(binary), str(STEPS)], capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr
    end = np.array(json.loads(run.stdout.split(" end at ")[1].split("]")[0] + "]"))
    curve = tiny.to(torch.float64).rollout(tiny.dataset.positions[0][0], STEPS, dt=tiny.dataset.dt)
    np.testing.assert_allclose(end, curve[-1], rtol=1e-9)
    assert "one query: median" in run.stdout


def test_other_skills_are_refused_by_name(bundled, tmp_path):
    out = tmp_path / "pose.hpp"
    with pytest.raises(NCDSError, match="covers plain skills on the metric model with the coupling chart .* this is a "
                                        "latent skill.*export it as a .pt2 package"):
        export_source(bundled["pose"], out)
    assert not out.exists()
    code = main(["export", str(ROOT / "models" / "skills" / "pose.skill"), "--out", str(out)])
    assert code == 1 and not out.exists()


def test_a_failed_parity_check_leaves_the_old_file(tiny, header, tmp_path, monkeypatch):
    out = tmp_path / "kept.hpp"
    out.write_text("// a good header from before\n")
    monkeypatch.setattr(source, "reference_velocity", lambda skill, states: 1.01 * skill.velocity(states))
    with pytest.raises(NCDSError, match=r"differs from the skill by 9\.\d+e-03 .* nothing written"):
        export_source(tiny, out)
    assert out.read_text() == "// a good header from before\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["kept.hpp"]


def test_without_a_compiler_it_says_so(tiny, tmp_path, monkeypatch):
    monkeypatch.setenv("CXX", "no-such-compiler")
    monkeypatch.setattr(source.shutil, "which", lambda name: None)
    with pytest.raises(NCDSError, match=r"needs a C\+\+17 compiler: set \$CXX or install g\+\+ or clang\+\+"):
        export_source(tiny, tmp_path / "f.hpp")
    assert not (tmp_path / "f.hpp").exists()
