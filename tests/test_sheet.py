"""The target sheet (``latent.sheet``): the decoded equilibrium on the target, the
transition exact off the sheet, and the closed forms against autograd."""

import numpy as np
import pytest
import torch

from ncds_drake.data import load_dataset
from ncds_drake.errors import NCDSError
from ncds_drake.fields.config import FieldConfig
from ncds_drake.latent.sheet import TargetSheet
from ncds_drake.query.latent import LatentQuery
from ncds_drake.skills import load_skill
from ncds_drake.skills.latent import LatentSkill
from ncds_drake.training.latent import train_latent_skill
from ncds_drake.training.loop import TrainConfig

QUICK = dict(epochs=25, subsample=10, batch_size=64, lr=5e-3, progress=False)


@pytest.fixture(scope="module")
def skill():
    """A really (briefly) trained LASA-4D latent skill, in float64."""
    trained = train_latent_skill(load_dataset("lasa:Angle,Sine"), 2, FieldConfig(dim=2, hidden=(32, 32)),
                                 TrainConfig(**QUICK), vae_train=TrainConfig(**QUICK))
    return trained.to(torch.float64)


def without_sheet(skill):
    params = skill.transition_parameters()
    params.pop("sheet")
    return LatentSkill(skill.vae, skill.latent, skill.dataset, skill.metadata, params)


def chart_samples(skill, n=64, seed=0):
    rng = np.random.default_rng(seed)
    lo, hi = skill.latent.dataset.bounds()
    z = rng.uniform(lo, hi, size=(n, skill.latent_dim))
    z[0] = skill.sheet.z_star + 0.3 * skill.sheet.width      # inside the bump, where e(z) bends
    w = rng.normal(size=(n, skill.dim - skill.latent_dim)) * skill.manifold_tolerance
    zt = torch.as_tensor(z)
    return torch.cat([zt, skill.sheet.offset(zt) + torch.as_tensor(w)], -1)


def test_the_decoded_equilibrium_is_the_target(skill):
    """With the sheet the field vanishes at x* and the sheet passes through it; the decoder's
    own μ(z*) misses x* by the VAE's reconstruction error, and without the sheet x* moves."""
    target = skill.target
    z_star = torch.as_tensor(skill.sheet.z_star)[None]
    with torch.no_grad():
        miss = float(torch.linalg.norm(skill.vae.decode(z_star)[0] - torch.as_tensor(target)))
    speed = np.median(np.linalg.norm(np.concatenate(skill.dataset.velocities), axis=1))
    assert miss > 1e-3 * np.linalg.norm(np.ptp(np.concatenate(skill.dataset.positions), axis=0))
    assert np.linalg.norm(skill.decode(skill.sheet.z_star) - target) < 1e-5 * miss
    assert np.linalg.norm(skill.velocity(target)) < 1e-4 * speed
    assert np.linalg.norm(without_sheet(skill).velocity(target)) > 1e-2 * speed


def test_off_the_sheet_w_decays_at_the_transition_rate(skill):
    """ẇ = d/dt (z_e − e(z)) along the chart velocity u̇ is exactly −k w at every chart point,
    inside the bump and outside it."""
    u = chart_samples(skill)
    d = skill.latent_dim

    def w_of(v):
        return v[:, d:] - skill.sheet.offset(v[:, :d])
    with torch.no_grad():
        u_dot = skill.chart_velocity(u)
    w_dot = torch.func.jvp(w_of, (u,), (u_dot,))[1]
    assert torch.allclose(w_dot, -skill.transition_rate * w_of(u), rtol=1e-10, atol=1e-12)


