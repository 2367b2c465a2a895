"""Training a conditional NCDS: every task's demonstrations with their condition, one network.

The loss is L_vel + L_ε (``training.loop``), and for an image condition + w·L_CE, the
cross-entropy of the classifier on the task label (paper Sec. vision-based grasp-and-drop:
the backbone frozen, head and NCDS trained end to end). The frozen backbone's features of
every training image are computed once; each minibatch pairs every sample with a random
training image of its task (the paper pairs each sample with every snapshot: the same
loss in expectation). A share ``holdout`` of each task's images is kept out of training
and its label accuracy is stored in the skill's metadata.
"""

import time
from dataclasses import asdict

import numpy as np
import torch
from torch import nn

from ncds_drake.data.conditional import ConditionalDataset
from ncds_drake.data.dataset import Scaling
from ncds_drake.errors import NCDSError
from ncds_drake.fields.conditional import ConditionalNCDS
from ncds_drake.fields.conditions import ConditionConfig
from ncds_drake.fields.config import FieldConfig
from ncds_drake.skills.conditional import ConditionalSkill
from ncds_drake.skills.conditional_latent import ConditionalLatentSkill
from ncds_drake.training.latent import default_transition_rate, fit_latent_vae, latent_dataset
from ncds_drake.training.loop import TrainConfig, fit


def default_equilibrium(data: ConditionalDataset) -> str:
    """``task`` for labels and images; for vectors ``condition`` when each task's condition
    ends with its target, ``common`` when all tasks share one target."""
    targets = data.targets
    if data.kind != "vector":
        return "task"
    D = data.dim
    if data.conditions.shape[1] >= D and np.allclose(data.conditions[:, -D:], targets, atol=1e-6):
        return "condition"
    if np.allclose(targets, targets[0], atol=1e-6):
        return "common"
    raise NCDSError(f"the tasks of {data.name!r} end at different targets that the condition does not "
                    "give; use a label condition (equilibrium 'task') or put the target in the condition")


def default_condition(data: ConditionalDataset, **options) -> ConditionConfig:
    """The condition config a dataset implies (``options`` override, e.g. embedding, backbone)."""
    if data.kind == "vector":
        c = data.conditions
        spread = c.std(axis=0)
        return ConditionConfig(kind="vector", size=c.shape[1], center=c.mean(axis=0).tolist(),
                               scale=np.where(spread > 0, spread, 1.0).tolist(), **options)
    if data.kind == "label":
        return ConditionConfig(kind="label", size=data.n_tasks, **options)
    return ConditionConfig(kind="image", size=data.n_tasks, image_shape=data.images.shape[1:], **options)


