"""Conditional NCDS: Ĵ ≺ 0 at every condition, the equilibrium following the condition, one
network for several tasks (LASA shape and target conditioning), files, and bad input."""

import numpy as np
import pytest
import torch

from ncds_drake.data.conditional import (
    ConditionalDataset,
    lasa_shape_conditioning,
    lasa_shape_target_conditioning,
    lasa_target_conditioning,
    load_conditional,
)
from ncds_drake.errors import NCDSError, SkillFileError
from ncds_drake.evaluation.metrics import paper_dtwd
from ncds_drake.fields.conditional import ConditionalNCDS
from ncds_drake.fields.conditions import ConditionConfig, check_condition
from ncds_drake.fields.config import FieldConfig
from ncds_drake.fields.regularisation import REGULARISERS
from ncds_drake.skills.conditional import ConditionalSkill
from ncds_drake.skills.plain import Skill
from ncds_drake.training.conditional import default_equilibrium, train_conditional_skill
from ncds_drake.training.loop import TrainConfig

FAST = dict(epochs=40, subsample=10, progress=False, lr=3e-3)


def _model(kind="vector", regulariser="constant", jacobian="symmetric", anchor="pinned", equilibrium=None, D=2):
    size = {"vector": 3, "label": 3, "image": 3}[kind]
    cc = ConditionConfig(kind=kind, size=size, embedding=2, image_shape=(16, 16, 3), head_hidden=8)
    eq = equilibrium or ("condition" if kind == "vector" else "task")
    targets = torch.tensor([[0.0, 0.0], [0.5, -0.2], [-0.3, 0.4]])
    cfg = FieldConfig(dim=D, hidden=(16,), regulariser=regulariser, jacobian=jacobian, anchor=anchor, epsilon=0.05)
    torch.manual_seed(1)
    with torch.no_grad():
        model = ConditionalNCDS(cfg, cc, eq, targets, torch.zeros(D), 1.0)
        for p in model.field.parameters():
            p.mul_(3.0)            # larger weights: a harder case for the bound
    return model


def _raw(kind, n, rng):
    if kind == "vector":
        return torch.as_tensor(rng.normal(size=(n, 3)) * 3, dtype=torch.float32)
    if kind == "label":
        return torch.as_tensor(rng.integers(0, 3, n))
    return torch.as_tensor(rng.integers(0, 256, (n, 16, 16, 3)).astype(np.uint8))


@pytest.mark.parametrize("kind", ["vector", "label", "image"])
@pytest.mark.parametrize("regulariser", REGULARISERS)
@pytest.mark.parametrize("jacobian", ["symmetric", "asymmetric"])
def test_designed_jacobian_negative_definite_for_every_condition(kind, regulariser, jacobian):
    model = _model(kind, regulariser, jacobian)
    rng = np.random.default_rng(0)
    x = torch.as_tensor(rng.normal(size=(64, 2)) * 2, dtype=torch.float32)
    condition = _raw(kind, 64, rng)
    with torch.no_grad():
        J = model.jacobian_hat(x, condition=condition)
        embedding = model.encoder(condition).embedding
        eps = model.field.epsilon(torch.cat([x, embedding], -1)).expand(64, -1)
    # At each point λmax(sym Ĵ) ≤ −min ε there (asymmetric: the skew part adds nothing to sym).
    lam = torch.linalg.eigvalsh(0.5 * (J + J.transpose(1, 2)))[:, -1]
    assert torch.all(lam <= -eps.min(dim=1).values + 1e-5)


@pytest.mark.parametrize("anchor", ["target", "pinned"])
@pytest.mark.parametrize("kind", ["vector", "label"])
def test_equilibrium_follows_the_condition(anchor, kind):
    model = _model(kind, anchor=anchor)
    rng = np.random.default_rng(2)
    cond = _raw(kind, 16, rng)
    with torch.no_grad():
        encoded = model.encoder(cond)
        x_star = model.equilibrium(cond, encoded)
        v = model(x_star, cond)
        v_off = model(x_star + 0.3, cond)
    if kind == "vector":
        assert torch.allclose(x_star, cond[:, -2:])           # x*(ϖ) = ϖ[−D:]
    else:
        assert torch.allclose(x_star, model.targets[cond])     # the label's own target
    assert float(v.abs().max()) < 1e-5 and float(v_off.abs().max()) > 1e-3


