"""The one constructor of velocity-field models: ``build_field(config)`` for every ``config.model``."""

import torch
from torch import nn

from ncds_drake.fields.baselines import MLPField
from ncds_drake.fields.config import FieldConfig
from ncds_drake.fields.contraction_metric import MetricField
from ncds_drake.fields.ncds import NCDS
from ncds_drake.fields.potential import PotentialField


def build_field(config: FieldConfig, target: torch.Tensor | None = None) -> nn.Module:
    """The model a config names (``config.model``)."""
    if config.model in ("mlp", "node"):
        return MLPField(config, target)
    if config.model == "potential":
        return PotentialField(config, target)
    if config.model == "metric":
        return MetricField(config, target)
    return NCDS(config, target)
