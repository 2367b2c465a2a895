"""Riemannian safety regions: pullback metric, decoder variance, scaled distance, α
calibration, modulation, geodesics and bad input, on the bundled latent pose skill."""

import subprocess
import sys

import numpy as np
import pytest
import torch

from ncds_drake.errors import NCDSError
from ncds_drake.safety import calibration
from ncds_drake.safety.field import SafetyConfig, SafetyField, xi
from ncds_drake.safety.riemann import AmbientMetric, GaussianObstacle, PullbackMetric, geodesic
from ncds_drake.skills import ModulatedSkill
from ncds_drake.skills.plain import Skill

SKILL = "models/skills/pose.skill"


@pytest.fixture(scope="module")
def skill():
    return Skill.load(SKILL)


@pytest.fixture(scope="module")
def obstacle(skill):
    demo = skill.dataset.positions[0]
    return GaussianObstacle(tuple(demo[len(demo) // 2, :3]), radius=0.03, weight=10.0)


@pytest.fixture(scope="module")
def field(skill, obstacle):
    return SafetyField(skill, [obstacle])


def _z(values) -> torch.Tensor:
    return torch.as_tensor(np.asarray(values), dtype=torch.float32)


def _demo_codes(skill, every=50):
    return skill.encode(np.concatenate([p[::every] for p in skill.dataset.positions]))


def test_metric_is_positive_definite_and_grows_near_the_obstacle(skill, obstacle, field):
    z = _z(_demo_codes(skill))
    with_obstacle = PullbackMetric(skill, skill.variance, AmbientMetric(6, [obstacle]))
    free = PullbackMetric(skill, skill.variance, AmbientMetric(6, []))
    with torch.no_grad():
        M, M0 = with_obstacle.metric(z).double(), free.metric(z).double()
        assert bool((torch.linalg.eigvalsh(M) > 0).all())
        assert bool((torch.linalg.eigvalsh(M - M0) > -1e-6 * M0.abs().amax()).all())   # M ⪰ M₀ (float32 round-off)
        zc = _z(calibration.obstacle_code(field, obstacle)[None])
        grow_centre = (with_obstacle.volume(zc) / free.volume(zc)).item()
        z_far = _z(skill.encode(skill.dataset.positions[3][-20:]))      # near the target, far from o
        grow_far = (with_obstacle.volume(z_far) / free.volume(z_far)).numpy()
    assert grow_centre > 2.0                       # the obstacle raises the volume at its code
    np.testing.assert_allclose(grow_far, 1.0, atol=1e-3)


def test_obstacle_share_is_the_position_block_determinant_ratio(skill, obstacle, field):
    """V_k/V₀ on the position block equals c_k^{d/2}, the closed form ``volume_shares`` uses."""
    z = _z(_demo_codes(skill, 200))
    m = field.metric
    with torch.no_grad():
        out, J = m.jacobian(z)
        J = J.double()
        P = [0, 1, 2]
        rows = P + [6 + i for i in P]
        c = AmbientMetric(6, [obstacle]).factor(out[:, :6].double())
        base = J[:, rows].transpose(1, 2) @ J[:, rows]
        ratio = torch.sqrt(torch.linalg.det(c[:, None, None] * base) / torch.linalg.det(base))
        shares = field.shares(z)[:, 1]
    np.testing.assert_allclose(ratio.numpy() - 1.0, shares.numpy(), rtol=1e-5, atol=1e-9)


def test_decoder_variance_is_flat_on_the_data_and_grows_off_it(skill):
    var = skill.variance
    sd = var.to_dict()["sigma_data"].numpy()
    z = _demo_codes(skill, 25)
    with torch.no_grad():
        on = var(_z(z)).numpy()
    assert np.all(on < 1.2 * sd)                    # ≈ σ_d on the demonstrations
    lo, hi = z.min(0), z.max(0)
    ray = (lo + hi) / 2 + np.linspace(1.0, 4.0, 12)[:, None] * (hi - lo) / 2 * np.array([1.0, 0.0])
    with torch.no_grad():
        off = var(_z(ray)).numpy()[:, 0]
    assert np.all(np.diff(off) > 0) and off[-1] > 100 * sd[0]
    # the closed-form ∇log σ against autograd
    zz = _z(ray[:3]).double().requires_grad_(True)
    torch.log(var(zz)[:, 0]).sum().backward()
    np.testing.assert_allclose(var.grad_log_sigma(zz.detach()).numpy(), zz.grad.numpy(), rtol=1e-6, atol=1e-9)


def test_alpha_calibration_puts_the_boundary_on_the_real_radius(field):
    report = calibration.calibrate(field, rays=12)
    ratios = report["boundary_relative_radius"][0]
    ok = ratios[np.isfinite(ratios)]
    assert len(ok) >= 8
    assert np.all(np.abs(ok - 1.0) < 0.05), ratios
    assert report["alphas"][0] == pytest.approx(field.analytic_alpha(field.obstacles[0]), rel=1e-3)


def test_gradient_is_the_derivative_of_the_realized_field(skill, field):
    z = _z(_demo_codes(skill, 100)[3:6])
    with torch.no_grad():
        S, grad = field.distance_and_gradient(z)
        h = 1e-3
        for i in range(2):
            e = torch.zeros_like(z)
            e[:, i] = h
            fd = (field.guards(z + e) - field.guards(z - e)) / (2 * h)
            near = S < 1e3           # where the field is not FAR
            np.testing.assert_allclose(grad[:, :, i][near].numpy(), fd[near].numpy(), rtol=2e-2,
                                       atol=1e-3 * float(grad.abs().max()))


def test_xi_hits_its_ends_exactly_or_as_the_paper_writes():
    exact = SafetyConfig()
    S = torch.tensor([0.5, 1.0, 5.5, 10.0, 20.0], dtype=torch.float64)
    lam_n = xi(S, exact, 0.0, 1.0).numpy()
    assert lam_n[0] == 0.0 and lam_n[1] == 0.0 and lam_n[3] == 1.0 and lam_n[4] == 1.0
    assert lam_n[2] == pytest.approx(0.5, abs=1e-3)
    np.testing.assert_allclose(xi(S, exact, 2.0, 1.0).numpy()[[1, 3]], [2.0, 1.0])
    paper = SafetyConfig(exact=False)
    assert xi(torch.tensor([1.0], dtype=torch.float64), paper, 0.0, 1.0).item() == pytest.approx(1 / (1 + np.e ** 9))


def _on_boundary(field, directions):
    """Latent points where S_O = ρ, along rays from the obstacle's code."""
    zc = calibration.obstacle_code(field, field.obstacles[0])
    with torch.no_grad():
        t = calibration.bisect(lambda z: field.guards(_z(z))[:, 1].numpy() - field.config.rho, zc, directions,
                               0.0, 3.0)
    ok = np.isfinite(t)
    return zc + t[ok, None] * directions[ok]


def test_modulation_is_identity_far_away_and_blocks_the_normal_at_the_boundary(skill, field):
    # far: the target's neighbourhood, on the data and away from the obstacle
    z_far = _z(skill.encode(skill.dataset.positions[3][-40:-30]))
    f = torch.randn(len(z_far), 2, generator=torch.Generator().manual_seed(0))
    with torch.no_grad():
        S = field.guards(z_far)
        assert bool((S >= field.config.nu).all())
        f_hat, _ = field.modulate(z_far, f)
    np.testing.assert_allclose(f_hat.numpy(), f.numpy(), rtol=1e-6, atol=1e-7)
    # boundary: a velocity into the obstacle loses its normal component, one out of it keeps it
    ang = np.linspace(0, 2 * np.pi, 8, endpoint=False)
    zb = _z(_on_boundary(field, np.stack([np.cos(ang), np.sin(ang)], axis=1)))
    with torch.no_grad():
        _, grad = field.distance_and_gradient(zb)
        n = (grad[:, 1] / grad[:, 1].norm(dim=-1, keepdim=True)).float()
        tangent = torch.stack([-n[:, 1], n[:, 0]], dim=1)
        inward = -n + 0.3 * tangent
        plain = SafetyField(skill, field.obstacles, SafetyConfig(tangential=False))
        G, _ = plain.modulate(zb, inward)
        out, _ = plain.modulate(zb, n + 0.3 * tangent)
    np.testing.assert_allclose((G * n).sum(-1).numpy(), 0.0, atol=1e-3)
    np.testing.assert_allclose((out * n).sum(-1).numpy(), 1.0, atol=1e-3)


def test_moving_the_obstacle_reshapes_the_field_without_retraining(skill, obstacle):
    field = SafetyField(skill, [obstacle])
    z = _z(_demo_codes(skill, 50))
    demo = skill.dataset.positions[2]
    elsewhere = [demo[len(demo) // 3, :3]]
    with torch.no_grad():
        before = field.guards(z)[:, 1].numpy()
        after = field.guards(z, elsewhere)[:, 1].numpy()          # the centres as an argument
        moved = field.moved(elsewhere).guards(z)[:, 1].numpy()    # or a field of its own
        again = field.guards(z)[:, 1].numpy()
    assert np.argmin(before) != np.argmin(after)
    np.testing.assert_array_equal(after, moved)
    np.testing.assert_array_equal(again, before)                  # the field itself never moved
    assert field.alphas[0] == pytest.approx(field.analytic_alpha(obstacle))


def modulated_and_free(skill, field, starts, steps, step=5):
    paths = ModulatedSkill(field).rollout(starts, steps, dt=skill.dataset.dt * step)
    free = skill.rollout(starts, steps, dt=skill.dataset.dt * step)
    return field.obstacles[0].distance(paths[..., :3]), field.obstacles[0].distance(free[..., :3])


def test_a_modulated_rollout_goes_around_the_obstacle(skill, field):
    demo = skill.dataset.positions[0]
    modulated, free = modulated_and_free(skill, field, demo[len(demo) // 4], 30, step=10)
    assert free.min() < 0 < modulated.min()        # unmodulated it would go through


@pytest.mark.slow
def test_modulated_rollouts_never_enter_the_obstacle(skill, field):
    demo = skill.dataset.positions[0]
    starts = np.stack([demo[0], demo[len(demo) // 4], skill.dataset.positions[1][0]])
    modulated, free = modulated_and_free(skill, field, starts, 120)
    assert modulated.min() > 0
    assert free[0].min() < 0                       # unmodulated, it would go through


def test_geodesic_is_straight_for_a_flat_metric_and_bends_around_a_bump():
    flat = geodesic(lambda p: len(p) * ((p[1:] - p[:-1]) ** 2).sum(), [0, 0], [1, 0], points=10, iterations=100)
    np.testing.assert_allclose(flat[:, 1], 0.0, atol=1e-5)

    def bump(p):
        mid = 0.5 * (p[1:] + p[:-1])
        c = 1 + 50 * torch.exp(-((mid - torch.tensor([0.5, 0.0])) ** 2).sum(-1) / (2 * 0.1 ** 2))
        return len(p) * (c * ((p[1:] - p[:-1]) ** 2).sum(-1)).sum()
    bent = geodesic(bump, [0, 0], [1, 0], points=20, iterations=400,
                    initial=np.stack([np.linspace(0, 1, 21), 0.05 * np.sin(np.pi * np.linspace(0, 1, 21))], 1))
    assert np.abs(bent[:, 1]).max() > 0.1                           # it went around the bump
    straight = torch.as_tensor(np.stack([np.linspace(0, 1, 21), np.zeros(21)], 1), dtype=torch.float32)
    assert float(bump(torch.as_tensor(bent, dtype=torch.float32))) < 0.5 * float(bump(straight))


def test_variance_survives_a_save_and_load(tmp_path, skill):
    path = tmp_path / "pose.skill"
    skill.save(path)
    again = Skill.load(path)
    z = _z(_demo_codes(skill, 100))
    with torch.no_grad():
        np.testing.assert_allclose(again.variance(z).numpy(), skill.variance(z).numpy(), rtol=1e-6)


@pytest.mark.parametrize("kwargs, message", [
    ({"radius": 0.0}, "radius must be a finite number > 0"),
    ({"radius": -1.0}, "radius must be a finite number > 0"),
    ({"weight": 0.0}, "weight must be a finite number > 0"),
    ({"center": (np.nan, 0, 0)}, "centre must be a finite vector"),
])
def test_bad_obstacles_are_refused(kwargs, message):
    args = {"center": (0.0, 0.0, 0.0), "radius": 0.05, "weight": 10.0, **kwargs}
    with pytest.raises(NCDSError, match=message):
        GaussianObstacle(**args)


def test_obstacles_covering_the_target_or_the_start_are_refused(skill, field):
    with pytest.raises(NCDSError, match="covers the skill's target"):
        SafetyField(skill, [GaussianObstacle(tuple(skill.target[:3]), 0.02)])
    start = skill.dataset.positions[0][0]
    with pytest.raises(NCDSError, match="is inside obstacle 0"):
        ModulatedSkill(SafetyField(skill, [GaussianObstacle(tuple(start[:3]), 0.02)])).rollout(start, 5)
    with pytest.raises(NCDSError, match="covers the skill's target"):
        field.moved([skill.target[:3]])
    with pytest.raises(NCDSError, match="covers the skill's target"):
        ModulatedSkill(field).velocity(start, condition=[skill.target[:3]])


def test_a_latent_skill_without_a_variance_network_is_refused(skill, obstacle):
    saved = skill.variance
    skill.variance = None
    try:
        with pytest.raises(NCDSError, match="variance network σ\\(z\\).*`ncds-drake variance SKILL`"):
            SafetyField(skill, [obstacle])
    finally:
        skill.variance = saved


def test_a_plain_skill_and_bad_config_are_refused(obstacle):
    with pytest.raises(NCDSError, match="needs a latent skill"):
        SafetyField(Skill.load("models/skills/angle.skill"), [obstacle])
    with pytest.raises(NCDSError, match="nu must exceed rho"):
        SafetyConfig(rho=2.0, nu=1.0)
    with pytest.raises(NCDSError, match="data_level must be > 1"):
        SafetyConfig(data_level=1.0)


def test_cli_fits_a_variance_and_refuses_a_plain_skill(tmp_path):
    out = tmp_path / "pose.skill"
    run = subprocess.run([sys.executable, "-m", "ncds_drake.cli", "variance", SKILL, "--out", str(out),
                          "--centres", "16"], capture_output=True, text=True)
    assert run.returncode == 0, run.stderr
    assert len(Skill.load(out).variance.centres) == 16
    bad = subprocess.run([sys.executable, "-m", "ncds_drake.cli", "variance", "models/skills/angle.skill",
                          "--out", str(tmp_path / "x.skill")], capture_output=True, text=True)
    assert bad.returncode == 1 and "not a latent skill" in bad.stderr
    assert not (tmp_path / "x.skill").exists()


def test_the_obstacle_rate_is_the_derivative_of_S_O_along_the_obstacles_motion(field, skill):
    """Ṡ_o = ∂S_O/∂o · ȯ: torch's JVP, the numpy closed form and a central difference agree."""
    from ncds_drake.query.latent import LatentQuery
    from ncds_drake.query.safety import SafetyQuery
    z = _z(_demo_codes(skill, 40)).double()
    centres, o_dot, h = field.centres(), np.array([[0.03, -0.05, 0.02]])[:, :field.position_dim], 1e-6
    with torch.no_grad():
        rate = field.obstacle_rate(z, centres, o_dot).numpy()
        ahead = field.guards(z, centres + h * o_dot)[:, 1].double().numpy()
        behind = field.guards(z, centres - h * o_dot)[:, 1].double().numpy()
    near = np.abs(rate) > 1e-6
    assert near.sum() >= 5                                  # the points see the obstacle
    np.testing.assert_allclose(rate[near], ((ahead - behind) / (2 * h))[near], rtol=2e-3)
    fast = SafetyQuery(field, LatentQuery(skill))
    _, _, numpy_rate = fast.guards_and_rate(z.numpy(), centres, o_dot)
    np.testing.assert_allclose(numpy_rate, rate, rtol=1e-4, atol=1e-9 * np.abs(rate).max())   # float32 decoder


def test_a_moving_obstacle_is_outpaced_on_its_boundary(field):
    """On S_O = ρ, with the obstacle moving at ȯ, the modulated latent velocity leaves
    dS_O/dt = ∇S_O·f̂ + Ṡ_o ≥ 0 for velocities into it, at rest or moving; treated as at
    rest (no velocities), the same obstacle coming closer is entered (dS_O/dt < 0)."""
    ang = np.linspace(0, 2 * np.pi, 12, endpoint=False)
    zb = _z(_on_boundary(field, np.stack([np.cos(ang), np.sin(ang)], axis=1))).double()
    with torch.no_grad():
        _, grad = field.distance_and_gradient(zb)
    g = grad[:, 1]
    n = g / g.norm(dim=-1, keepdim=True)
    centres = field.centres()
    with torch.no_grad():
        towards = -(field.decode(zb)[:, :field.position_dim].numpy() - centres).mean(0)
    o_dot = 0.2 * towards / np.linalg.norm(towards)              # the obstacle pursues these points
    with torch.no_grad():
        rate = field.obstacle_rate(zb, centres, o_dot[None])
    assert bool((rate < 0).sum() >= 3)                           # coming closer to those ahead of it
    for f in (torch.zeros_like(n), -n, -n + 0.5 * torch.stack([-n[:, 1], n[:, 0]], 1)):
        with torch.no_grad():
            f_moving, _ = field.modulate(zb, f.double(), centres, o_dot[None])
            f_static, _ = field.modulate(zb, f.double(), centres)
        assert bool(((g * f_moving).sum(-1) + rate >= -1e-6 * rate.abs().max()).all())
        assert bool(((g * f_static).sum(-1) + rate < 0).any())


def test_the_numpy_query_with_moving_obstacles_equals_the_eager_one(pose_modulated):
    """fast_query(x, o, ȯ) against ModulatedSkill.query in float64, on and off the demos;
    zero velocities are the obstacles at rest."""
    skill = pose_modulated
    x = np.concatenate([p[::15] for p in skill.dataset.positions])[:40]
    x = x + np.random.default_rng(2).normal(0, 0.01, x.shape)
    centres = skill.field.centres()
    o_dot = np.array([[0.1, -0.15, 0.05]])
    v, u, S = skill.fast_query(x, centres, o_dot)
    with torch.no_grad():
        ref = skill.to(torch.float64).query(torch.from_numpy(x), centres, o_dot)
    scale = np.abs(ref[0].numpy()).max()
    np.testing.assert_allclose(v, ref[0].numpy(), rtol=0, atol=1e-9 * scale)
    assert not np.allclose(v, skill.fast_query(x, centres)[0])             # the motion is felt
    np.testing.assert_array_equal(skill.fast_query(x, centres, np.zeros((1, 3)))[0], skill.fast_query(x, centres)[0])
    with pytest.raises(NCDSError, match="obstacle velocities must be 1 finite"):
        skill.fast_query(x, centres, [np.nan, 0.0, 0.0])
