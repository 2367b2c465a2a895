"""The thread policy (ncds_drake.threads): its choice by size, the override, and where it applies."""

import dataclasses

import pytest
import torch

from ncds_drake.cli import main
from ncds_drake.errors import NCDSError
from ncds_drake.threads import (
    ENV,
    PARALLEL_WORK,
    available_cores,
    choose_threads,
    overridden,
    parameters_of,
    torch_threads,
)
from ncds_drake.training.loop import TrainConfig, fit


@pytest.fixture(autouse=True)
def no_override(monkeypatch):
    monkeypatch.delenv(ENV, raising=False)


def test_small_work_runs_on_one_thread_and_large_work_on_every_core():
    small = choose_threads(34_000, 256, "training")
    assert small.threads == 1 and "8.7e+06 multiply-adds" in small.reason and str(small).startswith("training: 1 ")
    large = choose_threads(int(PARALLEL_WORK), 2, "evaluation")
    assert large.threads == available_cores() >= 1
    assert choose_threads(int(PARALLEL_WORK) - 1, 1, "x").threads == 1


def test_the_environment_overrides_and_a_bad_value_is_one_clear_error(monkeypatch):
    monkeypatch.setenv(ENV, "3")
    choice = choose_threads(10, 1, "simulation")
    assert choice.threads == 3 and choice.reason == f"{ENV}=3"
    for bad in ("0", "-1", "two", "1.5"):
        monkeypatch.setenv(ENV, bad)
        with pytest.raises(NCDSError, match=f"{ENV} .*must be a positive whole number of threads, got '{bad}'"):
            choose_threads(10, 1, "simulation")


def test_overridden_sets_the_environment_for_a_block_only(monkeypatch):
    with overridden(2):
        assert choose_threads(10, 1, "x").threads == 2
    assert choose_threads(10, 1, "x").threads == 1
    monkeypatch.setenv(ENV, "4")
    with overridden(None):
        assert choose_threads(10, 1, "x").threads == 4
    with overridden(2):
        pass
    assert choose_threads(10, 1, "x").threads == 4          # restored, not removed
    with pytest.raises(NCDSError, match="positive whole number"), overridden(0):
        pass


def test_torch_threads_restores_the_count():
    before = torch.get_num_threads()
    with torch_threads(choose_threads(10, 1, "x")):
        assert torch.get_num_threads() == 1
    assert torch.get_num_threads() == before


def test_parameters_of_counts_each_weight_once(line_skill):
    model = line_skill.model
    n = sum(p.numel() for p in model.parameters())
    assert parameters_of(model) == n
    assert parameters_of(line_skill) == n                     # through the skill's attributes
    assert parameters_of(torch.nn.Sequential(model, model)) == n


def test_training_runs_on_the_chosen_threads_and_says_so(capsys):
    """fit() trains a small network on one thread whatever the process had, restores it, and
    prints the choice with the progress bar."""
    seen = []
    model = torch.nn.Linear(2, 2)
    x = torch.randn(64, 2)

    def batch_loss(idx):
        seen.append(torch.get_num_threads())
        return (model(x[idx]) ** 2).mean()

    torch.set_num_threads(2)
    try:
        history = fit(model, 64, batch_loss, TrainConfig(epochs=2, batch_size=32, progress=True))
        assert set(seen) == {1} and history["threads"] == 1 and torch.get_num_threads() == 2
        captured = capsys.readouterr()
        assert "training: 1 torch thread (6 parameters × 32 rows" in captured.out + captured.err
        seen.clear()
        with overridden(2):
            history = fit(model, 64, batch_loss, TrainConfig(epochs=1, batch_size=32, progress=False))
        assert set(seen) == {2} and history["threads"] == 2
    finally:
        torch.set_num_threads(1)


def test_simulation_reports_its_threads(line_skill):
    from ncds_drake.systems import load_scenario, simulate
    scenario = dataclasses.replace(load_scenario("draw_lasa"), duration=0.05)
    assert simulate(scenario, line_skill)["torch_threads"] == 1
    with overridden(2):
        assert simulate(scenario, line_skill)["torch_threads"] == 2
    assert torch.get_num_threads() == 1


def test_the_cli_option_and_its_error(line_skill_file, capsys):
    assert main(["--threads", "1", "evaluate", str(line_skill_file), "--curves", "4", "--steps", "20"]) == 0
    assert "evaluate: 1 torch thread (" in capsys.readouterr().out
    assert main(["--threads", "0", "evaluate", str(line_skill_file)]) == 1
    assert "ncds-drake evaluate: error: NCDS_THREADS (ncds-drake --threads) must be a positive whole number" \
        in capsys.readouterr().err
