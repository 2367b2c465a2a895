"""The fast queries: the numpy spline, flows and latent / modulated queries against zuko,
autograd and the eager float64 query; the compiled query and its on-disk cache (keys,
stale and foreign entries, a folder that cannot be written); the scenarios' field rates."""

import dataclasses
import json
import warnings

import numpy as np
import pytest
import torch
from conftest import SMALL_TRAIN
from zuko.transforms import MonotonicRQSTransform

from ncds_drake.compiled import Cache, CacheWarning, cache_folder, compile_query
from ncds_drake.compiled import query as compiled_query
from ncds_drake.compiled.cache import entry_key, entry_name
from ncds_drake.data import load_lasa
from ncds_drake.errors import NCDSError
from ncds_drake.export.parity import relative_error
from ncds_drake.fields.config import default_config
from ncds_drake.latent import rqs
from ncds_drake.query.latent import LatentQuery, box_to_ball_tangent
from ncds_drake.query.safety import SafetyQuery
from ncds_drake.safety.field import SafetyConfig, SafetyField
from ncds_drake.safety.riemann import GaussianObstacle
from ncds_drake.skills import LatentSkill, ModulatedSkill
from ncds_drake.training.latent import latent_dataset
from ncds_drake.training.loop import TrainConfig
from ncds_drake.training.plain import train_skill

BINS, BOUND = 10, 10.0


def eager64(skill, x, centres=None) -> list:
    """The eager torch query of ``skill`` in float64 at states x, as numpy arrays."""
    reference = skill.to(torch.float64)
    with torch.no_grad():
        if skill.kind == "modulated":
            return [t.numpy() for t in reference.query(torch.as_tensor(x, dtype=torch.float64), centres)]
        return [t.numpy() for t in reference.query(torch.as_tensor(x, dtype=torch.float64))]


def samples(skill, step: int = 30) -> np.ndarray:
    return np.concatenate([p[::step] for p in skill.dataset.positions])


@pytest.fixture(scope="module")
def coupling_latent(pose_latent, pose_data):
    """A latent skill whose latent field is the default metric model on a (small) coupling chart,
    trained briefly on the pose VAE's codes (the orientation head is in the chart)."""
    codes = latent_dataset(pose_latent.vae, pose_data)
    latent = train_skill(codes, default_config(codes, chart_layers=2, chart_width=16), TrainConfig(**SMALL_TRAIN))
    return LatentSkill(pose_latent.vae, latent, pose_data, {}, {"rate": pose_latent.transition_rate,
                                                                 "tolerance": pose_latent.manifold_tolerance},
                       pose_latent.variance)


# The spline, in closed form, against zuko and autograd.
def zuko_spline(p: torch.Tensor) -> MonotonicRQSTransform:
    return MonotonicRQSTransform(p[..., :BINS], p[..., BINS:2 * BINS], p[..., 2 * BINS:], bound=BOUND)


def test_the_spline_and_its_inverse_are_zukos(rng):
    p = torch.as_tensor(rng.normal(0, 2, (64, 3, 3 * BINS - 1)))
    x = torch.as_tensor(rng.normal(0, 6, (64, 3)))
    x[0, 0], x[1, 1], x[2, 2] = 12.0, -11.0, BOUND          # outside (identity) and on the bound
    K, _ = rqs.knots(p.numpy(), BINS, BOUND)
    y, _ = rqs.forward(K, x.numpy())
    np.testing.assert_allclose(y, zuko_spline(p)(x).numpy(), rtol=1e-12, atol=1e-12)
    back, _ = rqs.inverse(K, y)
    np.testing.assert_allclose(back, zuko_spline(p).inv(torch.as_tensor(y)).numpy(), rtol=1e-10, atol=1e-10)
    np.testing.assert_allclose(back, x.numpy(), atol=1e-9)


