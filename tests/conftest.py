"""Shared fixtures: real LASA data, small but really trained skills of every kind, and the
bundled skills, each made or loaded once per test session."""

from pathlib import Path

import numpy as np
import pytest
import torch

from ncds_drake.data import load_dataset, load_lasa
from ncds_drake.data.conditional import lasa_shape_conditioning
from ncds_drake.fields.config import FieldConfig, default_config
from ncds_drake.safety.field import SafetyField
from ncds_drake.safety.riemann import GaussianObstacle
from ncds_drake.skills import ModulatedSkill, load_skill
from ncds_drake.training import train_conditional_latent_skill, train_conditional_skill, train_latent_skill
from ncds_drake.training.loop import TrainConfig
from ncds_drake.training.plain import train_skill

torch.set_num_threads(1)   # single-state queries are ~10x slower with 2 threads on 2 busy cores

SKILLS = Path(__file__).resolve().parent.parent / "models" / "skills"
SMALL_MODEL = dict(hidden=(32, 32))
SMALL_TRAIN = dict(epochs=40, subsample=10, batch_size=64, lr=5e-3, progress=False)
QUICK = dict(epochs=25, subsample=10, batch_size=64, lr=5e-3, progress=False)


@pytest.fixture(scope="session")
def line_data():
    return load_lasa("Line")


@pytest.fixture(scope="session")
def line_skill(line_data):
    """LASA Line, target anchor, a few seconds of training."""
    return train_skill(line_data, FieldConfig(dim=2, anchor="target", **SMALL_MODEL), TrainConfig(**SMALL_TRAIN))


@pytest.fixture(scope="session")
def line_skill_file(line_skill, tmp_path_factory):
    return line_skill.save(tmp_path_factory.mktemp("skills") / "line.skill")


@pytest.fixture(scope="session")
def tiny_default():
    """A fresh default (metric, coupling chart) 2-D skill with a small chart (2 layers of 16),
    briefly trained on Angle: what the export tests compile."""
    data = load_lasa("Angle")
    return train_skill(data, default_config(data, chart_layers=2, chart_width=16), TrainConfig(**SMALL_TRAIN))


def cli_export(skill, folder: Path, name: str, *options: str) -> tuple[Path, Path, int, str]:
    """``skill`` saved in ``folder`` and exported through the command line to ``folder / name``:
    (skill file, export, exit code, what it printed)."""
    import contextlib
    import io

    from ncds_drake.cli import main
    skill_file, printed = skill.save(folder / "tiny.skill"), io.StringIO()
    with contextlib.redirect_stdout(printed):
        code = main(["export", str(skill_file), "--out", str(folder / name), *options])
    return skill_file, folder / name, code, printed.getvalue()


@pytest.fixture(scope="session")
def pose_data():
    return load_dataset("pose")


@pytest.fixture(scope="session")
def pose_latent(pose_data):
    """A briefly trained latent skill on the synthetic R³×SO(3) pose set (2-D latent space)."""
    return train_latent_skill(pose_data, 2, FieldConfig(dim=2, **SMALL_MODEL), TrainConfig(**QUICK),
                              vae_train=TrainConfig(**QUICK))


@pytest.fixture(scope="session")
def pose_modulated(pose_latent):
    """That latent skill inside its safety region, a sphere halfway along demo 0."""
    demo = pose_latent.dataset.positions[0]
    return ModulatedSkill(SafetyField(pose_latent, [GaussianObstacle(tuple(demo[len(demo) // 2, :3]), 0.02)]))


@pytest.fixture(scope="session")
def shape_conditional():
    """LASA shape conditioning (Angle ϖ = 0, Line ϖ = 1), briefly trained."""
    return train_conditional_skill(lasa_shape_conditioning(), FieldConfig(dim=2, **SMALL_MODEL, anchor="pinned"),
                                   TrainConfig(**QUICK))


@pytest.fixture(scope="session")
def shape_conditional_latent():
    """The same tasks through a 1-D latent space, labels for conditions."""
    from ncds_drake.data.conditional import ConditionalDataset
    data = lasa_shape_conditioning()
    data = ConditionalDataset(data.name, data.tasks, "label", task_names=data.task_names)
    return train_conditional_latent_skill(data, 1, FieldConfig(dim=1, **SMALL_MODEL), TrainConfig(**QUICK),
                                          vae_train=TrainConfig(**QUICK))


@pytest.fixture(scope="session")
def bundled():
    """The bundled skill files, loaded once: name → skill."""
    return {p.stem: load_skill(p) for p in sorted(SKILLS.glob("*.skill"))}


@pytest.fixture(scope="session")
def panda_plant():
    """A finalized plant holding the bundled Panda alone (discrete, 1 kHz)."""
    from pydrake.multibody.plant import MultibodyPlant

    from ncds_drake.systems.stations.panda import add_panda
    plant = MultibodyPlant(1e-3)
    add_panda(plant)
    plant.Finalize()
    return plant


@pytest.fixture(scope="session")
def rng():
    return np.random.default_rng(0)


@pytest.fixture(scope="session")
def eager():
    """A bundled scenario with the latent query left eager (``compile`` off: a test is about
    wiring, not speed), other fields replaced by keywords."""
    import dataclasses

    from ncds_drake.systems import load_scenario

    def scenario(name, **fields):
        return dataclasses.replace(load_scenario(name), compile=False, **fields)
    return scenario
