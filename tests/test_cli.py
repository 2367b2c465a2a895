"""The command line end to end on a small budget, and every bad input."""

import json
import subprocess
import sys

import pytest

from ncds_drake.cli import main

SMALL = ["--hidden", "16,16", "--epochs", "5", "--subsample", "20", "--quiet"]


def test_end_to_end(tmp_path, capsys):
    skill = tmp_path / "line.skill"
    assert main(["train", "--data", "lasa:Line", "--out", str(skill), *SMALL]) == 0
    assert skill.is_file()
    assert main(["evaluate", str(skill), "--json", str(tmp_path / "eval.json"), "--curves", "9", "--steps", "50"]) == 0
    result = json.loads((tmp_path / "eval.json").read_text())
    assert len(result["accuracy"]["paper_dtwd"]) == 7
    assert len(result["time_inside"]["per_curve"]) == 9
    assert main(["certify", str(skill), "--json", str(tmp_path / "cert.json"), "--grid", "10",
                 "--samples", "50"]) == 0
    cert = json.loads((tmp_path / "cert.json").read_text())
    assert cert["points"] == 150 and "verdict" in cert
    assert main(["plot", str(skill), "--out", str(tmp_path / "plots")]) == 0
    for name in ("field.png", "contraction.png", "loss.png"):
        assert (tmp_path / "plots" / name).stat().st_size > 1000
    assert main(["datasets"]) == 0
    out = capsys.readouterr().out
    assert "Multi_Models_1" in out and "paper 'DTWD'" in out


def test_stacked_training(tmp_path):
    skill = tmp_path / "s.skill"
    assert main(["train", "--data", "lasa:Line,Sine", "--out", str(skill), *SMALL]) == 0
    from ncds_drake.skills.plain import Skill
    assert Skill.load(skill).dim == 4


def _run(*args):
    return subprocess.run([sys.executable, "-m", "ncds_drake.cli", *args], capture_output=True, text=True)


def test_user_errors_are_one_line_without_traceback(tmp_path):
    r = _run("train", "--data", "lasa:Angel", "--out", str(tmp_path / "x.skill"))
    assert r.returncode == 1
    assert r.stderr.count("\n") == 1 and "Traceback" not in r.stderr
    assert "unknown LASA shape 'Angel'" in r.stderr and "Angle" in r.stderr
    assert not (tmp_path / "x.skill").exists()
    r = _run("evaluate", str(tmp_path / "missing.skill"))
    assert r.returncode == 1 and "no such skill file" in r.stderr and "Traceback" not in r.stderr
    r = _run("train", "--data", "lasa:Line", "--out", "x", "--frobnicate")
    assert r.returncode == 2 and "unrecognized arguments: --frobnicate" in r.stderr
    assert r.stderr.count("\n") == 1


@pytest.mark.parametrize("argv, match", [
    (["train", "--data", "lasa:Line", "--epsilon", "0"], "epsilon must be > 0"),
    (["train", "--data", "lasa:Line", "--epochs", "0"], "epochs must be a positive integer"),
    (["train", "--data", "lasa:Line", "--device", "cuda:7"], "no CUDA device"),
    (["train", "--data", "lasa:Line", "--integrator", "simpson"], "unknown integrator"),
    (["train", "--data", "csv:foo"], "unknown dataset"),
])
def test_bad_training_input(tmp_path, capsys, argv, match):
    out = tmp_path / "out.skill"
    assert main([*argv, "--out", str(out), "--quiet"]) == 1
    assert match in capsys.readouterr().err
    assert not out.exists()


def test_corrupt_skill_file(tmp_path, capsys):
    bad = tmp_path / "bad.skill"
    bad.write_text("garbage")
    assert main(["certify", str(bad)]) == 1
    assert "bad.skill: not a readable skill file" in capsys.readouterr().err


def test_failed_run_never_overwrites_a_good_skill(tmp_path, line_skill_file):
    good = tmp_path / "good.skill"
    good.write_bytes(line_skill_file.read_bytes())
    before = good.read_bytes()
    assert main(["train", "--data", "lasa:Line", "--out", str(good), *SMALL, "--lr", "1e12"]) == 1
    assert good.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["good.skill"]


def test_conditional_end_to_end(tmp_path, capsys):
    skill = tmp_path / "shape.skill"
    assert main(["train-conditional", "--data", "lasa-cond:shape", "--anchor", "pinned", "--out", str(skill),
                 *SMALL]) == 0
    assert main(["evaluate", str(skill), "--task", "1", "--json", str(tmp_path / "e.json"), "--curves", "4",
                 "--steps", "30"]) == 0
    assert json.loads((tmp_path / "e.json").read_text())["dim"] == 2
    assert main(["certify", str(skill), "--grid", "6", "--samples", "10"]) == 0
    assert main(["plot", str(skill), "--out", str(tmp_path / "p")]) == 0
    assert (tmp_path / "p" / "tasks.png").stat().st_size > 1000
    out = capsys.readouterr().out
    assert "task 0 (Angle)" in out and "task 1 (Line)" in out and "2 tasks, vector condition" in out


@pytest.mark.parametrize("argv, match", [
    (["train-conditional", "--data", "lasa-cond:nothing"], "unknown conditional dataset"),
    (["train-conditional", "--data", "lasa-cond:target", "--condition", "image"], "does not apply"),
    (["train-conditional", "--data", "lasa-cond:target", "--backbone", "small-cnn"], "label or image"),
    (["train-conditional", "--data", "lasa-cond:target", "--latent-dim", "1"], "latent space"),
])
def test_bad_conditional_input(tmp_path, capsys, argv, match):
    assert main([*argv, "--out", str(tmp_path / "x.skill"), *SMALL]) == 1
    assert match in capsys.readouterr().err
    assert not (tmp_path / "x.skill").exists()


def test_task_option_needs_a_conditional_skill(line_skill_file, capsys):
    assert main(["evaluate", str(line_skill_file), "--task", "0"]) == 1
    assert "--task is for task-conditional skills; this one is a plain skill" in capsys.readouterr().err


def test_simulate_vision_grasp(tmp_path, capsys):
    from ncds_drake.systems.stations.panda import models_dir
    skills = models_dir() / "skills"
    assert main(["simulate", "--scenario", "vision_grasp", "--skill", str(skills / "vision_grasp.skill"),
                 "--position", "1", "--duration", "1.0", "--json", str(tmp_path / "v.json")]) == 0
    r = json.loads((tmp_path / "v.json").read_text())
    assert r["position"] == 1 and r["predicted_at_start"] == 1
    assert "image → task 1" in capsys.readouterr().out


def test_certify_strict_exits_3_on_a_violation_and_0_on_a_clean_audit(line_skill, tmp_path, capsys):
    """``certify --strict`` is the CI gate: exit 3 when the realized field expands somewhere."""
    import torch

    expanding = line_skill.to(torch.float64)
    with torch.no_grad():
        for p in expanding.model.jacobian_net.parameters():
            p.mul_(3.0)
    path = expanding.save(tmp_path / "expanding.skill")
    assert main(["certify", str(path), "--grid", "15", "--samples", "100"]) == 0          # reported, not failed
    assert "NOT CONTRACTING" in capsys.readouterr().out
    assert main(["certify", str(path), "--grid", "15", "--samples", "100", "--strict"]) == 3
