"""The certified variants: potential (identity metric) and metric (learned flow metric)."""

import numpy as np
import pytest
import torch
from conftest import SMALL_TRAIN
from hypothesis import given, settings
from hypothesis import strategies as st

from ncds_drake.cli import main
from ncds_drake.evaluation.audit import AuditConfig, audit_field, audit_skill, metric_jacobians
from ncds_drake.fields.config import FieldConfig
from ncds_drake.fields.contraction_metric import MetricField
from ncds_drake.fields.jacobian import jacobian_of
from ncds_drake.fields.potential import PotentialField
from ncds_drake.training.loop import TrainConfig
from ncds_drake.training.plain import train_skill

MU = 0.05


def _random_model(kind, dim, seed, gain, chart="coupling", radial=0.0):
    """A certified model with random parameters, scaled by ``gain`` to reach large curvatures."""
    torch.manual_seed(seed)
    cfg = FieldConfig(dim=dim, hidden=(16, 16), epsilon=MU, model=kind, chart=chart, chart_layers=4, chart_width=16,
                      chart_radial=radial)
    model = (PotentialField if kind == "potential" else MetricField)(cfg, torch.randn(dim) * 0.3).double()
    with torch.no_grad():
        for p in model.parameters():
            p.add_(gain * torch.randn_like(p))
    return model


def _max_sym_eig(J):
    return torch.linalg.eigvalsh(0.5 * (J + J.transpose(1, 2)))[:, -1]


@settings(max_examples=15, deadline=None)
@given(seed=st.integers(0, 10_000), dim=st.integers(1, 4), gain=st.floats(0.0, 1.0))
def test_potential_jacobian_is_bounded_by_minus_mu(seed, dim, gain):
    model = _random_model("potential", dim, seed, gain)
    x = torch.randn(64, dim, dtype=torch.float64, generator=torch.Generator().manual_seed(seed)) * 2
    J = jacobian_of(model, x)
    assert torch.allclose(J, J.transpose(1, 2), atol=1e-9)        # a gradient field: symmetric
    assert torch.all(_max_sym_eig(J) <= -MU + 1e-9)
    with torch.no_grad():
        assert model(model.target.unsqueeze(0)).abs().max() < 1e-12  # f(x*) = 0


@pytest.mark.parametrize("radial", [0.0, 2.0])
@pytest.mark.parametrize("chart", ["coupling", "spline"])
@settings(max_examples=10, deadline=None)
@given(seed=st.integers(0, 10_000), dim=st.integers(1, 4), gain=st.floats(0.0, 0.15))
def test_metric_generalized_jacobian_is_bounded_by_minus_mu(chart, radial, seed, dim, gain):
    if chart == "spline" and dim == 1:
        return                                       # zuko's spline flow needs D >= 2 here
    model = _random_model("metric", dim, seed, gain, chart, radial)
    x = torch.randn(32, dim, dtype=torch.float64, generator=torch.Generator().manual_seed(seed))
    x[0] = model.target                              # the radial term's r = 0 branch
    x[1] = model.target + 1e-9
    F = metric_jacobians(model)(x).detach()
    designed = model.jacobian_hat(x).detach()
    if not radial:
        assert torch.equal(designed, -model.rate_matrix().detach().expand_as(designed))
    # float64 round-off grows with the conditioning of Θ = J_ψ; larger random weights (gain 0.3)
    # make flows so ill-conditioned (cond > 1e6) that float64 cannot check the identity at all
    tol = 1e-9 * (1 + torch.linalg.cond(model.chart(x)[1].detach()))
    assert torch.all((F - designed).abs().amax((1, 2)) <= tol)    # (Θ̇ + Θ ∂f/∂x)Θ⁻¹ = ∂g/∂y
    assert torch.all(_max_sym_eig(F) <= -MU + tol)
    with torch.no_grad():
        assert model(model.target.unsqueeze(0)).abs().max() < 1e-9


@pytest.mark.parametrize("dim", [1, 2, 3, 4])
def test_coupling_chart_jacobian_and_numpy_path_are_the_autograd_ones(dim):
    """J_ψ carried through the couplings equals autograd's, and the numpy query path computes
    the same ψ, J_ψ and f as torch (float64), so ``Skill.velocity`` is the audited field."""
    model = _random_model("metric", dim, 3, 0.3, radial=2.0)
    x = torch.randn(40, dim, dtype=torch.float64, generator=torch.Generator().manual_seed(1)) * 2
    y, J = (v.detach() for v in model.flow.with_jacobian(x))
    tol = 1e-11 * float(J.abs().max())                  # float64 round-off, relative to J's size
    np.testing.assert_allclose(J, jacobian_of(model.flow, x), rtol=1e-9, atol=tol)
    np.testing.assert_allclose(y, model.flow(x).detach(), rtol=1e-12, atol=1e-12)
    yn, Jn = model.flow.numpy_chart()(x.numpy())
    np.testing.assert_allclose(yn, y, rtol=1e-10, atol=1e-10)
    np.testing.assert_allclose(Jn, J, rtol=1e-9, atol=tol)
    with torch.no_grad():
        f = model(x)
    np.testing.assert_allclose(model.numpy_field()(x.numpy()), f, rtol=1e-7, atol=1e-9 * float(f.abs().max()))
    s = torch.linalg.slogdet(J.detach())
    assert torch.all(s.sign > 0)                       # orientation-preserving everywhere: det J_ψ = exp Σ s