def test_default_equilibria():
    assert default_equilibrium(lasa_shape_conditioning()) == "common"
    assert default_equilibrium(lasa_target_conditioning()) == "condition"
    assert default_equilibrium(lasa_shape_target_conditioning()) == "condition"
    shape = lasa_shape_conditioning()
    moved = ConditionalDataset("x", [shape.tasks[0], lasa_target_conditioning().tasks[0]], "vector", [[0.0], [1.0]])
    with pytest.raises(NCDSError, match="different targets"):
        default_equilibrium(moved)


@pytest.fixture(scope="module")
def target_skill():
    data = lasa_target_conditioning()
    return train_conditional_skill(data, FieldConfig(dim=2, hidden=(64, 64), anchor="pinned"),
                                   TrainConfig(epochs=60, subsample=16, progress=False))


@pytest.fixture(scope="module")
def shape_skill():
    return train_conditional_skill(lasa_shape_conditioning(), FieldConfig(dim=2, hidden=(64, 64), anchor="pinned"),
                                   TrainConfig(epochs=80, subsample=8, progress=False))


def test_shape_conditioning_reproduces_both_shapes_from_one_network(shape_skill):
    """Each condition's rollouts are closer to its own shape's demos than to the other's."""
    sk = shape_skill
    for k, task in enumerate(sk.tasks):
        x0 = np.stack([p[0] for p in task.positions])
        paths = sk.rollout(x0, 1500, condition=sk.condition_of(k))
        own = np.mean([paper_dtwd(p, d) for p, d in zip(paths, task.positions)])
        other = sk.tasks[1 - k]
        cross = np.mean([paper_dtwd(p, d) for p, d in zip(paths, other.positions)])
        assert own < 0.5 * cross, (sk.task_names[k], own, cross)
        assert np.linalg.norm(paths[:, -1] - task.target, axis=1).max() < 2.0


@pytest.mark.slow
def test_target_conditioning_reaches_each_asked_target(target_skill):
    sk = target_skill
    base = sk.tasks[4]                                   # the shape at (0, 0)
    x0 = np.stack([p[0] for p in base.positions])
    for target in [(-10.0, -10.0), (5.0, -5.0), (-3.0, 7.0)]:   # a trained one and two unseen in range
        paths = sk.rollout(x0 + np.array(target), 3000, condition=np.array(target))
        assert np.allclose(sk.target_for(np.array(target)), target)
        assert np.linalg.norm(paths[:, -1] - target, axis=1).max() < 2.0
        assert np.allclose(sk.velocity(np.array(target), condition=np.array(target)), 0.0, atol=1e-4)


def test_shape_and_target_from_one_network():
    data = lasa_shape_target_conditioning(targets=((-10.0, -10.0), (10.0, 10.0)))
    sk = train_conditional_skill(data, FieldConfig(dim=2, hidden=(32, 32), anchor="pinned"), TrainConfig(**FAST))
    for k, task in enumerate(sk.tasks):
        c = sk.condition_of(k)
        assert np.allclose(sk.target_for(c), task.target, atol=1e-4)
        assert np.allclose(sk.velocity(task.target, condition=c), 0.0, atol=1e-4)
    assert not np.allclose(sk.velocity([-20.0, 5.0], condition=[0.0, -10.0, -10.0]),
                       sk.velocity([-20.0, 5.0], condition=[1.0, -10.0, -10.0]))


