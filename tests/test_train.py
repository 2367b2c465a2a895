"""Training really learns, stops, and fails loudly."""

import numpy as np
import pytest
from conftest import SMALL_MODEL, SMALL_TRAIN

from ncds_drake.errors import NCDSError
from ncds_drake.evaluation.audit import AuditConfig, audit_skill
from ncds_drake.fields.config import RATE, FieldConfig, default_config
from ncds_drake.training.funnel import funnel_samples
from ncds_drake.training.loop import TrainConfig, TrainingError, resolve_device
from ncds_drake.training.plain import train_skill


def test_loss_falls_and_rollout_reaches_target(line_skill, line_data):
    losses = line_skill.metadata["loss_history"]
    assert losses[-1] < 0.5 * losses[0]
    starts = np.stack([p[0] for p in line_data.positions])
    ends = line_skill.rollout(starts, 3000)[:, -1]
    span = np.linalg.norm(starts - line_data.target, axis=1).max()
    assert np.linalg.norm(ends - line_data.target, axis=1).max() < 0.02 * span


def test_metadata_is_recorded(line_skill):
    m = line_skill.metadata
    assert m["dataset"] == "Line" and m["units"] == "mm"
    assert m["training_seconds"] > 0 and np.isfinite(m["final_loss"]) and m["epochs"] >= 1


def test_early_stopping_stops_before_the_epoch_budget(line_data):
    skill = train_skill(line_data, FieldConfig(dim=2, **SMALL_MODEL),
                        TrainConfig(**{**SMALL_TRAIN, "epochs": 500, "patience": 3, "min_delta": 0.5}))
    assert skill.metadata["epochs"] < 500


def test_divergence_raises(line_data):
    with pytest.raises(TrainingError, match="diverged"):
        train_skill(line_data, FieldConfig(dim=2, **SMALL_MODEL),
                    TrainConfig(**{**SMALL_TRAIN, "lr": 1e12, "epochs": 5}))


def test_bad_training_options():
    with pytest.raises(NCDSError, match="epochs"):
        TrainConfig(epochs=0)
    with pytest.raises(NCDSError, match="lr"):
        TrainConfig(lr=-1.0)
    with pytest.raises(NCDSError, match="cpu"):
        resolve_device("tpu")
    with pytest.raises(NCDSError, match="funnel"):
        TrainConfig(funnel=-0.1)
    with pytest.raises(NCDSError, match="chart"):
        FieldConfig(dim=2, model="metric", chart="bezier")


def test_the_default_skill_is_the_certified_metric_model(line_data):
    """No options: the metric model on the coupling chart, μ = RATE / T, trained with funnel
    samples; its realized field passes the audit in its metric, and it reaches the target."""
    skill = train_skill(line_data, train_config=TrainConfig(**SMALL_TRAIN))
    assert skill.config.model == "metric" and skill.config.chart == "coupling"
    assert skill.config.epsilon == pytest.approx(RATE / line_data.duration())
    assert skill.metadata["samples"] == 2 * len(line_data.stacked()[0][::SMALL_TRAIN["subsample"]])  # + twins
    report = audit_skill(skill, AuditConfig(grid=12, samples=100))
    assert report["violations"] == 0 and report["skill"]["certified"]
    starts = np.stack([p[0] for p in line_data.positions])
    ends = skill.rollout(starts, int(4 * line_data.duration() / line_data.dt))[:, -1]
    assert np.linalg.norm(ends - line_data.target, axis=1).max() < 1.0          # mm
    assert default_config(line_data, model="ncds").epsilon == FieldConfig(dim=2).epsilon


def test_funnel_twins_pull_back_toward_the_demonstrations():
    rng = np.random.default_rng(0)
    x, xdot = rng.normal(size=(500, 2)), rng.normal(size=(500, 2))
    tx, tv = funnel_samples(x, xdot, sigma=0.1, rate=4.0, duration=2.0, copies=2, seed=3)
    assert tx.shape == (1500, 2) and np.array_equal(tx[:500], x) and np.array_equal(tv[:500], xdot)
    delta = tx[500:] - np.tile(x, (2, 1))
    np.testing.assert_allclose(tv[500:] - np.tile(xdot, (2, 1)), -2.0 * delta)   # k = 4 / 2 s
    assert 0.09 < delta.std() < 0.11
    np.testing.assert_array_equal(funnel_samples(x, xdot, 0.1, 4.0, 2.0, copies=2, seed=3)[0], tx)
    assert funnel_samples(x, xdot, 0.0, 4.0, 2.0)[0] is x                        # σ = 0: no twins


def test_dimension_mismatch(line_data):
    with pytest.raises(NCDSError, match="D=2"):
        train_skill(line_data, FieldConfig(dim=3))
