"""The Skill contract: every bundled file and a fresh skill of every kind answers it."""

import inspect
from pathlib import Path

import numpy as np
import pytest
import torch

from ncds_drake import Skill, SkillBase, load_skill
from ncds_drake.errors import NCDSError, SkillFileError

SKILLS = Path(__file__).resolve().parent.parent / "models" / "skills"
FRESH = ["line_skill", "pose_latent", "pose_modulated", "shape_conditional", "shape_conditional_latent"]
KINDS = {"line_skill": "plain", "pose_latent": "latent", "pose_modulated": "modulated",
         "shape_conditional": "conditional", "shape_conditional_latent": "conditional-latent"}


def a_condition(skill):
    """A valid condition of the skill (None for an unconditional one)."""
    if skill.kind == "modulated":
        return skill.field.centres() + 0.005
    return skill.condition_of(1 if getattr(skill, "n_tasks", len(getattr(skill, "tasks", [0]))) > 1 else 0) \
        if skill.is_conditional else None


def states(skill, n=4):
    """n demonstration states away from the target (at the target of a pose skill the decoder's
    orientation head b is not C¹, and its second derivative there is not an audit point)."""
    x = np.concatenate([p[: len(p) * 4 // 5] for p in skill.dataset.positions])
    return x[np.linspace(0, len(x) - 1, n).astype(int)]


@pytest.fixture(params=[p.name for p in sorted(SKILLS.glob("*.skill"))] + FRESH)
def skill(request, bundled):
    name = request.param
    return bundled[Path(name).stem] if name.endswith(".skill") else request.getfixturevalue(name)


def test_it_is_a_skill_with_its_identity(skill):
    assert isinstance(skill, SkillBase)
    assert skill.kind in ("plain", "latent", "conditional", "conditional-latent", "modulated")
    assert isinstance(skill.dim, int) and skill.dim == skill.dataset.dim
    assert skill.units == skill.dataset.units
    assert skill.target.shape == (skill.dim,) and np.all(np.isfinite(skill.target))
    assert skill.dtype in (torch.float32, torch.float64)
    assert skill.is_latent == (skill.kind in ("latent", "conditional-latent", "modulated"))
    assert skill.is_conditional == (skill.kind in ("conditional", "conditional-latent", "modulated"))


def test_fresh_skills_are_of_every_kind(request):
    assert {request.getfixturevalue(n).kind for n in FRESH} == set(KINDS.values())
    for n in FRESH:
        assert request.getfixturevalue(n).kind == KINDS[n]


def test_queries_have_the_shapes_of_a_state_and_of_a_batch(skill):
    c, x = a_condition(skill), states(skill)
    D = skill.dim
    assert skill.velocity(x[0], condition=c).shape == (D,)
    assert skill.velocity(x, condition=c).shape == (len(x), D)
    assert skill.jacobian(x[0], condition=c).shape == (D, D)
    assert skill.jacobian(x[:2], condition=c).shape == (2, D, D)
    assert skill.rollout(x[0], 3, condition=c).shape == (4, D)
    assert skill.rollout(x[:2], 3, condition=c).shape == (2, 4, D)
    one = skill.velocity(x[:1], condition=c)[0]
    assert np.allclose(skill.velocity(x[0], condition=c), one, atol=1e-6)


def test_the_jacobian_is_that_of_the_velocity(skill):
    """∂f/∂x by autograd equals central differences of velocity() (float64 copy)."""
    c, x = a_condition(skill), states(skill, 2)[1]
    s64 = skill.to(torch.float64)
    assert s64.dtype == torch.float64
    h = 1e-6 * max(1.0, float(np.abs(x).max()))
    fd = np.stack([(s64.velocity(x + h * e, condition=c) - s64.velocity(x - h * e, condition=c)) / (2 * h)
                   for e in np.eye(skill.dim)], axis=1)
    J = s64.jacobian(x, condition=c)
    assert np.abs(J - fd).max() <= 1e-4 * max(1.0, np.abs(fd).max())


def test_save_and_load_round_trip(skill, tmp_path):
    if isinstance(skill, Skill) and type(skill).__name__ == "BoundSkill":
        pytest.skip("a bound skill is saved through its parent")
    path = skill.save(tmp_path / "s.skill")
    again = load_skill(path)
    assert type(again) is type(skill) and again.kind == skill.kind
    assert isinstance(Skill.load(path), SkillBase)          # the friendly name reads every kind
    c, x = a_condition(skill), states(skill)
    assert np.abs(again.velocity(x, condition=c) - skill.velocity(x, condition=c)).max() <= 1e-6
    assert np.array_equal(again.target, skill.target)


def test_arguments_after_steps_are_keyword_only(skill):
    for name in ("velocity", "jacobian"):
        params = inspect.signature(getattr(skill, name)).parameters
        assert params["condition"].kind is inspect.Parameter.KEYWORD_ONLY
    params = inspect.signature(skill.rollout).parameters
    assert [p for p in params if params[p].kind is not inspect.Parameter.KEYWORD_ONLY] == ["x0", "steps"]
    x = states(skill)[0]
    with pytest.raises(TypeError):
        skill.rollout(x, 3, 0.01)
    with pytest.raises(TypeError):
        skill.velocity(x, a_condition(skill))


def test_bind(skill):
    c, x = a_condition(skill), states(skill)
    if not skill.is_conditional:
        assert skill.bind(None) is skill
        with pytest.raises(NCDSError, match="not conditional"):
            skill.bind(np.zeros(2))
        with pytest.raises(NCDSError, match="not conditional"):
            skill.velocity(x, condition=np.zeros(2))
        return
    bound = skill.bind(c)
    assert isinstance(bound, SkillBase) and bound.dim == skill.dim
    assert np.allclose(bound.velocity(x), skill.velocity(x, condition=c), atol=1e-5)
    assert np.allclose(bound.rollout(x[0], 5, dt=0.01), skill.rollout(x[0], 5, dt=0.01, condition=c), atol=1e-4)
    if skill.kind != "modulated":            # the obstacles are optional: None is the field's own
        assert not bound.is_conditional
        with pytest.raises(NCDSError):
            skill.velocity(x)
        assert np.allclose(bound.target, skill.target_for(c) if hasattr(skill, "target_for") else bound.target)


def test_bad_states_name_what_was_expected(skill):
    c = a_condition(skill)
    with pytest.raises(NCDSError, match=f"D={skill.dim}"):
        skill.velocity(np.zeros(skill.dim + 1), condition=c)
    bad = states(skill)[0].copy()
    bad[0] = np.nan
    with pytest.raises(NCDSError, match="NaN"):
        skill.velocity(bad, condition=c)


def test_a_file_of_an_unknown_kind_is_refused(tmp_path, line_skill):
    d = line_skill.to_dict()
    d["kind"] = "telepathic"
    path = tmp_path / "odd.skill"
    torch.save(d, path)
    with pytest.raises(SkillFileError, match="unknown skill kind 'telepathic'"):
        load_skill(path)
