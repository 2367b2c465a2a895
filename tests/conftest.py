"""Shared fixtures: real LASA data and a small, really trained skill."""

import pytest
import torch

from ncds_drake.data import load_lasa
from ncds_drake.ncds import NCDSConfig
from ncds_drake.train import TrainConfig, train_skill

torch.set_num_threads(1)   # single-state queries are ~10x slower with 2 threads on 2 busy cores

SMALL_MODEL = dict(hidden=(32, 32))
SMALL_TRAIN = dict(epochs=40, subsample=10, batch_size=64, lr=5e-3, progress=False)


@pytest.fixture(scope="session")
def line_data():
    return load_lasa("Line")


@pytest.fixture(scope="session")
def line_skill(line_data):
    """LASA Line, target anchor, a few seconds of training."""
    return train_skill(line_data, NCDSConfig(dim=2, anchor="target", **SMALL_MODEL), TrainConfig(**SMALL_TRAIN))


@pytest.fixture(scope="session")
def line_skill_file(line_skill, tmp_path_factory):
    return line_skill.save(tmp_path_factory.mktemp("skills") / "line.skill")
