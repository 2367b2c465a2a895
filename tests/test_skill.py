"""The skill file and the Skill API."""

import numpy as np
import pytest
import torch

from ncds_drake.errors import NCDSError, SkillFileError
from ncds_drake.skills.base import SKILL_VERSION
from ncds_drake.skills.plain import Skill


def test_round_trip(line_skill, line_skill_file):
    loaded = Skill.load(line_skill_file)
    x = np.array([[10.0, 20.0], [30.0, 40.0]])
    np.testing.assert_allclose(loaded.velocity(x), line_skill.velocity(x), rtol=1e-6)
    assert loaded.metadata["dataset"] == "Line"
    assert loaded.config == line_skill.config
    assert loaded.dataset.n_demos == 7


def test_file_loads_with_weights_only(line_skill_file):
    d = torch.load(line_skill_file, weights_only=True)
    assert d["format"] == "ncds-drake-skill" and d["version"] == SKILL_VERSION
    assert set(d["metadata"]) >= {"dataset", "training_seconds", "final_loss"}


def test_velocity_shapes_and_equilibrium(line_skill):
    assert line_skill.velocity([1.0, 2.0]).shape == (2,)
    assert line_skill.velocity(np.zeros((5, 2))).shape == (5, 2)
    np.testing.assert_allclose(line_skill.velocity(line_skill.target), 0.0, atol=1e-6)
    assert line_skill.jacobian([1.0, 2.0]).shape == (2, 2)
    assert line_skill.jacobian(np.ones((3, 2))).shape == (3, 2, 2)


def test_rollout_shapes(line_skill):
    assert line_skill.rollout([10.0, 10.0], 5).shape == (6, 2)
    assert line_skill.rollout(np.ones((3, 2)), 5, dt=0.01).shape == (3, 6, 2)
    assert line_skill.rollout(np.ones((3, 2)), 5, dt=np.array([0.01, 0.02, 0.03])).shape == (3, 6, 2)
    a = line_skill.rollout([10.0, 10.0], 50, dt=0.01, method="rk4")
    b = line_skill.rollout([10.0, 10.0], 50, dt=0.01, method="dopri5")
    np.testing.assert_allclose(a, b, atol=1e-3)


@pytest.mark.parametrize("bad, match", [
    (np.zeros(3), r"dimension D=2"),
    (np.zeros((4, 1)), r"dimension D=2"),
    ([np.nan, 0.0], "NaN or inf"),
    ([np.inf, 0.0], "NaN or inf"),
    ("abc", "numeric"),
    (np.zeros((0, 2)), "empty"),
])
def test_bad_states(line_skill, bad, match):
    with pytest.raises(NCDSError, match=match):
        line_skill.velocity(bad)


def test_bad_rollout_options(line_skill):
    with pytest.raises(NCDSError, match="steps"):
        line_skill.rollout([1.0, 1.0], 0)
    with pytest.raises(NCDSError, match="dt"):
        line_skill.rollout([1.0, 1.0], 5, dt=-0.1)
    with pytest.raises(NCDSError, match="dt must be"):
        line_skill.rollout(np.ones((2, 2)), 5, dt=np.array([0.1, 0.1, 0.1]))


def test_missing_corrupt_truncated_and_foreign_files(tmp_path, line_skill_file):
    with pytest.raises(SkillFileError, match="no such skill file"):
        Skill.load(tmp_path / "missing.skill")
    junk = tmp_path / "junk.skill"
    junk.write_bytes(b"not a torch file at all")
    with pytest.raises(SkillFileError, match="junk.skill: not a readable skill file"):
        Skill.load(junk)
    truncated = tmp_path / "truncated.skill"
    truncated.write_bytes(line_skill_file.read_bytes()[:2000])
    with pytest.raises(SkillFileError, match="truncated.skill"):
        Skill.load(truncated)
    foreign = tmp_path / "foreign.skill"
    torch.save({"weights": torch.zeros(3)}, foreign)
    with pytest.raises(SkillFileError, match="not an ncds-drake skill file"):
        Skill.load(foreign)


def test_save_is_atomic_and_leaves_no_temporary_files(tmp_path, line_skill):
    path = line_skill.save(tmp_path / "a.skill")
    line_skill.save(path)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.skill"]