def test_the_spline_tangent_is_autograds_in_the_input_and_the_knots(rng):
    """The hand-written derivative, ≤ 1e-6 relative in float64 (forward mode through zuko's
    parametrisation, at forward and at inverse points)."""
    p = torch.as_tensor(rng.normal(0, 2, (64, 3, 3 * BINS - 1)))
    x = torch.as_tensor(rng.normal(0, 6, (64, 3)))
    x[0, 0] = 12.0
    tp, tx = torch.as_tensor(rng.normal(size=p.shape)), torch.as_tensor(rng.normal(size=x.shape))
    _, reference = torch.func.jvp(lambda p, x: zuko_spline(p)(x), (p, x), (tp, tx))
    K, saved = rqs.knots(p.numpy(), BINS, BOUND)
    K_t = rqs.knot_tangent(K, saved, tp.numpy()[None])
    y, at_forward = rqs.forward(K, x.numpy())
    _, at_inverse = rqs.inverse(K, y)
    scale = np.abs(reference.numpy()).max()
    for point in (at_forward, at_inverse):
        t = rqs.tangent(point, K_t, tx.numpy()[None])[0]
        assert np.abs(t - reference.numpy()).max() <= 1e-6 * scale
    only_input = rqs.tangent(at_forward, np.zeros_like(K_t), tx.numpy()[None])[0]
    _, d_input = torch.func.jvp(lambda x: zuko_spline(p)(x), (x,), (tx,))
    assert np.abs(only_input - d_input.numpy()).max() <= 1e-6 * np.abs(d_input.numpy()).max()


# The flows' numpy twins.
def test_the_injective_flow_twin_and_its_push_forward(pose_latent):
    vae = pose_latent.to(torch.float64).vae
    x̃ = vae.to_flow(torch.as_tensor(samples(pose_latent)))
    flow = vae.flow.numpy_flow()
    with torch.no_grad():
        u_ref = vae.flow.inverse(x̃)
    u, saved = flow.inverse(x̃.numpy())
    np.testing.assert_allclose(u, u_ref.numpy(), atol=1e-10)
    np.testing.assert_allclose(flow.forward(u)[0], x̃.numpy(), atol=1e-10)
    u_dot = torch.as_tensor(np.random.default_rng(1).normal(size=u.shape))
    _, reference = torch.func.jvp(vae.flow, (u_ref,), (u_dot,))
    for t in (flow.push_forward(saved, u_dot.numpy()[None])[0], flow.forward(u, u_dot.numpy()[None])[1][0]):
        assert np.abs(t - reference.detach().numpy()).max() <= 1e-9 * np.abs(reference.detach().numpy()).max()


def test_the_spline_chart_twin_gives_psi_and_its_jacobian(bundled, rng):
    chart = bundled["pose"].latent.to(torch.float64).model.flow
    x = torch.as_tensor(rng.normal(0, 1.5, (40, 2)))
    y_ref, J_ref = (t.detach() for t in chart.with_jacobian(x))
    y, J = chart.numpy_flow().with_jacobian(x.numpy())
    np.testing.assert_allclose(y, y_ref.numpy(), atol=1e-12)
    assert np.abs(J - J_ref.numpy()).max() <= 1e-10 * np.abs(J_ref.numpy()).max()


# The latent query: numpy against eager float64.
@pytest.mark.parametrize("name", ["pose_latent", "coupling_latent", "pose", "panda_v", "reach"])
def test_the_numpy_latent_query_is_the_eager_float64_one(name, request, bundled):
    """Latent fields: the paper's NCDS (torch inside), the metric model on the coupling chart
    (its numpy path) and on the spline chart (the twin); with and without orientation."""
    skill = bundled[name] if name in bundled else request.getfixturevalue(name)
    x = samples(skill)
    x = np.concatenate([x, x + np.random.default_rng(0).normal(0, 0.02, x.shape)])   # off the manifold too
    v, u = LatentQuery(skill)(x)
    v_ref, u_ref = eager64(skill, x)
    assert relative_error(v, v_ref) <= 1e-9
    np.testing.assert_allclose(u, u_ref, atol=1e-9)


def test_velocity_and_the_system_use_the_checked_numpy_query(coupling_latent):
    skill = LatentSkill(coupling_latent.vae, coupling_latent.latent, coupling_latent.dataset, {},
                        {"rate": coupling_latent.transition_rate, "tolerance": coupling_latent.manifold_tolerance})
    x = samples(skill, 50)
    v = skill.velocity(x)
    assert skill.fast is not None and skill.fast_error <= 1e-9
    assert relative_error(v, eager64(skill, x)[0]) <= 1e-9
    np.testing.assert_allclose(skill.velocity(x[0]), v[0])