def test_audit_flags_an_expanding_field_and_passes_a_certified_one():
    expanding = audit_field(lambda x: 0.3 * x - x ** 3, [-1, -1], [1, 1], AuditConfig(grid=10, samples=50))
    assert expanding["violations"] > 0 and expanding["verdict"].startswith("NOT CONTRACTING")
    certified = audit_field(_random_model("potential", 2, 0, 0.5), [-2, -2], [2, 2], AuditConfig(grid=10, samples=50))
    assert certified["violations"] == 0 and certified["max_eigenvalue"] <= -MU + 1e-9


@pytest.fixture(scope="module", params=["potential", "metric"])
def certified_skill(request, line_data):
    cfg = FieldConfig(dim=2, hidden=(32, 32), model=request.param)
    return train_skill(line_data, cfg, TrainConfig(**{**SMALL_TRAIN, "epochs": 15}))


def test_trained_certified_skill_learns_and_passes_its_audit(certified_skill):
    losses = certified_skill.metadata["loss_history"]
    assert np.isfinite(losses).all() and losses[-1] < 0.5 * losses[0]
    report = audit_skill(certified_skill, AuditConfig(grid=12, samples=100))
    assert report["violations"] == 0 and report["skill"]["certified"]
    assert "by construction" in report["verdict"]
    assert report["metric"] == ("identity" if certified_skill.config.model == "potential" else
                                "J_ψᵀJ_ψ (learned flow ψ)")


def test_neighbouring_trajectories_of_a_certified_skill_never_separate(certified_skill):
    rng = np.random.default_rng(3)
    lo, hi = certified_skill.dataset.bounds()
    starts = rng.uniform(lo - 10, hi + 10, size=(10, 2))
    s = certified_skill.to(torch.float64)  # float32 round-off would swamp the slow (μ = 0.01) contraction
    a = s.rollout(starts, 120)
    b = s.rollout(starts + rng.normal(size=starts.shape) * 0.05, 120)
    if certified_skill.config.model == "metric":  # distances shrink in the chart y = ψ(x)
        to_chart = lambda p: s.model.flow(torch.as_tensor(s.scaling.to_model(p.reshape(-1, 2)))).detach().numpy()  # noqa: E731
        a, b = (to_chart(p).reshape(p.shape) for p in (a, b))
    gap = np.linalg.norm(a - b, axis=-1)
    assert np.all(gap[:, 1:] <= gap[:, :-1] * (1 + 1e-6))
    assert np.all(gap[:, -1] < gap[:, 0])


def test_certified_models_train_from_the_cli(tmp_path, capsys):
    out = tmp_path / "p.skill"
    assert main(["train", "--data", "lasa:Line", "--model", "potential", "--hidden", "16,16", "--epochs", "3",
                 "--subsample", "20", "--quiet", "--out", str(out)]) == 0
    assert main(["certify", str(out), "--grid", "8", "--samples", "20", "--strict"]) == 0
    assert "by construction" in capsys.readouterr().out


def test_a_skill_file_from_before_the_radial_term_loads_with_it_off(tiny_default, tmp_path):
    """A file written before ``chart_radial`` (no such option, no β, ρ in the state) loads
    as the linear chart field; the same weights with the term on give another field."""
    from ncds_drake.skills.base import load_skill

    assert tiny_default.config.chart_radial > 0 and tiny_default.model.radial is not None
    d = tiny_default.to_dict()
    del d["model_config"]["chart_radial"]
    del d["state_dict"]["radial"]
    path = tmp_path / "before.skill"
    torch.save(d, path)
    old = load_skill(path)
    assert old.config.chart_radial == 0 and old.model.radial is None
    x = np.array([[-30.0, 10.0], [-5.0, -2.0]])
    model = old.to(torch.float64).model
    with torch.no_grad():
        y, J = model.chart(torch.as_tensor((x - old.scaling.center) / old.scale))
        y_star = model.flow(model.target[None])
        linear = old.scale * torch.linalg.solve(J, -(y - y_star) @ model.rate_matrix().T)
    np.testing.assert_allclose(old.velocity(x), linear.numpy(), rtol=1e-6)
    assert np.abs(old.velocity(x) - tiny_default.velocity(x)).max() > 1e-3 * np.abs(linear.numpy()).max()