def test_the_sheet_closed_forms_match_autograd(skill):
    z = chart_samples(skill)[:, :skill.latent_dim]
    sheet = skill.sheet
    J = torch.func.vmap(torch.func.jacrev(lambda q: sheet.offset(q[None])[0]))(z)
    assert torch.allclose(sheet.jacobian(z), J, rtol=1e-12, atol=1e-14)
    z_dot = torch.randn(z.shape, dtype=z.dtype, generator=torch.Generator().manual_seed(1))
    assert torch.allclose(sheet.rate(z, z_dot), torch.einsum("bij,bj->bi", J, z_dot), rtol=1e-12, atol=1e-14)
    zn, zdn = z.numpy(), z_dot.numpy()
    assert np.allclose(sheet.offset_np(zn), sheet.offset(z).numpy(), rtol=1e-14, atol=0)
    assert np.allclose(sheet.rate_np(zn, zdn), sheet.rate(z, z_dot).numpy(), rtol=1e-13, atol=1e-16)


def test_the_numpy_chart_velocity_is_the_torch_one(skill):
    u = chart_samples(skill)
    with torch.no_grad():
        expected = skill.chart_velocity(u).numpy()
    assert np.allclose(LatentQuery(skill).chart_velocity(u.numpy()), expected, rtol=1e-12, atol=1e-14)


def test_a_saved_sheet_loads_back_and_a_bad_one_is_refused(skill, tmp_path):
    path = tmp_path / "s.skill"
    skill.save(path)
    back = load_skill(path)
    assert back.sheet.to_dict() == skill.sheet.to_dict()
    params = skill.transition_parameters()
    params["sheet"] = {**params["sheet"], "e_star": params["sheet"]["e_star"][:-1]}
    with pytest.raises(NCDSError, match=r"transition/sheet: z_star needs 2 entries and e_star 2"):
        LatentSkill(skill.vae, skill.latent, skill.dataset, skill.metadata, params)
    with pytest.raises(NCDSError, match="width h must be a finite number > 0"):
        TargetSheet(skill.sheet.z_star, skill.sheet.e_star, 0.0)
    with pytest.raises(NCDSError, match="keys z_star, e_star, width"):
        TargetSheet.from_dict({"z_star": [0.0, 0.0]}, 4, 2)


def test_the_chart_distance_is_the_manifold_distance(skill):
    """``sheet_distance`` of the chart coordinates (what the Drake systems report) is
    ``manifold_distance`` of the state."""
    x = np.concatenate([p[::40] for p in skill.dataset.positions])
    _, u = skill.fast_query(x)
    assert np.allclose(skill.sheet_distance(u), skill.manifold_distance(x), rtol=1e-9, atol=1e-12)


def test_with_moving_obstacles_the_state_still_returns_to_the_sheet_at_rate_k(pose_modulated):
    """The obstacles' pace w is added to ż outside the gate; the sheet's term follows it, so
    ẇ_e = d/dt (z_e − e(z)) = −k w_e still, eager and numpy alike."""
    modulated = pose_modulated.to(torch.float64)
    sk = modulated.skill
    d = sk.latent_dim
    x = np.concatenate([p[len(p) // 3::12] for p in sk.dataset.positions])
    x = torch.from_numpy(x + np.random.default_rng(3).normal(0, 0.005, x.shape))
    centres = modulated.field.centres()
    o_dot = np.array([[0.3, -0.2, 0.1]])

    def w_of(u):
        return u[:, d:] - sk.sheet.offset(u[:, :d])
    for v in (modulated.query(x, centres, o_dot)[0].detach(),
              torch.from_numpy(modulated.fast_query(x.numpy(), centres, o_dot)[0])):
        u, u_dot = torch.func.jvp(sk.chart_coordinates, (x,), (v,))
        w_dot = torch.func.jvp(w_of, (u,), (u_dot,))[1]
        scale = float(w_of(u).detach().abs().max()) * sk.transition_rate
        assert torch.allclose(w_dot, -sk.transition_rate * w_of(u), rtol=0, atol=1e-7 * scale)
    pace = modulated.field.modulate_relative(u[:, :d].contiguous(), sk.latent_field(u[:, :d].contiguous()),
                                             centres, o_dot)[1].detach()
    # without the sheet's term for the pace, ẇ_e would be off by this: 100× the tolerance above
    assert float(sk.sheet.rate(u[:, :d], pace).abs().max()) > 1e-5 * scale
