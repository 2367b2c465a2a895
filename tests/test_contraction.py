"""Ĵ = −(JᵀJ + εI) is negative definite for any parameters and inputs (eq. Jacobian_simple)."""

import numpy as np
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from ncds_drake.fields.config import FieldConfig
from ncds_drake.fields.contraction import JacobianNetwork, apply_negative_definite, negative_definite
from ncds_drake.fields.ncds import NCDS


@settings(max_examples=40, deadline=None)
@given(dim=st.integers(1, 6), seed=st.integers(0, 10_000), scale=st.floats(0.1, 20.0),
       eps=st.floats(1e-4, 1.0), activation=st.sampled_from(["tanh", "softplus", "sigmoid", "relu"]))
def test_designed_jacobian_is_negative_definite(dim, seed, scale, eps, activation):
    torch.manual_seed(seed)
    net = JacobianNetwork(dim, (16, 16), activation).double()
    with torch.no_grad():
        for p in net.parameters():
            p.mul_(scale)
    x = torch.randn(64, dim, dtype=torch.float64) * scale
    J_hat = negative_definite(net(x), torch.full((dim,), eps, dtype=torch.float64))
    eig = torch.linalg.eigvalsh(0.5 * (J_hat + J_hat.transpose(1, 2)))
    assert torch.all(eig <= -eps * (1 - 1e-9) + 1e-9 * eig.abs().max())


def test_matrix_free_product_matches_matrix():
    torch.manual_seed(0)
    J = torch.randn(10, 3, 3, dtype=torch.float64)
    eps = torch.tensor([0.1, 0.2, 0.3], dtype=torch.float64)
    v = torch.randn(10, 3, dtype=torch.float64)
    expected = (negative_definite(J, eps) @ v.unsqueeze(-1)).squeeze(-1)
    assert torch.allclose(apply_negative_definite(J, eps, v), expected)


def test_model_designed_jacobian_bound():
    model = NCDS(FieldConfig(dim=4, hidden=(20,), epsilon=0.05))
    with torch.no_grad():
        eig = torch.linalg.eigvalsh(model.jacobian_hat(torch.randn(100, 4)))
    assert eig.max().item() <= -0.05 + 1e-6
    assert np.isfinite(eig.numpy()).all()