def test_a_numpy_query_that_differs_from_eager_is_refused(coupling_latent, monkeypatch):
    skill = coupling_latent.to(torch.float32)
    honest = LatentQuery.__call__
    monkeypatch.setattr(LatentQuery, "__call__", lambda self, x: (honest(self, x)[0] * (1 + 1e-4), honest(self, x)[1]))
    with pytest.raises(NCDSError, match="differs from the eager one"):
        skill.velocity(skill.target)


def test_a_rotation_outside_the_first_cover_is_refused(bundled):
    x = bundled["pose"].target.copy()
    x[3:] = [3.2, 0.0, 0.0]
    with pytest.raises(NCDSError, match="first cover"):
        LatentQuery(bundled["pose"])(x[None])


def test_the_orientation_heads_zero_matches_autograd(bundled):
    """b is not differentiable at 0 (its directional derivative there depends on the direction
    of approach); at exactly 0 the head's tangent is the identity, as autograd through
    latent.lie's safe branch gives it, and the query there is finite."""
    from ncds_drake.latent.lie import box_to_ball
    dw = np.random.default_rng(3).normal(size=(5, 3))
    _, reference = torch.func.jvp(box_to_ball, (torch.zeros(5, 3, dtype=torch.float64),), (torch.as_tensor(dw),))
    np.testing.assert_array_equal(box_to_ball_tangent(np.zeros((5, 3)), dw), reference.numpy())
    skill = bundled["pose"]
    x = skill.target.copy()
    x[3:] = 0.0
    v, u = LatentQuery(skill)(x[None])
    assert np.all(np.isfinite(v)) and np.all(np.isfinite(u))


# The modulated query.
def reach_modulated(bundled, **config) -> ModulatedSkill:
    reach = bundled["reach"]
    demo = reach.dataset.positions[0]
    return ModulatedSkill(SafetyField(reach, [GaussianObstacle(tuple(demo[100, :3]), radius=0.04)],
                                      SafetyConfig(**config)))


