"""Measuring a skill: the paper's metrics (``metrics``), evaluation of a skill against its
demonstrations (``evaluate``) and the contraction audit of the realized field (``audit``)."""

from ncds_drake.evaluation.audit import AuditConfig, audit_skill
from ncds_drake.evaluation.evaluate import EvalConfig, evaluate

__all__ = ["AuditConfig", "EvalConfig", "audit_skill", "evaluate"]
