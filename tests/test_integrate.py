"""Quadrature, odeint and rollouts."""

import numpy as np
import pytest
import torch

from ncds_drake.errors import NCDSError
from ncds_drake.fields.config import FieldConfig
from ncds_drake.fields.integrate import gauss_legendre, line_integral, rollout
from ncds_drake.fields.ncds import NCDS


@pytest.mark.parametrize("nodes", [1, 2, 4, 8])
def test_gauss_legendre_exact_for_polynomials(nodes):
    t, w = gauss_legendre(nodes, torch.float64)
    for degree in range(2 * nodes):
        assert float((w * t ** degree).sum()) == pytest.approx(1.0 / (degree + 1), abs=1e-12)


@pytest.mark.parametrize("dim", [1, 2, 3, 5])
def test_quadrature_agrees_with_dopri5(dim):
    torch.manual_seed(dim)
    model = NCDS(FieldConfig(dim=dim, hidden=(64, 64), anchor="learned")).double()
    x = torch.randn(16, dim, dtype=torch.float64)
    with torch.no_grad():
        quad = model(x, "quadrature", 8)
        ode = model(x, "dopri5")
        rk4 = model(x, "rk4", 32)
    assert torch.allclose(quad, ode, atol=1e-7, rtol=1e-6)
    assert torch.allclose(rk4, ode, atol=1e-6)


def test_line_integral_of_constant_matrix_is_exact():
    A = torch.tensor([[-2.0, 0.5], [0.5, -1.0]], dtype=torch.float64)
    apply = lambda p, v: v @ A.T  # noqa: E731
    x0, x = torch.zeros(2, dtype=torch.float64), torch.randn(7, 2, dtype=torch.float64)
    assert torch.allclose(line_integral(apply, x0, x, nodes=1), x @ A.T)


def test_rk4_rollout_matches_exponential():
    x0 = torch.tensor([[1.0, -2.0]], dtype=torch.float64)
    path = rollout(lambda x: -3.0 * x, x0, steps=100, dt=0.01)
    assert path.shape == (1, 101, 2)
    assert torch.allclose(path[0, -1], x0[0] * np.exp(-3.0), rtol=1e-7)
    dopri = rollout(lambda x: -3.0 * x, x0, steps=100, dt=0.01, method="dopri5")
    assert torch.allclose(dopri[0, -1], path[0, -1], rtol=1e-5)


def test_unknown_methods_are_rejected():
    with pytest.raises(NCDSError, match="unknown rollout method"):
        rollout(lambda x: -x, torch.zeros(1, 2), 2, 0.1, method="leapfrog")
    with pytest.raises(NCDSError, match="unknown integrator"):
        FieldConfig(dim=2, integrator="simpson")
