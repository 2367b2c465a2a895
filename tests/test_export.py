"""Export for a real-time controller: AOTInductor packages of real skills, checked against the
skills on 1000 random states, and every bad file and unsupported kind refused clearly."""

import dataclasses
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from conftest import SKILLS, SMALL_TRAIN, cli_export

from ncds_drake.cli import main
from ncds_drake.errors import NCDSError
from ncds_drake.export import FORMAT, VERSION, ExportFileError, export_skill, load_exported
from ncds_drake.export.graph import field_module, solve
from ncds_drake.export.package import with_metadata
from ncds_drake.export.parity import parity_states, relative_error
from ncds_drake.fields.build import build_field
from ncds_drake.fields.config import default_config
from ncds_drake.files import atomic_write
from ncds_drake.safety.field import SafetyField
from ncds_drake.safety.riemann import GaussianObstacle
from ncds_drake.skills import ModulatedSkill, Skill, load_skill
from ncds_drake.training.loop import TrainConfig
from ncds_drake.training.plain import train_skill
from ncds_drake.version import __version__

ROOT = Path(__file__).resolve().parent.parent
STEPS = 600    # RK4 steps of the examples' integration


@pytest.fixture(scope="module")
def tiny(tiny_default):
    return tiny_default


@pytest.fixture(scope="module")
def tiny_export(tiny, tmp_path_factory):
    """The tiny skill exported through the command line: (skill file, package, exit code, stdout)."""
    return cli_export(tiny, tmp_path_factory.mktemp("export"), "tiny.pt2", "--quiet")


def check_parity(exported, skill, seed: int = 1) -> float:
    """The exported velocity against ``skill.velocity`` on 1000 fresh random states (≤ 1e-5 relative)."""
    states = parity_states(skill, seed=seed)
    error = relative_error(exported.velocity(states), skill.velocity(states))
    assert error <= 1e-5, error
    return error


def final_state(stdout: str) -> np.ndarray:
    """The state an example's integration ended at ("… end at [x, y], …")."""
    return np.array(json.loads(stdout.split(" end at ")[1].split("]")[0] + "]"))


def test_the_command_line_exports_the_default_skill(tiny_export):
    _, out, code, printed = tiny_export
    assert code == 0 and out.is_file()
    assert printed.count("\n") == 1 and f"-> {out}" in printed and "parity" in printed


def test_the_exported_field_matches_the_skill_on_1000_states(tiny, tiny_export):
    exported = load_exported(tiny_export[1])
    check_parity(exported, tiny)
    x = tiny.dataset.positions[0][0]
    assert exported.velocity(x).shape == (2,)
    np.testing.assert_allclose(exported.velocity(x), tiny.velocity(x), rtol=1e-6)
    np.testing.assert_allclose(exported.velocity(tiny.target), 0.0, atol=1e-9)   # the equilibrium survives


def test_the_metadata_says_what_the_file_is(tiny, tiny_export):
    m = load_exported(tiny_export[1]).metadata
    assert (m["format"], m["format_version"], m["kind"], m["dtype"]) == (FORMAT, str(VERSION), "plain", "float64")
    assert (m["dim"], m["units"], m["model"], m["ncds_drake_version"]) == ("2", "mm", "metric (coupling chart)",
                                                                          __version__)
    np.testing.assert_allclose(json.loads(m["target"]), tiny.target)
    np.testing.assert_allclose(json.loads(m["start"]), tiny.dataset.positions[0][0])
    assert float(m["dt"]) == pytest.approx(tiny.dataset.dt) and int(m["parity_states"]) == 1000
    assert float(m["parity"]) <= 1e-5


def test_bad_states_are_refused(tiny_export):
    exported = load_exported(tiny_export[1])
    with pytest.raises(NCDSError, match=r"dimension D=2"):
        exported.velocity(np.zeros(3))
    with pytest.raises(NCDSError, match="NaN or inf"):
        exported.velocity([np.nan, 0.0])


def test_a_file_of_another_format_version_is_refused(tiny_export, tmp_path):
    other = atomic_write(tmp_path / "v2.pt2", with_metadata(tiny_export[1], {"format_version": "2"}), binary=True)
    with pytest.raises(ExportFileError, match=r"format version '2'.*reads version 1: export the skill again"):
        load_exported(other)


