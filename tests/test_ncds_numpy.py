"""The NCDS field's numpy twin (fields/ncds_numpy.py) computes what the torch field computes:
every Jacobian form, regulariser, anchor and activation, with and without a condition, in
float64 to rounding and in float32 to float32's precision; the conditional skill and a
plain NCDS skill answer through it."""

import itertools

import numpy as np
import pytest
import torch

from ncds_drake.fields.build import build_field
from ncds_drake.fields.config import FieldConfig
from ncds_drake.fields.ncds_numpy import numpy_ncds

D, C, B = 3, 2, 5


def model(dtype=torch.float64, **options):
    torch.manual_seed(1)
    field = build_field(FieldConfig(dim=D, hidden=(16, 16), **options), target=torch.tensor([0.2, -0.1, 0.3]))
    with torch.no_grad():   # move the learned anchor and ẋ0 off their start so they count
        for name in ("x0", "xdot0"):
            value = getattr(field, name)
            if isinstance(value, torch.nn.Parameter):
                value.add_(torch.randn(D) * 0.3)
    return field.to(dtype).eval()


def inputs(dtype):
    rng = np.random.default_rng(0)
    return rng.normal(size=(B, D)), rng.normal(size=(B, C)), rng.normal(size=(B, D))


CASES = [dict(jacobian=j, anchor=a) for j, a in itertools.product(("symmetric", "asymmetric", "unconstrained"),
                                                                    ("target", "learned", "pinned"))]
CASES += [dict(regulariser=r) for r in ("state-independent", "state-dependent", "eigenvalue")]
CASES += [dict(activation=a) for a in ("softplus", "sigmoid", "relu")]


@pytest.mark.parametrize("options", CASES, ids=lambda o: "-".join(o.values()))
@pytest.mark.parametrize("conditional", [False, True], ids=["plain", "conditional"])
def test_the_twin_equals_the_torch_field_in_float64(options, conditional):
    field = model(condition_dim=C if conditional else 0, **options)
    twin = numpy_ncds(field)
    x, condition, target = inputs(np.float64)
    with torch.no_grad():
        if conditional:
            want = field(torch.from_numpy(x), condition=torch.from_numpy(condition), target=torch.from_numpy(target))
            got = twin(x, condition, target)
        else:
            want, got = field(torch.from_numpy(x)), twin(x)
    assert got.dtype == np.float64 and got.shape == (B, D)
    np.testing.assert_allclose(got, want.numpy(), rtol=1e-11, atol=1e-12)


def test_one_condition_for_every_row_and_the_training_target():
    field = model(condition_dim=C, anchor="pinned")
    x, condition, _ = inputs(np.float64)
    with torch.no_grad():
        want = field(torch.from_numpy(x), condition=torch.from_numpy(condition[:1]).expand(B, -1))
    np.testing.assert_allclose(numpy_ncds(field)(x, condition[0]), want.numpy(), rtol=1e-11, atol=1e-12)


def test_the_float32_twin_agrees_to_float32_precision():
    field = model(torch.float32, condition_dim=C, jacobian="asymmetric", anchor="learned")
    x, condition, target = inputs(np.float32)
    with torch.no_grad():
        want = field.double()(torch.from_numpy(x), condition=torch.from_numpy(condition),
                              target=torch.from_numpy(target)).numpy()
    got = numpy_ncds(field.float(), np.float32)(x, condition, target)
    assert got.dtype == np.float64
    assert np.abs(got - want).max() <= 1e-5 * np.abs(want).max()
    assert np.abs(got - want).max() > 0           # it did run in float32


def test_no_twin_for_an_ode_integrator():
    assert numpy_ncds(model(integrator="dopri5")) is None


def test_the_conditional_skill_answers_through_the_twin(bundled):
    skill = bundled["vision_grasp"]
    assert skill.fast_field is not None
    encoded, x_star = skill.encode_condition(skill.condition_of(1))
    x = skill.tasks[1].positions[0][::25]
    fast = np.array([skill.velocity_at(p, encoded, x_star) for p in x])
    twin, skill.fast_field = skill.fast_field, None
    try:
        torch_path = np.array([skill.velocity_at(p, encoded, x_star) for p in x])
    finally:
        skill.fast_field = twin
    assert np.abs(fast - torch_path).max() <= 1e-5 * np.abs(torch_path).max()


def test_a_plain_ncds_skill_answers_through_the_twin_in_its_dtype(line_skill):
    assert line_skill.config.model == "ncds" and line_skill.fast_field is not None
    x = line_skill.dataset.positions[0][::20]
    with torch.no_grad():
        want = line_skill.field(torch.as_tensor(x, dtype=torch.float64).to(line_skill.dtype)).double().numpy()
    got = line_skill.velocity(x)
    assert np.abs(got - want).max() <= 1e-5 * np.abs(want).max()
    wide = line_skill.to(torch.float64)
    with torch.no_grad():
        exact = wide.field(torch.as_tensor(x, dtype=torch.float64)).numpy()
    np.testing.assert_allclose(wide.velocity(x), exact, rtol=1e-11, atol=1e-12 * np.abs(exact).max())
    assert numpy_ncds(model(condition_dim=C)) is not None and model(condition_dim=C).numpy_field() is None
