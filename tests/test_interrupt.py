"""Interrupted and concurrent work, and outputs refused before the work starts.

The real ``ncds-drake`` command runs in a subprocess; a signal is sent once its work is
visibly under way (its progress bar or a line of its output, waited for without a time
limit of its own), and it must end within STOP_S of the signal, with one line, no partial
output and a good file at its ``--out`` untouched. The bound is on the implementation (it
stops in well under a second); the poll for the exit itself is generous.
"""

import dataclasses
import json
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
import torch
from conftest import SKILLS, SMALL_TRAIN

from ncds_drake.cli import main
from ncds_drake.experiments import EXPERIMENTS, run_experiment
from ncds_drake.experiments.run import run_task
from ncds_drake.fields.config import FieldConfig
from ncds_drake.skills import load_skill
from ncds_drake.skills.base import package_versions, read_skill_file
from ncds_drake.training.loop import TrainConfig
from ncds_drake.training.plain import train_skill

STOP_S = 2.0                  # a stopped command must have exited this long after the signal
STARTUP_S = 600.0             # how long a command may take to show that its work started (a busy machine)
FOREVER = ["--epochs", "100000", "--patience", "100000", "--hidden", "16,16", "--subsample", "20"]


class Command:
    """``ncds-drake ARGS`` in a subprocess, its stdout and stderr collected as they come."""

    def __init__(self, *args, cwd=None):
        self.process = subprocess.Popen([sys.executable, "-m", "ncds_drake.cli", *map(str, args)], cwd=cwd,
                                        stdout=subprocess.PIPE, stderr=subprocess.PIPE)
        self.out, self.err, self.changed = b"", b"", threading.Condition()
        self.readers = [threading.Thread(target=self.collect, args=(stream, name), daemon=True)
                        for stream, name in ((self.process.stdout, "out"), (self.process.stderr, "err"))]
        for reader in self.readers:
            reader.start()

    def collect(self, stream, name: str) -> None:
        while chunk := stream.read1(4096):
            with self.changed:
                setattr(self, name, getattr(self, name) + chunk)
                self.changed.notify_all()
        with self.changed:
            self.changed.notify_all()

    def wait_for(self, text: str) -> None:
        """Until ``text`` (a regular expression) appears in stdout or stderr (the process must still run)."""
        pattern = re.compile(text.encode())
        with self.changed:
            shown = self.changed.wait_for(lambda: pattern.search(self.out + self.err) is not None or
                                          self.process.poll() is not None, timeout=STARTUP_S)
        assert shown and self.process.poll() is None, f"{text!r} never appeared: {self.text()}"

    def stop(self, signum: int) -> float:
        """Send ``signum``; the seconds until the process had exited."""
        start = time.monotonic()
        self.process.send_signal(signum)
        self.process.wait(timeout=60)
        elapsed = time.monotonic() - start
        self.finish()
        return elapsed

    def finish(self, timeout: float = STARTUP_S) -> int:
        code = self.process.wait(timeout=timeout)
        for reader in self.readers:
            reader.join()
        return code

    def text(self) -> str:
        return (self.out + self.err).decode(errors="replace")

    def last_error_line(self) -> str:
        """stderr's last line (a progress bar redraws itself with carriage returns)."""
        return self.err.decode().replace("\r", "\n").strip().splitlines()[-1].strip()


def assert_stopped(cmd: Command, elapsed: float, signum: int, name: str) -> None:
    assert cmd.process.returncode == 128 + signum, cmd.text()
    assert elapsed < STOP_S, f"stopped {elapsed:.2f} s after the signal: {cmd.text()}"
    assert "Traceback" not in cmd.text()
    assert cmd.last_error_line().startswith(f"ncds-drake {name}: interrupted by {signal.Signals(signum).name}")


def temporaries(folder: Path) -> list:
    return sorted(p.name for p in folder.rglob("*.tmp"))


