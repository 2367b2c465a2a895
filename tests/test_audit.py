"""The audit must find expansion in the realized field where it exists."""

import numpy as np
import pytest
import torch

from ncds_drake.evaluation.audit import AuditConfig, audit_field, audit_skill
from ncds_drake.fields.config import FieldConfig
from ncds_drake.fields.jacobian import jacobian_of
from ncds_drake.fields.ncds import NCDS

FAST = AuditConfig(grid=21, samples=300)


def test_audit_finds_a_constructed_expanding_region():
    """f(x) = −x + 2x·exp(−‖x‖²): ∂f/∂x = +I at the origin, contracting far away."""
    field = lambda x: -x + 2 * x * torch.exp(-(x ** 2).sum(1, keepdim=True))  # noqa: E731
    report = audit_field(field, [-3, -3], [3, 3], FAST)
    assert report["violations"] > 0
    assert report["verdict"].startswith("NOT CONTRACTING")
    assert report["max_eigenvalue"] > 0.9
    worst = np.array(report["worst"][0]["x"])
    assert np.linalg.norm(worst) < 0.5  # located at the origin, where it is


def test_clean_audit_says_it_is_not_a_proof():
    report = audit_field(lambda x: -2.0 * x, [-1, -1], [1, 1], FAST)
    assert report["violations"] == 0
    assert report["max_eigenvalue"] == -2.0
    assert "not a proof" in report["verdict"]


def test_audit_finds_expansion_of_an_untrained_ncds():
    """The DESIGN.md probe: Ĵ is negative definite, yet the realized field expands."""
    torch.manual_seed(0)
    model = NCDS(FieldConfig(dim=2, hidden=(100, 100), anchor="target")).double()
    with torch.no_grad():
        for p in model.jacobian_net.parameters():
            p.mul_(3.0)
    x = torch.rand(2000, 2, dtype=torch.float64) * 6 - 3
    J = jacobian_of(model, x)
    with torch.no_grad():
        designed = torch.linalg.eigvalsh(model.jacobian_hat(x)).max()
    assert designed < 0
    report = audit_field(model, [-3, -3], [3, 3], FAST)
    assert report["violations"] > 0
    realized = torch.linalg.eigvalsh(0.5 * (J + J.transpose(1, 2)))[:, -1].max()
    assert realized > 0


def test_audit_of_a_trained_skill(line_skill):
    """The report's figures are the skill's own: λmax(sym ∂f/∂x) of ``Skill.jacobian`` at the
    listed points, the worst first, and the region split counts every point once."""
    report = audit_skill(line_skill, FAST)
    assert report["points"] == 21 * 21 + 300
    assert report["demo_region"]["points"] + report["beyond"]["points"] == report["points"]
    assert report["quadrature"]["max_relative_error"] < 1e-3
    worst = report["worst"]
    x = np.array([w["x"] for w in worst])
    J = line_skill.to(torch.float64).jacobian(x)
    lam = np.linalg.eigvalsh(0.5 * (J + J.transpose(0, 2, 1)))[:, -1]
    np.testing.assert_allclose(lam, [w["eigenvalue"] for w in worst], rtol=1e-6, atol=1e-9)
    assert lam[0] == pytest.approx(report["max_eigenvalue"]) and np.all(np.diff(lam) <= 1e-12)
    assert (report["violations"] > 0) == (report["max_eigenvalue"] >= 0) == report["verdict"].startswith("NOT")


def test_audit_of_an_expanding_skill_reports_it(line_skill):
    """The Line skill with its Jacobian network's weights tripled expands somewhere in 2-D:
    the audit must say so (the designed Ĵ stays negative definite)."""
    skill = line_skill.to(torch.float64)
    with torch.no_grad():
        for p in skill.model.jacobian_net.parameters():
            p.mul_(3.0)
    report = audit_skill(skill, FAST)
    assert report["violations"] > 0 and report["max_eigenvalue"] > 0
    assert report["verdict"].startswith("NOT CONTRACTING") and not report["skill"]["certified"]