def test_bound_skill_is_a_plain_skill(target_skill, tmp_path):
    sk = target_skill
    c = np.array([3.0, -2.0])
    bound = sk.bind(c)
    x = np.array([[-15.0, 4.0], [2.0, 9.0]])
    assert np.allclose(bound.velocity(x), sk.velocity(x, condition=c), atol=1e-5)
    assert np.allclose(bound.jacobian(x), sk.jacobian(x, condition=c), atol=1e-4)
    assert np.allclose(bound.target, c)
    assert np.allclose(bound.rollout(x, 20, dt=0.01), sk.rollout(x, 20, dt=0.01, condition=c), atol=1e-4)
    with pytest.raises(NCDSError):
        bound.save(tmp_path / "b.skill")


def test_save_load_roundtrip(target_skill, tmp_path):
    path = target_skill.save(tmp_path / "t.skill")
    loaded = Skill.load(path)
    assert isinstance(loaded, ConditionalSkill)
    x = np.array([[-15.0, 4.0]])
    for c in ([0.0, 0.0], [7.0, -3.0]):
        assert np.allclose(loaded.velocity(x, condition=c), target_skill.velocity(x, condition=c), atol=1e-6)
    (tmp_path / "bad.skill").write_bytes(path.read_bytes()[:200])
    with pytest.raises(SkillFileError):
        Skill.load(tmp_path / "bad.skill")


def test_label_condition_trains_per_task_targets():
    shape = lasa_shape_conditioning()
    moved = ConditionalDataset("two", [shape.tasks[0], lasa_target_conditioning().tasks[8]], "label",
                               task_names=["Angle@0", "Angle@(10,10)"])
    sk = train_conditional_skill(moved, FieldConfig(dim=2, hidden=(32, 32), anchor="pinned"), TrainConfig(**FAST))
    for k in range(2):
        assert np.allclose(sk.target_for(k), moved.tasks[k].target, atol=1e-4)
        assert np.allclose(sk.velocity(moved.tasks[k].target, condition=k), 0.0, atol=1e-4)
        assert np.allclose(sk.classify(k), np.eye(2)[k])


def test_bad_conditions(target_skill):
    sk = target_skill
    x = np.array([-15.0, 4.0])
    with pytest.raises(NCDSError, match="conditional skill"):
        sk.velocity(x, condition=None)
    with pytest.raises(NCDSError, match="shape"):
        sk.velocity(x, condition=[1.0, 2.0, 3.0])
    with pytest.raises(NCDSError, match="numeric"):
        sk.velocity(x, condition="left")
    with pytest.raises(NCDSError, match="NaN"):
        sk.velocity(x, condition=[np.nan, 0.0])
    with pytest.raises(NCDSError, match="conditions for"):
        sk.velocity(np.zeros((3, 2)), condition=np.zeros((2, 2)))
    with pytest.raises(NCDSError, match="no task classes"):
        sk.classify([0.0, 0.0])
    label = ConditionConfig(kind="label", size=3)
    for bad in (0.5, 3, -1, "a"):
        with pytest.raises(NCDSError, match="label"):
            check_condition(label, bad)
    image = ConditionConfig(kind="image", size=3, image_shape=(16, 16, 3))
    with pytest.raises(NCDSError, match="dtype"):
        check_condition(image, np.zeros((16, 16, 3), dtype=np.float32))
    with pytest.raises(NCDSError, match="shape"):
        check_condition(image, np.zeros((16, 12, 3), dtype=np.uint8))
    with pytest.raises(NCDSError, match="shape"):
        check_condition(image, np.zeros((16, 16), dtype=np.uint8))
    assert check_condition(image, np.zeros((2, 16, 16, 3), dtype=np.uint8))[0].shape == (2, 16, 16, 3)


def test_condition_for_an_unconditional_skill(line_skill):
    with pytest.raises(NCDSError, match="not conditional"):
        line_skill.velocity([0.0, 0.0], condition=[1.0])
    with pytest.raises(NCDSError, match="not conditional"):
        line_skill.rollout([0.0, 0.0], 5, condition=0)