# ---------------------------------------------------------------------------- outputs checked first
@pytest.mark.parametrize("argv, match", [
    (["train", "--data", "lasa:NoSuchShape", "--out", "{tmp}"], "is a folder"),
    (["train", "--data", "lasa:NoSuchShape", "--out", "/proc/nope.skill"], "cannot be written"),
    (["train", "--data", "lasa:NoSuchShape", "--out", "{tmp}/a_file/x.skill"], "a_file is a file, not a folder"),
    (["train", "--data", "lasa:NoSuchShape", "--out", "/dev/null"], "is not a regular file"),
    (["train", "--data", "lasa:NoSuchShape", "--out", "{tmp}/" + "n" * 300], "more than the 255"),
    (["train-conditional", "--data", "lasa-cond:nothing", "--out", "{tmp}"], "is a folder"),
    (["evaluate", "{tmp}/missing.skill", "--json", "{tmp}"], "is a folder"),
    (["certify", "{tmp}/missing.skill", "--json", "/proc/c.json"], "cannot be written"),
    (["plot", "{tmp}/missing.skill", "--out", "/proc/nope"], "cannot be written"),
    (["plot", "{tmp}/missing.skill", "--out", "{tmp}/a_file"], "is a file, not a folder"),
    (["simulate", "--skill", "{tmp}/missing.skill", "--html", "/proc/r.html"], "cannot be written"),
    (["simulate", "--skill", "{tmp}/missing.skill", "--json", "{tmp}"], "is a folder"),
    (["variance", "{tmp}/missing.skill", "--out", "{tmp}"], "is a folder"),
    (["experiment", "regularisation", "--out", "{tmp}/a_file"], "is a file, not a folder"),
    (["record", "--out", "{tmp}/demos.csv"], "ending in .npz"),
])
def test_an_unwritable_output_is_refused_before_the_work_starts(tmp_path, capsys, argv, match):
    """Each command's input is bad too (an unknown shape, a missing skill): the output's
    error is the one reported, so the check came first."""
    (tmp_path / "a_file").write_text("not a folder")
    assert main([a.replace("{tmp}", str(tmp_path)) for a in argv]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and match in err, err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a_file"]


def test_the_two_reported_tracebacks_are_one_line(tmp_path):
    """`plot SKILL --out /proc/nope` and `train ... --out .` (the folder was found only when
    the trained skill was written): exit 1, one line, nothing written."""
    plot = Command("plot", SKILLS / "angle.skill", "--out", "/proc/nope")
    train = Command("train", "--data", "lasa:Line", "--out", ".", *FOREVER, cwd=tmp_path)
    for cmd in (plot, train):
        assert cmd.finish() == 1, cmd.text()
        assert cmd.err.decode().count("\n") == 1 and "Traceback" not in cmd.text()
    assert "/proc/nope: cannot be written" in plot.err.decode()
    assert ".: is a folder" in train.err.decode()
    assert list(tmp_path.iterdir()) == []


# ---------------------------------------------------------------------------- interrupts
@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM])
def test_a_signal_stops_training_and_leaves_the_good_file(tmp_path, line_skill_file, signum):
    good = tmp_path / "line.skill"
    good.write_bytes(line_skill_file.read_bytes())
    cmd = Command("train", "--data", "lasa:Line", "--out", good, *FOREVER)
    cmd.wait_for("train:")                     # the progress bar: training has started
    assert_stopped(cmd, cmd.stop(signum), signum, "train")
    assert good.read_bytes() == line_skill_file.read_bytes()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["line.skill"]


def test_sigint_stops_conditional_training(tmp_path):
    out = tmp_path / "shape.skill"
    cmd = Command("train-conditional", "--data", "lasa-cond:shape", "--anchor", "pinned", "--out", out, *FOREVER)
    cmd.wait_for("train:")
    assert_stopped(cmd, cmd.stop(signal.SIGINT), signal.SIGINT, "train-conditional")
    assert list(tmp_path.iterdir()) == []


def test_sigint_stops_a_simulation_and_leaves_the_replay(tmp_path):
    html, result = tmp_path / "replay.html", tmp_path / "run.json"
    html.write_text("<html>a good replay</html>")
    cmd = Command("simulate", "--skill", SKILLS / "angle.skill", "--duration", "600", "--html", html, "--json", result)
    cmd.wait_for("Meshcat")                    # Drake's line: the Meshcat of the replay is up
    assert_stopped(cmd, cmd.stop(signal.SIGINT), signal.SIGINT, "simulate")
    assert html.read_text() == "<html>a good replay</html>"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["replay.html"]


