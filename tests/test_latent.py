"""Latent NCDS: the injective flow, the decoded dynamics, the transition, files, Drake."""

import json

import numpy as np
import pytest
import torch
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource

from ncds_drake.cli import main
from ncds_drake.data import load_dataset
from ncds_drake.errors import NCDSError
from ncds_drake.evaluation.audit import AuditConfig
from ncds_drake.evaluation.latent_audit import audit_latent_skill, chart_points
from ncds_drake.fields.config import FieldConfig
from ncds_drake.latent.flows import InjectiveFlow
from ncds_drake.latent.vae import LatentVAE, VAEConfig
from ncds_drake.skills.latent import LatentSkill
from ncds_drake.skills.plain import Skill
from ncds_drake.systems.latent_system import LatentSkillSystem
from ncds_drake.training.latent import train_latent_skill
from ncds_drake.training.loop import TrainConfig

QUICK_VAE = dict(epochs=25, subsample=10, batch_size=64, lr=5e-3, progress=False)
QUICK_NCDS = dict(epochs=25, subsample=10, batch_size=64, lr=5e-3, progress=False)


def _randomised(module: torch.nn.Module, seed: int = 0, scale: float = 0.3) -> torch.nn.Module:
    """Move every parameter off its (identity) initialisation, so the flow really bends."""
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for p in module.parameters():
            p.add_(scale * torch.randn(p.shape, generator=g, dtype=p.dtype))
    return module


@pytest.fixture(scope="module")
def lasa4d():
    return load_dataset("lasa:Angle,Sine")


@pytest.fixture(scope="module")
def latent4d(lasa4d):
    """A really trained (briefly) latent skill: LASA-4D through a 2-D latent space."""
    return train_latent_skill(lasa4d, 2, FieldConfig(dim=2, hidden=(32, 32)), TrainConfig(**QUICK_NCDS),
                              vae_train=TrainConfig(**QUICK_VAE))


@pytest.fixture(scope="module")
def latent_potential(lasa4d):
    """The certified potential field in the latent space."""
    return train_latent_skill(lasa4d, 2, FieldConfig(dim=2, hidden=(32, 32), model="potential"),
                              TrainConfig(**QUICK_NCDS), vae_train=TrainConfig(**QUICK_VAE))


def test_flow_encode_decode_is_identity_on_the_manifold():
    flow = _randomised(InjectiveFlow(2, 8)).double()
    z = torch.randn(64, 2, dtype=torch.float64)
    x = flow.decode(z)
    assert not torch.allclose(x[:, 2:], torch.zeros_like(x[:, 2:]), atol=1e-2)   # it really bends
    z_back, z_e = flow.encode(x)
    assert torch.max(torch.abs(z_back - z)) < 1e-5
    assert torch.max(torch.abs(z_e)) < 1e-5
    u = torch.randn(64, 8, dtype=torch.float64)      # ι itself is a bijection of R^D
    assert torch.max(torch.abs(flow.inverse(flow(u)) - u)) < 1e-5


def test_decoder_jacobian_matches_finite_differences():
    vae = _randomised(LatentVAE(VAEConfig(dim=6, latent_dim=2, orientation=(3,))), seed=1).double()
    z = torch.randn(5, 2, dtype=torch.float64) * 0.5
    zdot = torch.randn(5, 2, dtype=torch.float64)
    _, jvp = torch.func.jvp(vae.decode, (z,), (zdot,))
    h = 1e-6
    fd = (vae.decode(z + h * zdot) - vae.decode(z - h * zdot)) / (2 * h)
    assert torch.max(torch.abs(jvp - fd)) < 1e-6 * max(1.0, float(fd.abs().max()))
    assert torch.all(vae.decode(z)[:, 3:].norm(dim=-1) < np.pi)       # rotations stay in the first cover


def test_decoded_velocity_is_the_decoder_jacobian_times_the_latent_velocity(latent4d):
    z = latent4d.latent.dataset.positions[0][::40]
    x = latent4d.decode(z)                                          # states on the manifold
    zt = torch.as_tensor(z, dtype=torch.float32)
    with torch.no_grad():
        zdot = latent4d.latent.field(zt)
    def sheet_point(a):      # Φ(z, e(z)): the decoder's mean μ(z), bent through the target
        return latent4d.vae.chart(torch.cat([a, latent4d.sheet_offset(a)], -1))
    J = torch.autograd.functional.jacobian(lambda a: sheet_point(a).sum(0), zt).permute(1, 0, 2)
    expected = torch.einsum("bij,bj->bi", J, zdot).numpy()
    v = latent4d.velocity(x)
    assert np.allclose(v, expected, rtol=1e-3, atol=1e-3 * np.abs(expected).max())
    assert np.all(latent4d.manifold_distance(x) < 1e-4)


def test_decoded_trajectories_stay_on_the_manifold(latent4d):
    x0 = latent4d.decode(latent4d.latent.dataset.positions[2][0])
    path = latent4d.rollout(x0, 200)
    assert np.max(latent4d.manifold_distance(path)) < 1e-4
    assert np.linalg.norm(path[-1] - latent4d.target) < np.linalg.norm(path[0] - latent4d.target)