def holdout_split(labels: np.ndarray, share: float, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Indices (train, held out) with ``share`` of each label's images held out."""
    rng = np.random.default_rng(seed)
    train, held = [], []
    for k in np.unique(labels):
        idx = rng.permutation(np.flatnonzero(labels == k))
        n = int(round(share * len(idx)))
        held.append(idx[:n])
        train.append(idx[n:])
    return np.concatenate(train), np.concatenate(held)


def train_conditional_skill(data: ConditionalDataset, model_config: FieldConfig | None = None,
                            train_config: TrainConfig | None = None, condition: ConditionConfig | None = None,
                            equilibrium: str | None = None, holdout: float = 0.2) -> ConditionalSkill:
    """Learn one conditional field for every task of ``data`` (see the module docstring)."""
    cfg = (train_config or TrainConfig()).resolved("ncds")
    mcfg = model_config or FieldConfig(dim=data.dim)
    if mcfg.dim != data.dim:
        raise NCDSError(f"model dimension {mcfg.dim} does not match the dataset's D={data.dim}")
    if not 0 <= holdout < 1:
        raise NCDSError(f"holdout must be in [0, 1), got {holdout}")
    condition = condition or default_condition(data)
    equilibrium = equilibrium or default_equilibrium(data)
    torch.manual_seed(cfg.seed)
    combined = data.combined()
    scaling = Scaling.fit(combined) if cfg.scale else Scaling.identity(data.dim)
    to_t = lambda a: torch.as_tensor(np.asarray(a), dtype=torch.float32)  # noqa: E731
    model = ConditionalNCDS(mcfg, condition, equilibrium, to_t(scaling.to_model(data.targets)),
                            to_t(scaling.center), scaling.scale)

    xs, xdots, tasks = [], [], []
    for k, t in enumerate(data.tasks):
        x, xdot = t.stacked()
        xs.append(x[::cfg.subsample])
        xdots.append(xdot[::cfg.subsample])
        tasks.append(np.full(len(xs[-1]), k))
    x = to_t(scaling.to_model(np.concatenate(xs)))
    xdot = to_t(np.concatenate(xdots) / scaling.scale)
    task = torch.as_tensor(np.concatenate(tasks), dtype=torch.long)
    raw, held = None, None
    if data.kind == "vector":
        raw = to_t(data.conditions)[task]
    elif data.kind == "image":
        train_idx, held = holdout_split(data.image_labels, holdout, cfg.seed)
        features = model.encoder.features(torch.from_numpy(data.images[train_idx]))
        model.encoder.fit_feature_normalisation(features)
        pools = [torch.as_tensor(np.flatnonzero(data.image_labels[train_idx] == k)) for k in range(data.n_tasks)]
        generator = torch.Generator().manual_seed(cfg.seed)

        def pick_images(idx):  # one random training image of each sample's task
            choice = [pools[k][torch.randint(len(pools[k]), (1,), generator=generator)] for k in task[idx].tolist()]
            return features[torch.cat(choice)]

    cross_entropy = nn.CrossEntropyLoss()

    def batch_loss(idx):
        k = task[idx]
        if data.kind == "image":
            encoded = model.encoder.from_features(pick_images(idx))
            cond = None
        else:
            cond = raw[idx] if raw is not None else k
            encoded = model.encoder(cond)
        x_star = model.equilibrium(cond, encoded, task=k)
        v = model.velocity(x[idx], encoded, x_star)
        loss = torch.mean((v - xdot[idx]).pow(2).sum(-1)) + model.field.regularisation_loss(x[idx], encoded.embedding)
        if data.kind == "image":
            loss = loss + condition.ce_weight * cross_entropy(encoded.logits, k)
        return loss

    started = time.perf_counter()
    history = fit(model, len(x), batch_loss, cfg)
    model.eval()
    metadata = {"dataset": data.name, "units": data.units, "kind": "conditional", "condition": data.kind,
                "tasks": data.n_tasks, "samples": int(len(x)), "training_seconds": time.perf_counter() - started,
                "final_loss": float(history["best_loss"]), "epochs": int(history["epochs"]),
                "loss_history": [float(v) for v in history["losses"]],
                "created": time.strftime("%Y-%m-%dT%H:%M:%S%z")}
    if held is not None and len(held):
        with torch.no_grad():
            logits = model.encoder(torch.from_numpy(data.images[held])).logits
        metadata["heldout_images"] = int(len(held))
        metadata["heldout_label_accuracy"] = float((logits.argmax(-1).numpy() == data.image_labels[held]).mean())
        metadata["heldout_indices"] = [int(i) for i in held]
    return ConditionalSkill(model.cpu(), scaling, data.tasks, data.conditions if data.kind == "vector" else None,
                            data.task_names, metadata, train_config=asdict(cfg),
                            task_images=task_images(data, held) if data.kind == "image" else None)


def task_images(data: ConditionalDataset, held) -> np.ndarray:
    """One image per task (K, H, W, 3), a held-out one where there is one: the condition
    ``ConditionalSkill.condition_of(k)`` gives for task k (evaluation and plots per task)."""
    held = set(int(i) for i in (held if held is not None else ()))
    out = []
    for k in range(data.n_tasks):
        idx = np.flatnonzero(data.image_labels == k)
        out.append(data.images[next((i for i in idx if i in held), idx[0])])
    return np.stack(out)


def train_conditional_latent_skill(data: ConditionalDataset, latent_dim: int, model_config: FieldConfig | None = None,
                                   train_config: TrainConfig | None = None, vae_train: TrainConfig | None = None,
                                   vae_options: dict | None = None, equilibrium: str | None = None):
    """Train the VAE on all tasks, encode each, and one conditional NCDS on the codes."""
    equilibrium = equilibrium or default_equilibrium(data)
    if equilibrium == "condition":
        raise NCDSError("in latent space the equilibrium must be 'common' or 'task' (a target in the condition "
                        "is an ambient point, not a latent code); use a label condition for per-task targets")
    started = time.perf_counter()
    cfg = train_config or TrainConfig()
    combined = data.combined()
    vae, vae_history = fit_latent_vae(combined, latent_dim, vae_train or cfg, vae_options)
    codes = ConditionalDataset(f"latent:{data.name}", [latent_dataset(vae, t) for t in data.tasks], data.kind,
                               data.conditions, data.task_names, data.images, data.image_labels)
    mcfg = model_config or FieldConfig(dim=latent_dim)
    if mcfg.dim != latent_dim:
        mcfg = FieldConfig(**{**asdict(mcfg), "dim": latent_dim})
    latent = train_conditional_skill(codes, mcfg, cfg, equilibrium=equilibrium)
    with torch.no_grad():
        r = torch.cat([vae.encode(torch.as_tensor(p, dtype=torch.float32))[1].norm(dim=-1)
                       for t in data.tasks for p in t.positions])
    transition = {"rate": default_transition_rate(combined), "tolerance": max(float(r.max()), 1e-6)}
    metadata = {"dataset": data.name, "units": data.units, "kind": "conditional-latent", "latent_dim": latent_dim,
                "vae_seconds": float(vae_history["seconds"]), "vae_epochs": int(vae_history["epochs"]),
                "training_seconds": time.perf_counter() - started,
                "created": time.strftime("%Y-%m-%dT%H:%M:%S%z")}
    return ConditionalLatentSkill(vae, latent, data.tasks, metadata, transition)
