"""The NCDS field: equilibrium, the realized Jacobian, any dimension."""

import numpy as np
import pytest
import torch

from ncds_drake.errors import NCDSError
from ncds_drake.fields.config import FieldConfig
from ncds_drake.fields.jacobian import jacobian_of
from ncds_drake.fields.ncds import NCDS


def _model(dim, anchor, seed=0, **kw):
    torch.manual_seed(seed)
    target = torch.randn(dim)
    return NCDS(FieldConfig(dim=dim, hidden=(32, 32), anchor=anchor, **kw), target=target).double(), target


@pytest.mark.parametrize("anchor", ["target", "pinned"])
@pytest.mark.parametrize("dim", [1, 2, 3, 7])
def test_target_is_an_exact_equilibrium(anchor, dim):
    model, target = _model(dim, anchor)
    with torch.no_grad():
        if anchor == "pinned":  # move x0 away from the target: f(target) must stay 0
            model.x0.add_(1.0)
        v = model(target.double().unsqueeze(0))
    assert torch.all(v == 0) or v.abs().max() < 1e-14


def test_learned_anchor_trains_x0_and_xdot0():
    model, _ = _model(2, "learned")
    names = {n for n, _ in model.named_parameters()}
    assert {"x0", "xdot0"} <= names


def test_target_anchor_flow_decreases_distance_to_target():
    """f(x)·(x − x*) = ∫ (x−x*)ᵀ Ĵ (x−x*) dt < 0 in target mode."""
    model, target = _model(3, "target", seed=3)
    x = torch.randn(500, 3, dtype=torch.float64) * 3
    with torch.no_grad():
        radial = ((model(x)) * (x - target.double())).sum(1)
    assert torch.all(radial < 0)


def test_realized_jacobian_matches_finite_differences():
    model, _ = _model(3, "learned", seed=1)
    x = torch.randn(5, 3, dtype=torch.float64)
    J = jacobian_of(model, x)
    h = 1e-6
    for j in range(3):
        e = torch.zeros(3, dtype=torch.float64)
        e[j] = h
        with torch.no_grad():
            fd = (model(x + e) - model(x - e)) / (2 * h)
        assert torch.allclose(J[:, :, j], fd, atol=1e-6)


def test_in_one_dimension_the_realized_jacobian_is_the_designed_one():
    """D = 1: f(x) = ∫_{x0}^{x} Ĵ(s) ds, so f'(x) = Ĵ(x) < 0 (up to quadrature error)."""
    model, _ = _model(1, "target", seed=2, nodes=64)
    x = torch.linspace(-5, 5, 50, dtype=torch.float64).unsqueeze(1)
    J = jacobian_of(model, x)
    with torch.no_grad():
        J_hat = model.jacobian_hat(x)
    assert torch.allclose(J, J_hat, atol=1e-7)
    assert torch.all(J < 0)


def test_bad_config_is_rejected():
    for bad in (dict(activation="gelu"), dict(anchor="origin"), dict(epsilon=0.0), dict(hidden=()),
                dict(nodes=0)):
        with pytest.raises(NCDSError):
            FieldConfig(dim=2, **bad)
    assert np.isfinite(FieldConfig(dim=2).epsilon)