def test_truncated_foreign_and_missing_files_are_refused(tiny_export, tmp_path):
    data = tiny_export[1].read_bytes()
    (tmp_path / "cut.pt2").write_bytes(data[:len(data) // 2])
    with pytest.raises(ExportFileError, match="truncated, corrupt"):
        load_exported(tmp_path / "cut.pt2")
    (tmp_path / "flipped.pt2").write_bytes(data[:1000] + bytes([data[1000] ^ 0xFF]) + data[1001:])
    with pytest.raises(ExportFileError, match="truncated, corrupt"):
        load_exported(tmp_path / "flipped.pt2")
    with pytest.raises(ExportFileError, match="not an ncds-drake exported field"):
        load_exported(SKILLS / "angle.skill")          # a zip archive too, but a skill file
    (tmp_path / "notes.pt2").write_text("hello")
    with pytest.raises(ExportFileError, match="not a readable exported field"):
        load_exported(tmp_path / "notes.pt2")
    with pytest.raises(ExportFileError, match="no such exported field file"):
        load_exported(tmp_path / "missing.pt2")


def test_a_failed_parity_check_writes_nothing(tiny, tiny_export, tmp_path, monkeypatch):
    """The check and the write run for real on the tiny skill's package; only its compilation is
    taken from the fixture (the same skill), to keep the test quick."""
    monkeypatch.setattr("ncds_drake.export.package.compile_package",
                        lambda module, dim, path, metadata: Path(path).write_bytes(tiny_export[1].read_bytes()))
    out = tmp_path / "field.pt2"
    out.write_bytes(b"a good file")
    with pytest.raises(NCDSError, match=r"differs from the skill by \S+ \(relative.*nothing was written"):
        export_skill(tiny, out, tolerance=5e-324)     # float64 round-off alone exceeds it
    assert out.read_bytes() == b"a good file"
    assert [p.name for p in tmp_path.iterdir()] == ["field.pt2"]
    other = load_skill(SKILLS / "angle.skill")       # another skill's field in the package: far off
    with pytest.raises(NCDSError, match=r"differs from the skill by \d"):
        export_skill(other, out)
    assert out.read_bytes() == b"a good file"


def test_a_failed_compile_is_one_clear_error(tiny, tmp_path, monkeypatch):
    def no_compiler(module, dim, path, metadata):
        raise RuntimeError("Failed to find C++ compiler. Please specify via CXX environment variable.\ndetails")
    monkeypatch.setattr("ncds_drake.export.package.compile_package", no_compiler)
    with pytest.raises(NCDSError, match=r"failed \(RuntimeError: Failed to find C\+\+ compiler\. .*\); it needs"):
        export_skill(tiny, tmp_path / "x.pt2")
    assert not any(tmp_path.iterdir())


def test_kinds_without_a_fixed_graph_are_refused_by_name(line_skill, bundled, tmp_path):
    dopri = Skill(build_field(dataclasses.replace(line_skill.config, integrator="dopri5")), line_skill.scaling,
                  line_skill.dataset, line_skill.metadata)
    dopri.model.load_state_dict(line_skill.model.state_dict())
    pose = bundled["pose"]
    demo = pose.dataset.positions[0]
    modulated = ModulatedSkill(SafetyField(pose, [GaussianObstacle(tuple(demo[len(demo) // 2, :3]), 0.02)]))
    conditional = bundled["lasa_shape"]
    cases = [(dopri, "odeint"), (modulated, "modulated skill"), (conditional, "conditional skill"),
             (conditional.bind(conditional.condition_of(0)), "task of a conditional skill")]
    for skill, name in cases:
        with pytest.raises(NCDSError, match=name):
            export_skill(skill, tmp_path / "x.pt2")
    assert not any(tmp_path.iterdir())


def test_command_line_errors_are_one_line(tmp_path, capsys):
    out = tmp_path / "x.pt2"
    for argv, match in [([str(SKILLS / "lasa_shape.skill")], "conditional skill cannot be exported"),
                        ([str(tmp_path / "none.skill")], "no such skill file"),
                        ([str(SKILLS / "angle.skill"), "--tolerance", "-1"], "tolerance must be a positive")]:
        assert main(["export", *argv, "--out", str(out), "--quiet"]) == 1
        err = capsys.readouterr().err
        assert err.startswith("ncds-drake export: error:") and err.count("\n") == 1 and match in err
    assert not out.exists()


@pytest.mark.parametrize("model", ["potential", "mlp", "node", "ncds"])
def test_the_traced_form_of_each_model_is_the_skills_field(model, line_data):
    """The form torch.export traces (graph.py) against the skill in float64, before any compiling."""
    options = dict(model=model, hidden=(16, 16), **({"jacobian": "asymmetric", "regulariser": "state-dependent"}
                                                    if model == "ncds" else {}))
    skill = train_skill(line_data, default_config(line_data, **options), TrainConfig(**{**SMALL_TRAIN, "epochs": 6}))
    states = parity_states(skill)
    with torch.no_grad():
        traced = field_module(skill)(torch.as_tensor(states)).numpy()
    assert relative_error(traced, skill.to(torch.float64).velocity(states)) <= 1e-10


@pytest.mark.parametrize("name", ["angle", "pose", "reach", "panda_v"])
def test_the_traced_form_of_each_bundled_skill_is_its_field(name, bundled):
    skill = bundled[name]
    states = parity_states(skill, count=200)
    with torch.no_grad():
        traced = field_module(skill)(torch.as_tensor(states)).numpy()
    assert relative_error(traced, skill.to(torch.float64).velocity(states)) <= 1e-10


def test_the_written_out_solve_pivots():
    A = torch.tensor([[[0.0, 2.0, 1.0], [1e-12, 1.0, 0.0], [3.0, 0.0, 1.0]]], dtype=torch.float64)
    b = torch.tensor([[1.0, 2.0, 3.0]], dtype=torch.float64)
    np.testing.assert_allclose(solve(A, b).numpy(), torch.linalg.solve(A, b).numpy(), rtol=1e-12)
    g = torch.Generator().manual_seed(0)
    A, b = (torch.randn(*shape, dtype=torch.float64, generator=g) for shape in ((100, 4, 4), (100, 4)))
    np.testing.assert_allclose(solve(A, b).numpy(), torch.linalg.solve(A, b).numpy(), rtol=1e-8, atol=1e-10)


def test_relative_error_floors_the_equilibrium_and_sees_nan():
    reference = np.array([[3.0, 4.0], [0.0, 0.0], [6.0, 8.0]])          # speeds 5, 0, 10; median 5
    assert relative_error(reference + [[0.0, 5e-6], [0.0, 0.0], [0.0, 0.0]], reference) == pytest.approx(1e-6)
    assert relative_error(reference + [[0.0, 0.0], [0.0, 5e-8], [0.0, 0.0]], reference) == pytest.approx(1e-5)
    assert relative_error(reference + [[0.0, np.nan], [0.0, 0.0], [0.0, 0.0]], reference) == float("inf")


def test_the_python_example_follows_the_field_without_ncds_drake(tiny, tiny_export):
    example = ROOT / "examples" / "exported_field.py"
    code = (f"import runpy, sys\nsys.argv = ['exported_field.py', {str(tiny_export[1])!r}, '--steps', '{STEPS}']\n"
            f"try:\n    runpy.run_path({str(example)!r}, run_name='__main__')\n"
            "except SystemExit as stop:\n    assert not stop.code, stop.code\n"
            "print('ncds_drake imported:', any(m.startswith('ncds_drake') for m in sys.modules))")
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr
    assert "ncds_drake imported: False" in run.stdout
    start = tiny.dataset.positions[0][0]      # the skill's own RK4 curve, at the same step
    curve = tiny.to(torch.float64).rollout(start, STEPS, dt=tiny.dataset.dt)
    np.testing.assert_allclose(final_state(run.stdout), curve[-1], rtol=1e-6)


@pytest.mark.slow
@pytest.mark.compile
def test_the_bundled_angle_skill_exports_with_parity(bundled, tmp_path):
    skill = bundled["angle"]
    check_parity(export_skill(skill, tmp_path / "angle.pt2"), skill)


@pytest.mark.slow
@pytest.mark.compile
def test_a_latent_skill_exports_its_decoded_field(pose_latent, tmp_path):
    """Parity with the skill in float64: its float32 query differs from itself in float64 by
    more than 1e-5 through the spline chart's inverse (round-off, printed for the record)."""
    exported = export_skill(pose_latent, tmp_path / "pose.pt2")
    assert exported.metadata["kind"] == "latent" and exported.dim == 6
    check_parity(exported, pose_latent.to(torch.float64))
    states = parity_states(pose_latent, seed=1)
    print("float32 query vs float64:", relative_error(pose_latent.velocity(states),
                                                      pose_latent.to(torch.float64).velocity(states)))
    outside = pose_latent.target.copy()
    outside[3:] = [3.2, 0.0, 0.0]                      # a rotation vector beyond the first cover
    with pytest.raises(NCDSError, match="not finite"):
        exported.velocity(outside)


@pytest.mark.slow
def test_the_cpp_example_builds_and_follows_the_field(tiny, tiny_export, tmp_path):
    torch_dir = Path(torch.__file__).parent
    binary = tmp_path / "exported_field"
    build = subprocess.run(["g++", "-std=c++20", "-O2", str(ROOT / "examples" / "exported_field.cpp"), "-o", str(binary),
                            f"-I{torch_dir / 'include'}", f"-L{torch_dir / 'lib'}", "-ltorch", "-ltorch_cpu", "-lc10",
                            f"-Wl,-rpath,{torch_dir / 'lib'}"], capture_output=True, text=True, timeout=600)
    assert build.returncode == 0, build.stderr[-2000:]
    run = subprocess.run([str(binary), str(tiny_export[1]), str(STEPS)], capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr
    start = tiny.dataset.positions[0][0]
    curve = tiny.to(torch.float64).rollout(start, STEPS, dt=tiny.dataset.dt)
    np.testing.assert_allclose(final_state(run.stdout), curve[-1], rtol=1e-6)
    other = atomic_write(tmp_path / "v2.pt2", with_metadata(tiny_export[1], {"format_version": "2"}), binary=True)
    refused = subprocess.run([str(binary), str(other)], capture_output=True, text=True, timeout=300)
    assert refused.returncode == 1 and "format version 2" in refused.stderr
