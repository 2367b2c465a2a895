"""The ablation models train through the same loop and live in the same skill file."""

import numpy as np
import pytest
from conftest import SMALL_MODEL, SMALL_TRAIN

from ncds_drake.fields.config import FieldConfig
from ncds_drake.skills.plain import Skill
from ncds_drake.training.loop import TrainConfig, demo_segments
from ncds_drake.training.plain import train_skill


@pytest.mark.parametrize("kw", [dict(model="mlp"), dict(model="node"), dict(jacobian="unconstrained")])
def test_baseline_trains_saves_and_rolls_out(line_data, tmp_path, kw):
    skill = train_skill(line_data, FieldConfig(dim=2, **SMALL_MODEL, **kw), TrainConfig(**{**SMALL_TRAIN, "epochs": 6}))
    losses = skill.metadata["loss_history"]
    assert losses[-1] < losses[0]
    loaded = Skill.load(skill.save(tmp_path / "b.skill"))
    x = np.array([[20.0, 30.0]])
    np.testing.assert_allclose(loaded.velocity(x), skill.velocity(x), rtol=1e-6)
    assert np.isfinite(loaded.rollout(x, 50)).all()
    assert loaded.jacobian(x).shape == (1, 2, 2)


def test_demo_segments():
    p = [np.arange(20.0).reshape(10, 2)]
    t = [np.linspace(0, 0.9, 10)]
    starts, paths, dt = demo_segments(p, t, length=3, stride=2)
    assert starts.shape == (2, 2) and paths.shape == (2, 3, 2) and dt.shape == (2, 1)
    np.testing.assert_allclose(paths[0, 0], p[0][2])
    np.testing.assert_allclose(dt, 0.2)
