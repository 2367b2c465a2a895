"""Regularisers of ε and the asymmetric Jacobian (paper Sec. Regularization, Asymmetry)."""

import numpy as np
import pytest
import torch
from conftest import SMALL_MODEL, SMALL_TRAIN

from ncds_drake.cli import main
from ncds_drake.errors import NCDSError
from ncds_drake.fields.config import FieldConfig
from ncds_drake.fields.ncds import NCDS
from ncds_drake.fields.regularisation import REGULARISERS, capped_spread_loss
from ncds_drake.training.loop import TrainConfig
from ncds_drake.training.plain import train_skill


@pytest.mark.parametrize("reg", REGULARISERS)
@pytest.mark.parametrize("jacobian", ["symmetric", "asymmetric"])
def test_each_form_trains_and_keeps_epsilon_positive(line_data, reg, jacobian):
    cfg = FieldConfig(dim=2, regulariser=reg, jacobian=jacobian, beta=0.05, **SMALL_MODEL)
    skill = train_skill(line_data, cfg, TrainConfig(**{**SMALL_TRAIN, "epochs": 10}))
    losses = skill.metadata["loss_history"]
    assert np.isfinite(losses).all() and losses[-1] < losses[0]
    x = torch.as_tensor(skill.scaling.to_model(np.random.default_rng(0).uniform(-20, 60, (200, 2))),
                        dtype=torch.float32)
    with torch.no_grad():
        eps = skill.model.epsilon(x)
        J = skill.model.jacobian_hat(x)
    assert torch.all(eps > 0)
    sym_max = torch.linalg.eigvalsh(0.5 * (J + J.transpose(1, 2)))[:, -1]
    assert torch.all(sym_max < 0)


def test_state_independent_epsilon_spreads_under_its_loss(line_data):
    cfg = FieldConfig(dim=2, regulariser="state-independent", beta=1.0, spread_cap=0.5, **SMALL_MODEL)
    skill = train_skill(line_data, cfg, TrainConfig(**{**SMALL_TRAIN, "epochs": 15}))
    eps = skill.model.epsilon(torch.zeros(1, 2)).detach()
    start = skill.model.regulariser.__class__(2, 0.01, 1.0, 0.5).forward(None).detach()
    assert abs(start[1] - start[0] - 0.25) < 1e-6  # started at half the cap
    assert abs(eps[0] - eps[1]) > 0.3             # pushed further apart by the loss
    assert abs(eps[0] - eps[1]) < 0.5 + 0.2       # and not far beyond the cap: the loss is bounded


def test_epsilon_floor_bounds_the_learned_epsilon(line_data):
    cfg = FieldConfig(dim=2, regulariser="state-independent", beta=1.0, spread_cap=0.5, epsilon_floor=0.01,
                     **SMALL_MODEL)
    skill = train_skill(line_data, cfg, TrainConfig(**{**SMALL_TRAIN, "epochs": 15}))
    assert torch.all(skill.model.epsilon(torch.zeros(1, 2)) >= 0.01)
    with pytest.raises(NCDSError, match="epsilon_floor"):
        FieldConfig(dim=2, epsilon_floor=0.5)


def test_capped_spread_loss_is_bounded_below():
    values = torch.tensor([[0.0, 100.0, -50.0, 3.0]])
    assert capped_spread_loss(values, beta=2.0, cap=1.5) == pytest.approx(-2.0 * 3 * 1.5 ** 2)
    assert capped_spread_loss(torch.ones(1, 3), beta=2.0, cap=1.5) == 0.0


def test_eigenvalue_loss_back_propagates():
    torch.manual_seed(0)
    model = NCDS(FieldConfig(dim=3, regulariser="eigenvalue", hidden=(16,), beta=1.0))
    loss = model.regularisation_loss(torch.randn(32, 3))
    loss.backward()
    assert loss.item() < 0
    assert model.jacobian_net.net[0].weight.grad.abs().sum() > 0


@pytest.mark.parametrize("dim", [2, 3, 5])
def test_skew_part_is_exactly_skew_and_leaves_the_symmetric_part(dim):
    torch.manual_seed(dim)
    asym = NCDS(FieldConfig(dim=dim, jacobian="asymmetric", hidden=(16,))).double()
    sym = NCDS(FieldConfig(dim=dim, hidden=(16,))).double()
    sym.jacobian_net.load_state_dict(asym.jacobian_net.state_dict())
    x = torch.randn(50, dim, dtype=torch.float64)
    with torch.no_grad():
        A = asym.skew_net(x)
        Ja, Js = asym.jacobian_hat(x), sym.jacobian_hat(x)
    assert torch.equal(A, -A.transpose(1, 2))
    assert A.abs().max() > 0
    assert torch.allclose(0.5 * (Ja + Ja.transpose(1, 2)), Js, atol=1e-12)


def test_bad_forms_are_rejected():
    with pytest.raises(NCDSError, match="unknown regulariser 'l2'.*state-independent"):
        FieldConfig(dim=2, regulariser="l2")
    with pytest.raises(NCDSError, match="unknown Jacobian form"):
        FieldConfig(dim=2, jacobian="skew")
    with pytest.raises(NCDSError, match="needs D >= 2"):
        FieldConfig(dim=1, jacobian="asymmetric")
    with pytest.raises(NCDSError, match="spread_cap"):
        FieldConfig(dim=2, spread_cap=0.0)


def test_cli_trains_a_regularised_asymmetric_skill(tmp_path):
    out = tmp_path / "s.skill"
    assert main(["train", "--data", "lasa:Line", "--out", str(out), "--reg", "state-independent",
                 "--jacobian", "asymmetric", "--hidden", "16,16", "--epochs", "3", "--subsample", "20",
                 "--quiet"]) == 0
    from ncds_drake.skills.plain import Skill
    s = Skill.load(out)
    assert s.config.regulariser == "state-independent" and s.config.jacobian == "asymmetric"
    assert main(["certify", str(out), "--grid", "5", "--samples", "20"]) == 0