def test_certified_latent_field_and_its_gated_chart_dynamics_pass_the_audit(latent_potential):
    """The certified potential: its realized ∂f/∂z, and the realized gated chart dynamics
    ∂u̇/∂u, have no non-negative eigenvalue at any sampled point; the ambient audit of the
    decoded field is reported separately, in the Euclidean metric, and its figures are
    the decoded field's own Jacobian."""
    cfg = AuditConfig(grid=10, samples=100)
    report = audit_latent_skill(latent_potential, cfg)
    assert report["latent"]["violations"] == 0 and report["latent"]["max_eigenvalue"] < 0
    assert report["chart"]["violations"] == 0 and report["chart"]["max_eigenvalue"] < 0
    assert report["verdict"].startswith("the gated chart dynamics contract")
    s64 = latent_potential.to(torch.float64)
    with torch.no_grad():
        x = s64.vae.chart(torch.as_tensor(chart_points(s64, cfg))).numpy()
    J = s64.jacobian(x)
    lam = np.linalg.eigvalsh(0.5 * (J + J.transpose(0, 2, 1)))[:, -1]
    assert report["ambient"]["violations"] == int((lam >= 0).sum())
    assert report["ambient"]["max_eigenvalue"] == pytest.approx(lam.max())


def test_latent_audit_says_when_the_chart_dynamics_expand(latent4d):
    """A latent NCDS whose Jacobian network is scaled up expands in z: the verdict claims
    no contraction of the decoded field, and ``certify --strict`` would fail."""
    skill = latent4d.to(torch.float64)
    with torch.no_grad():
        for p in skill.latent.model.jacobian_net.parameters():
            p.mul_(4.0)
    report = audit_latent_skill(skill, AuditConfig(grid=10, samples=200))
    assert report["chart"]["violations"] > 0
    assert "NOT CONTRACTING" in report["verdict"] and "no contraction of the decoded field" in report["verdict"]


def test_transition_from_off_the_manifold_is_reported_and_decays(latent4d):
    skill = latent4d
    x0 = skill.dataset.positions[0][0] + np.array([0.0, 0.0, 8.0, -8.0])     # off the manifold
    report = skill.transition(x0)
    assert report["off_manifold"] and report["seconds"] > 0
    dt = skill.dataset.dt
    path = skill.rollout(x0, int(np.ceil(report["seconds"] / dt)) + 20, dt=dt)
    r = skill.manifold_distance(path)
    k = skill.transition_rate
    t = np.arange(len(r)) * dt
    assert np.allclose(r, r[0] * np.exp(-k * t), rtol=1e-3, atol=1e-6)     # ‖z_e‖ = ‖z_e(0)‖ e^{−kt}
    assert r[-1] <= skill.manifold_tolerance
    z = skill.encode(path)        # the latent state is held back while off the manifold
    assert np.linalg.norm(z[5] - z[0]) < 0.05 * np.linalg.norm(z[-1] - z[0]) + 1e-9


def test_save_and_load_round_trip(latent4d, tmp_path):
    path = latent4d.save(tmp_path / "latent.skill")
    loaded = Skill.load(path)
    assert isinstance(loaded, LatentSkill)
    x = latent4d.dataset.positions[1][::50]
    assert np.allclose(loaded.velocity(x), latent4d.velocity(x), atol=1e-5)
    assert loaded.manifold_tolerance == latent4d.manifold_tolerance


def test_bad_input(latent4d, lasa4d):
    with pytest.raises(NCDSError, match="latent dimension"):
        VAEConfig(dim=4, latent_dim=4)
    with pytest.raises(NCDSError, match="latent dimension"):
        train_latent_skill(lasa4d, 5)
    with pytest.raises(NCDSError, match=r"dimension D=4"):
        latent4d.velocity(np.zeros(3))
    with pytest.raises(NCDSError, match="NaN"):
        latent4d.velocity([np.nan, 0, 0, 0])


def test_latent_skill_system_in_a_diagram(latent4d):
    x = latent4d.dataset.positions[0][10]
    builder = DiagramBuilder()
    src = builder.AddSystem(ConstantVectorSource(x))
    sys = builder.AddSystem(LatentSkillSystem(latent4d, rate=100.0))
    builder.Connect(src.get_output_port(), sys.GetInputPort("state"))
    diagram = builder.Build()
    sim = Simulator(diagram)
    sim.Initialize()
    sim.AdvanceTo(0.05)
    ctx = sys.GetMyContextFromRoot(sim.get_context())
    assert np.allclose(sys.GetOutputPort("velocity").Eval(ctx), latent4d.velocity(x), atol=1e-5)
    assert np.allclose(sys.GetOutputPort("latent_state").Eval(ctx), latent4d.encode(x), atol=1e-5)
    assert np.isclose(sys.GetOutputPort("manifold_distance").Eval(ctx)[0], latent4d.manifold_distance(x), atol=1e-6)
    with pytest.raises(NCDSError, match="LatentSkill"):
        LatentSkillSystem(latent4d.latent)


def test_certify_of_a_latent_skill_reports_latent_chart_and_ambient_audits(latent_potential, tmp_path, capsys):
    path = latent_potential.save(tmp_path / "latent.skill")
    assert main(["certify", str(path), "--grid", "6", "--samples", "40", "--json", str(tmp_path / "c.json"),
                 "--strict"]) == 0
    out = capsys.readouterr().out
    assert "latent field ż = f(z): no violation" in out
    assert "decoded field: the gated chart dynamics contract" in out and "Euclidean metric" in out
    report = json.loads((tmp_path / "c.json").read_text())
    assert set(report) >= {"latent", "chart", "ambient", "verdict"} and report["chart"]["violations"] == 0