def test_the_numpy_modulated_query_is_the_eager_float64_one(bundled, pose_modulated):
    for skill in (reach_modulated(bundled), pose_modulated):
        x = samples(skill, 20)
        demo = skill.dataset.positions[0]
        for centres in (skill.field.centres(), demo[len(demo) // 3, :3][None]):       # the sphere moved
            v, u, S = skill.fast_query(x, centres)
            v_ref, u_ref, S_ref = eager64(skill, x, centres)
            assert relative_error(v, v_ref) <= 1e-9
            np.testing.assert_allclose(u, u_ref, atol=1e-9)
            np.testing.assert_allclose(S, S_ref, rtol=1e-9, atol=1e-9)
        assert skill.fast_error <= 1e-9


def test_the_closed_form_safety_gradient_is_autograds(pose_modulated):
    field = pose_modulated.to(torch.float64).field
    z = torch.as_tensor(pose_modulated.skill.encode(samples(pose_modulated, 15)))
    with torch.no_grad():
        S_ref, grad_ref = field.distance_and_gradient(z)
    S, grad = SafetyQuery(pose_modulated.field, LatentQuery(pose_modulated.skill)).guards(z.numpy(), field.centres())
    np.testing.assert_allclose(S, S_ref.numpy(), rtol=1e-9, atol=1e-9)
    assert np.abs(grad - grad_ref.numpy()).max() <= 1e-8 * np.abs(grad_ref.numpy()).max()
    pose_modulated.field.compile()          # the same S and ∇S for the field's own queries
    try:
        with torch.no_grad():
            S_fast, grad_fast = pose_modulated.field.distance_and_gradient(z.float())
        np.testing.assert_allclose(grad_fast.numpy(), grad, rtol=1e-12, atol=1e-12)
    finally:
        pose_modulated.field.fast = None


def test_no_obstacles_and_the_tangential_field(bundled, pose_latent):
    free = ModulatedSkill(SafetyField(pose_latent, []))
    x = samples(free, 40)
    v, u, S = free.fast_query(x)
    assert relative_error(v, eager64(free, x)[0]) <= 1e-9 and np.all(S[:, 1] == SafetyField.far)
    tangential = reach_modulated(bundled, tangential=True)      # not in the numpy path: answered eagerly
    x = samples(tangential, 60)
    v = tangential.velocity(x)
    assert tangential.fast is False
    with torch.no_grad():
        reference = tangential.query(torch.as_tensor(x, dtype=torch.float32))[0].double().numpy()
    np.testing.assert_allclose(v, reference)


def test_a_bound_modulated_skill_shares_its_fast_query(bundled):
    skill = reach_modulated(bundled)
    demo = skill.dataset.positions[0]
    skill.velocity(demo[0])
    moved = skill.bind(demo[120, :3])
    assert moved.fast is skill.fast
    np.testing.assert_allclose(moved.velocity(demo[0]), skill.velocity(demo[0], condition=demo[120, :3]))


def test_the_drake_systems_answer_with_the_fast_query(bundled):
    from pydrake.systems.analysis import Simulator
    from pydrake.systems.framework import DiagramBuilder
    from pydrake.systems.primitives import ConstantVectorSource

    from ncds_drake.systems import skill_system
    skill = reach_modulated(bundled)
    x = skill.dataset.positions[1][40]
    builder = DiagramBuilder()
    system = builder.AddSystem(skill_system(skill))
    builder.Connect(builder.AddSystem(ConstantVectorSource(x)).get_output_port(), system.GetInputPort("state"))
    builder.Connect(builder.AddSystem(ConstantVectorSource(skill.field.centres().ravel())).get_output_port(),
                    system.GetInputPort("obstacles"))
    simulator = Simulator(builder.Build())
    simulator.AdvanceTo(0.02)
    context = system.GetMyContextFromRoot(simulator.get_context())
    v, u, S = skill.fast_query(x[None])
    np.testing.assert_allclose(system.GetOutputPort("velocity").Eval(context), v[0], rtol=1e-12)
    np.testing.assert_allclose(system.GetOutputPort("safety").Eval(context), S[0], rtol=1e-12)
    np.testing.assert_allclose(system.GetOutputPort("latent_state").Eval(context), u[0, :2], rtol=1e-12)


# The compile cache.
def test_the_cache_folder_is_the_environments(monkeypatch, tmp_path):
    monkeypatch.setenv("NCDS_DRAKE_CACHE", str(tmp_path / "mine"))
    assert cache_folder() == tmp_path / "mine"
    monkeypatch.delenv("NCDS_DRAKE_CACHE")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert cache_folder() == tmp_path / "xdg" / "ncds-drake"


def test_the_key_follows_the_weights_the_kind_and_nothing_else(bundled, tmp_path):
    skill = bundled["pose"]
    key = entry_key("latent-query", compiled_query.content(skill))
    again = entry_key("latent-query", compiled_query.content(type(skill).load(skill.save(tmp_path / "p.skill"))))
    assert key == again and entry_name(key) == entry_name(again)
    assert {"torch", "cpu", "isa", "ncds_drake"} <= set(key)
    changed = skill.to(torch.float32)
    with torch.no_grad():
        next(changed.vae.flow.parameters()).view(-1)[0] += 1e-3
    assert entry_key("latent-query", compiled_query.content(changed))["content"] != key["content"]
    assert entry_key("plain-query", compiled_query.content(skill)) != key
    modulated, moved = reach_modulated(bundled), None
    moved = modulated.bind(modulated.dataset.positions[0][50, :3])     # centres are an input, not the key
    assert entry_key("modulated-query", compiled_query.content(moved)) == \
        entry_key("modulated-query", compiled_query.content(modulated))


def test_stale_and_foreign_entries_are_no_entries(tmp_path, bundled):
    cache = Cache(tmp_path)
    key = entry_key("latent-query", {"weights": [1.0, 2.0]})
    package, record = cache.paths(key)
    package.write_bytes(b"not a package")
    assert cache.lookup(key) is None                                  # no record
    record.write_text("{ truncated")
    assert cache.lookup(key) is None                                  # unreadable record
    record.write_text(json.dumps({"key": {**key, "torch": "0.0"}}))
    assert cache.lookup(key) is None                                  # another torch made it
    record.write_text(json.dumps({"key": key}))
    assert cache.lookup(key) == (package, {"key": key})
    cache.discard(key)
    assert not package.exists() and not record.exists()


def test_a_cache_that_cannot_be_written_warns_once_and_keeps_the_package(tmp_path):
    (tmp_path / "file").write_text("")
    cache = Cache(tmp_path / "file" / "cache")               # a folder below a file: never writable
    package = tmp_path / "query.pt2"
    package.write_bytes(b"package bytes")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        kept = cache.store(entry_key("plain-query", {}), package, {})
    assert len(caught) == 1 and caught[0].category is CacheWarning and "\n" not in str(caught[0].message)
    assert kept.read_bytes() == b"package bytes"


@pytest.fixture(scope="module")
def tiny():
    """A one-layer default skill (the smallest graph to compile)."""
    data = load_lasa("Angle")
    return train_skill(data, default_config(data, chart_layers=1, chart_width=8), TrainConfig(**SMALL_TRAIN))


@pytest.fixture(scope="module")
def compiled_tiny(tiny, tmp_path_factory):
    """(cache, the query compiled into it): one real AOTInductor compile."""
    cache = Cache(tmp_path_factory.mktemp("cache"))
    return cache, compile_query(tiny, cache=cache)


def test_a_second_compile_loads_from_the_cache_with_the_same_answers(tiny, compiled_tiny):
    cache, first = compiled_tiny
    assert not first.info["loaded_from_cache"] and first.info["parity"] <= 1e-10
    second = compile_query(tiny, cache=cache)
    assert second.info["loaded_from_cache"] and second.path == first.path
    x = compiled_query.inputs(tiny)
    np.testing.assert_array_equal(second(x), first(x))
    assert relative_error(second(x), tiny.to(torch.float64).velocity(x)) <= 1e-10


def test_a_broken_or_foreign_entry_is_rebuilt_not_trusted(tiny, compiled_tiny, tmp_path, monkeypatch):
    cache, first = compiled_tiny
    copy = Cache(tmp_path)
    key = entry_key("plain-query", compiled_query.content(tiny))
    package, record = copy.paths(key)
    package.write_bytes(first.path.read_bytes()[:5000])                # truncated
    record.write_text(json.dumps({"key": key}))

    def no_compiler(*args, **kwargs):
        raise RuntimeError("the rebuild was asked for")
    monkeypatch.setattr(compiled_query, "compile_package", no_compiler)
    with pytest.raises(NCDSError, match="the rebuild was asked for"):
        compile_query(tiny, cache=copy)
    assert copy.lookup(key) is None                                    # the broken entry is gone
    other = dataclasses.replace(tiny.config)                           # a package of other weights under this key
    other_skill = train_skill(tiny.dataset, other, TrainConfig(**{**SMALL_TRAIN, "epochs": 2, "seed": 5}))
    package.write_bytes(first.path.read_bytes())
    record.write_text(json.dumps({"key": entry_key("plain-query", compiled_query.content(other_skill))}))
    assert copy.lookup(key) is None                                    # its record says whose it is
    record.write_text(json.dumps({"key": key}))                        # a lying record: parity catches it
    monkeypatch.setattr(compiled_query, "parity", lambda *a: float("inf"))
    with pytest.raises(NCDSError, match="the rebuild was asked for"):
        compile_query(tiny, cache=copy)


@pytest.mark.slow
@pytest.mark.compile
def test_the_compiled_latent_and_modulated_queries_match_eager(pose_latent, pose_modulated, tmp_path):
    cache = Cache(tmp_path)
    x = samples(pose_latent, 20)
    pose_latent.compile(cache=cache)
    try:
        v, u = pose_latent.fast_query(x)
        v_ref, u_ref = eager64(pose_latent, x)
        assert relative_error(v, v_ref) <= 1e-9 and np.abs(u - u_ref).max() <= 1e-9
    finally:
        pose_latent.compiled = None
    pose_modulated.compile(cache=cache)
    moved = pose_modulated.dataset.positions[0][40, :3][None]
    v, u, S = pose_modulated.fast_query(x, moved)
    v_ref, _, S_ref = eager64(pose_modulated, x, moved)
    assert relative_error(v, v_ref) <= 1e-9 and np.abs(S - S_ref).max() <= 1e-9 * max(1.0, np.abs(S_ref).max())