def test_bad_configs():
    with pytest.raises(NCDSError, match="kind"):
        ConditionConfig(kind="text")
    with pytest.raises(NCDSError, match="classes"):
        ConditionConfig(kind="label", size=1)
    with pytest.raises(NCDSError, match="last D"):
        ConditionalNCDS(FieldConfig(dim=2), ConditionConfig(kind="label", size=3), "condition",
                        torch.zeros(3, 2), torch.zeros(2), 1.0)
    with pytest.raises(NCDSError, match="model 'ncds'"):
        ConditionalNCDS(FieldConfig(dim=2, model="mlp"), ConditionConfig(size=2), "condition",
                        torch.zeros(1, 2), torch.zeros(2), 1.0)
    with pytest.raises(NCDSError, match="condition of 3"):
        _model().field(torch.zeros(1, 2))
    with pytest.raises(NCDSError, match="unknown conditional dataset"):
        load_conditional("lasa-cond:size")


def test_conditional_latent_skill(tmp_path):
    """One VAE and one conditional latent NCDS for two tasks with their own targets: at each
    condition a latent skill whose designed latent Jacobian is negative definite and whose
    decoded equilibrium is the task's target."""
    from ncds_drake.data.pose import load_pose
    from ncds_drake.skills.conditional_latent import ConditionalLatentSkill
    from ncds_drake.skills.latent import LatentSkill
    from ncds_drake.training.conditional import train_conditional_latent_skill
    pose = load_pose("Angle", "Sine")
    moved = ConditionalDataset("pose-two", [pose, translated_pose(pose)], "label")
    sk = train_conditional_latent_skill(moved, 2, FieldConfig(dim=2, hidden=(32, 32), anchor="pinned"),
                                        TrainConfig(epochs=30, subsample=10, progress=False),
                                        vae_train=TrainConfig(epochs=30, subsample=10, progress=False))
    z = torch.randn(32, 2)
    for k in range(2):
        bound = sk.bind(k)
        assert isinstance(bound, LatentSkill) and bound.dataset is moved.tasks[k]
        J = sk.latent.jacobian_hat(z.numpy(), condition=k)
        assert np.linalg.eigvalsh(0.5 * (J + J.transpose(0, 2, 1))).max() < 0
        z_star = sk.latent.target_for(k)
        assert np.allclose(bound.latent.velocity(z_star), 0.0, atol=1e-5)
        decoded = bound.decode(z_star)
        assert np.linalg.norm(decoded[:3] - moved.tasks[k].target[:3]) < 0.25 * np.ptp(pose.stacked()[0][:, :3])
    loaded = Skill.load(sk.save(tmp_path / "cl.skill"))
    assert isinstance(loaded, ConditionalLatentSkill)
    x = moved.tasks[1].positions[0][:3]
    assert np.allclose(loaded.velocity(x, condition=1), sk.velocity(x, condition=1), atol=1e-5)
    with pytest.raises(NCDSError, match="latent space"):
        train_conditional_latent_skill(lasa_target_conditioning(), 2)


def translated_pose(pose):
    from ncds_drake.data.conditional import translated
    shift = np.zeros(pose.dim)
    shift[:3] = 0.5 * np.ptp(pose.stacked()[0][:, :3], axis=0)
    return translated(pose, pose.target + shift, "pose-moved")


def test_backbones():
    from ncds_drake.fields.backbones import make_backbone
    cnn = make_backbone("small-cnn")
    assert not any(p.requires_grad for p in cnn.parameters()) and not cnn.training
    again = make_backbone("small-cnn")                   # fixed by its seed: the same features
    x = torch.rand(2, 3, 64, 64)
    assert torch.equal(cnn(x), again(x)) and cnn(x).shape == (2, cnn.features)
    with pytest.raises(NCDSError, match="torchvision"):    # not installed here, or no local weights
        make_backbone("torchvision:resnet18")
    with pytest.raises(NCDSError, match="unknown backbone"):
        make_backbone("resnet18")
