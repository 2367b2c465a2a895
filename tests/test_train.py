"""Training really learns, stops, and fails loudly."""

import numpy as np
import pytest
from conftest import SMALL_MODEL, SMALL_TRAIN

from ncds_drake.errors import NCDSError
from ncds_drake.fields.config import FieldConfig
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


def test_dimension_mismatch(line_data):
    with pytest.raises(NCDSError, match="D=2"):
        train_skill(line_data, FieldConfig(dim=3))
