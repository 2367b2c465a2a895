"""Velocity-field models: the paper's NCDS (line integral of a negative-definite Jacobian),
the certified contraction-metric and potential models, the ablation baselines, and the
conditional NCDS with its condition encoders. ``build_field(config)`` makes any of them."""

from ncds_drake.fields.build import build_field
from ncds_drake.fields.config import ANCHORS, JACOBIANS, MODELS, FieldConfig

__all__ = ["ANCHORS", "JACOBIANS", "MODELS", "FieldConfig", "build_field"]