def test_sigint_stops_an_experiment_and_keeps_its_finished_tasks(tmp_path):
    out = tmp_path / "timing"
    cmd = Command("experiment", "latent-timing", "--quick", "--out", out)
    cmd.wait_for(r"\| [1-6]/7")                # the tasks' bar (tqdm may skip counts): some task is finished
    assert_stopped(cmd, cmd.stop(signal.SIGINT), signal.SIGINT, "experiment")
    assert "the same command resumes" in cmd.last_error_line()
    journal = json.loads((out / "results.json").read_text())
    assert 1 <= len(journal) < 7 and all(r["eager_ms"] > 0 for r in journal)
    assert sorted(p.name for p in out.iterdir()) == ["results.json"]    # no report, no temporaries


def test_an_interrupted_experiment_resumes_to_the_same_report(tmp_path, monkeypatch):
    """A sweep of two tasks (a subset of `symmetry`, --quick), interrupted after its first:
    the rerun runs only the second, and its report is the uninterrupted run's, byte for byte."""
    symmetry = EXPERIMENTS["symmetry"]
    subset = dataclasses.replace(symmetry, tasks=lambda seeds, quick: symmetry.tasks(seeds, quick)[:2])
    monkeypatch.setitem(EXPERIMENTS, "symmetry-subset", subset)
    calls = []

    def interrupted_after_one(task):
        if calls:
            raise KeyboardInterrupt
        calls.append(task)
        return run_task(task)

    monkeypatch.setitem(EXPERIMENTS, "symmetry-subset", dataclasses.replace(subset, runner=interrupted_after_one))
    with pytest.raises(KeyboardInterrupt):
        run_experiment("symmetry-subset", tmp_path / "resumed", quick=True, log=lambda line: None)
    journal = json.loads((tmp_path / "resumed" / "results.json").read_text())
    assert [r["variant"] for r in journal] == ["symmetric"] and not (tmp_path / "resumed" / "README.md").exists()

    ran, told = [], []
    monkeypatch.setitem(EXPERIMENTS, "symmetry-subset", dataclasses.replace(subset, runner=lambda t: ran.append(t)
                                                                            or run_task(t)))
    resumed = run_experiment("symmetry-subset", tmp_path / "resumed", quick=True, log=told.append).read_text()
    assert [t.variant for t in ran] == ["asymmetric"] and "1 of 2 tasks are done" in told[0]
    monkeypatch.setitem(EXPERIMENTS, "symmetry-subset", subset)
    whole = run_experiment("symmetry-subset", tmp_path / "whole", quick=True).read_text()
    assert resumed == whole
    assert [r["variant"] for r in json.loads((tmp_path / "resumed" / "results.json").read_text())] == \
        ["symmetric", "asymmetric"]
    assert temporaries(tmp_path) == []


# ---------------------------------------------------------------------------- concurrent writers
def test_two_trainings_writing_one_file_leave_one_complete_skill(tmp_path):
    out = tmp_path / "line.skill"
    runs = [Command("train", "--data", "lasa:Line", "--out", out, "--hidden", "16,16", "--epochs", "5",
                    "--subsample", "20", "--seed", str(seed), "--quiet") for seed in (0, 1)]
    for run in runs:
        assert run.finish() == 0, run.text()
    assert load_skill(out).metadata["epochs"] >= 1
    assert sorted(p.name for p in tmp_path.iterdir()) == ["line.skill"]


# ---------------------------------------------------------------------------- reproducible runs
@pytest.mark.parametrize("model", ["metric", "ncds"])
def test_the_same_seed_gives_the_same_weights_bit_for_bit(line_data, model):
    """Same seed, same machine: identical weights (every kernel used is deterministic on the
    CPU, so no tolerance is needed); another seed, other weights."""
    config = FieldConfig(dim=2, model=model, hidden=(16, 16), chart_layers=2, chart_width=16)
    train = dict(SMALL_TRAIN, epochs=5)
    seeds = (3, 3) if model == "metric" else (3, 3, 4)
    weights = [train_skill(line_data, config, TrainConfig(**train, seed=s)).model.state_dict() for s in seeds]
    assert weights[0].keys() == weights[1].keys()
    assert all(torch.equal(weights[0][k], weights[1][k]) for k in weights[0])
    if len(weights) == 3:
        assert not all(torch.equal(weights[0][k], weights[2][k]) for k in weights[0])


def test_a_skill_file_records_the_versions_it_was_written_with(line_skill_file):
    versions = read_skill_file(line_skill_file)["versions"]
    assert versions == package_versions()
    assert set(versions) == {"ncds_drake", "torch", "zuko", "drake"} and all(versions.values())
