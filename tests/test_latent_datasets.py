"""Latent skills on every dataset of the latent issue, and in both Drake scenarios."""

import numpy as np
import pytest

from ncds_drake.data import load_dataset
from ncds_drake.errors import NCDSError
from ncds_drake.fields.config import FieldConfig
from ncds_drake.skills.latent import LatentSkill
from ncds_drake.skills.plain import Skill
from ncds_drake.systems import simulate
from ncds_drake.training.latent import train_latent_skill
from ncds_drake.training.loop import TrainConfig

QUICK = dict(epochs=20, subsample=10, batch_size=64, lr=5e-3, progress=False)


def quick_latent(spec: str, latent_dim: int = 2) -> LatentSkill:
    return train_latent_skill(load_dataset(spec), latent_dim, FieldConfig(dim=latent_dim, hidden=(32, 32)),
                              TrainConfig(**QUICK), vae_train=TrainConfig(**QUICK))


@pytest.fixture(scope="module")
def panda_latent():
    return quick_latent("panda-v")


@pytest.mark.parametrize("spec, dim", [("lasa8d", 8), pytest.param("lasa44", 44, marks=pytest.mark.slow)])
def test_short_training_on_stacked_lasa(spec, dim, tmp_path):
    skill = quick_latent(spec)
    assert skill.dim == dim and skill.latent_dim == 2
    x = skill.dataset.positions[0][::100]
    v = skill.velocity(x)
    assert v.shape == x.shape and np.all(np.isfinite(v))
    loaded = Skill.load(skill.save(tmp_path / f"{spec}.skill"))
    assert np.allclose(loaded.velocity(x), v, atol=1e-4 * np.abs(v).max())


def test_pose_skill_decodes_rotations_inside_the_first_cover(pose_latent):
    z = np.random.default_rng(0).normal(scale=5.0, size=(500, 2))      # far beyond the data too
    r = pose_latent.decode(z)[:, 3:]
    assert np.all(np.linalg.norm(r, axis=1) < np.pi)
    assert pose_latent.dataset.orientation == (3,)


def test_rotation_vectors_outside_the_first_cover_are_refused():
    ds = load_dataset("pose")
    ds.positions[0][5, 3:] = [np.pi, 0.0, 0.0]
    with pytest.raises(NCDSError, match=r"‖r‖ < π"):
        train_latent_skill(ds, 2)


def test_full_pose_scenario_with_a_latent_skill(pose_latent, eager):
    result = simulate(eager("full_pose"), pose_latent, 1.5)
    assert result["kind"] == "latent" and result["field_rate_hz"] == 100.0
    states = np.array(result["states"])
    assert np.all(np.isfinite(states)) and np.isfinite(result["real_time_factor"])
    d = np.linalg.norm(states - pose_latent.target, axis=1)
    assert d[-1] < d[0]
    assert 0 <= result["manifold_distance_max"] < 10 * pose_latent.manifold_tolerance   # reported, stays near


def test_joint_space_scenario_with_a_latent_skill(panda_latent, eager):
    result = simulate(eager("joint_space"), panda_latent, 1.5)
    assert result["kind"] == "latent" and result["field_rate_hz"] == 100.0
    error = np.array(result["joint_error"])
    assert np.all(np.isfinite(result["joint_path"])) and error[-1] < error[0]
    assert np.isfinite(result["manifold_distance_max"])


def test_cli_trains_evaluates_and_certifies_a_latent_skill(tmp_path, capsys):
    from ncds_drake.cli import main
    skill = tmp_path / "latent.skill"
    small = ["--hidden", "16,16", "--epochs", "5", "--vae-epochs", "5", "--subsample", "20", "--quiet"]
    assert main(["train", "--data", "lasa4d", "--latent-dim", "2", "--out", str(skill), *small]) == 0
    assert isinstance(Skill.load(skill), LatentSkill)
    assert main(["evaluate", str(skill), "--json", str(tmp_path / "e.json"), "--curves", "9", "--steps", "50"]) == 0
    assert main(["certify", str(skill), "--grid", "8", "--samples", "20"]) == 0
    assert main(["plot", str(skill), "--out", str(tmp_path / "plots")]) == 0
    for name in ("latent.png", "field.png", "loss.png"):
        assert (tmp_path / "plots" / name).stat().st_size > 1000
    out = capsys.readouterr().out
    assert "latent space" in out and "decoder manifold" in out and "latent field ż = f(z)" in out
    assert "decoded field: " in out and "Euclidean metric" in out
    assert main(["train", "--data", "lasa4d", "--latent-dim", "4", "--out", str(tmp_path / "x.skill"), *small]) == 1
    assert "--latent-dim must satisfy 1 <= d < D = 4" in capsys.readouterr().err
    assert not (tmp_path / "x.skill").exists()
