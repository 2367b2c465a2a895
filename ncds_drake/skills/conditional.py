"""The conditional skill: ẋ = f(x; ϖ) in the dataset's units, for any task condition ϖ.

Every query takes the raw condition (a vector, a task label or a uint8 image, checked by
``fields.conditions.check_condition``): one for all states or one per state.
:meth:`ConditionalSkill.bind` fixes one condition and returns a plain
:class:`~ncds_drake.skills.plain.Skill` (a :class:`BoundSkill`), so every tool made for a
skill (evaluation, audits, plots, a latent skill's latent field) works for one task.
"""

import copy

import numpy as np
import torch
from torch import nn

from ncds_drake.data.conditional import ConditionalDataset, translated
from ncds_drake.data.dataset import Dataset, Scaling
from ncds_drake.errors import NCDSError
from ncds_drake.fields.conditional import ConditionalNCDS
from ncds_drake.fields.conditions import ConditionConfig, Encoded, check_condition
from ncds_drake.fields.config import FieldConfig
from ncds_drake.fields.ncds_numpy import numpy_ncds
from ncds_drake.skills.base import Field, SkillBase, arrays_of, tensors_of
from ncds_drake.skills.plain import Skill
from ncds_drake.validate import as_states


class BoundModel(nn.Module):
    """f(y; ϖ) at one encoded condition, as an unconditional model y ↦ ẏ."""

    def __init__(self, model: ConditionalNCDS, embedding: torch.Tensor, x_star: torch.Tensor | None):
        super().__init__()
        self.inner = model
        self.register_buffer("embedding", embedding.detach().clone())
        self.register_buffer("x_star", None if x_star is None else x_star.detach().clone())
        self.config = model.config

    def with_condition(self, y):
        return torch.cat([y, self.embedding.expand(len(y), -1)], dim=-1)

    def jacobian_hat(self, y):
        """The designed Ĵ([y, ϖ]) at this condition, (B, D, D)."""
        return self.inner.field.jacobian_hat(self.with_condition(y))

    def epsilon(self, y):
        return self.inner.field.epsilon(self.with_condition(y))

    def forward(self, y, integrator=None, nodes=None):
        B = len(y)
        x_star = None if self.x_star is None else self.x_star.expand(B, -1)
        return self.inner.field(y, integrator, nodes, condition=self.embedding.expand(B, -1), target=x_star)


class BoundSkill(Skill):
    """One task of a conditional skill: a plain Skill at a fixed condition (not saved on its own)."""

    is_bound = True     # what export refuses by (its field runs through the condition encoder)

    def __init__(self, parent: "ConditionalSkill", condition):
        cond, single = check_condition(parent.condition_config, condition)
        if not single:
            raise NCDSError("bind takes one condition, not a batch")
        model = parent.model
        with torch.no_grad():
            encoded = model.encoder(cond)
            x_star = model.equilibrium(cond, encoded)
        task = parent.nearest_task(cond, encoded)
        target = parent.scaling.from_model(
            (model.field.target if x_star is None else x_star[0]).double().numpy())
        dataset = translated(parent.tasks[task], target, parent.tasks[task].name)
        super().__init__(BoundModel(model, encoded.embedding, x_star), parent.scaling, dataset,
                         {**parent.metadata, "bound_task": int(task)}, parent.train_config)
        self.condition = condition
        self.task = int(task)

    def sync_scaling(self):
        self.center = torch.as_tensor(self.scaling.center, dtype=self.model.embedding.dtype)
        self.scale = float(self.scaling.scale)

    def to(self, dtype: torch.dtype) -> "BoundSkill":
        other = copy.copy(self)
        other.model = copy.deepcopy(self.model).to(dtype)
        other.sync_scaling()
        return other

    def save(self, path):
        raise NCDSError("save the conditional skill itself, not one bound condition of it")


class ConditionalSkill(SkillBase, kind="conditional"):
    """A learned conditional field ẋ = f(x; ϖ) in the demonstrations' units.

    ``target`` is the first task's equilibrium; ``target_for(ϖ)`` (or ``bind(ϖ).target``)
    is any condition's.
    """

    is_conditional = True

    def __init__(self, model: ConditionalNCDS, scaling: Scaling, tasks: list[Dataset], conditions,
                 task_names: list[str], metadata: dict, train_config: dict | None = None, task_images=None):
        self.model = model.eval()
        self.task_images = None if task_images is None else np.asarray(task_images, dtype=np.uint8)
        self.scaling = scaling
        self.tasks = list(tasks)
        self.conditions = None if conditions is None else np.asarray(conditions, dtype=np.float64)
        self.task_names = list(task_names)
        self.metadata = dict(metadata)
        self.train_config = dict(train_config or {})
        self.dataset = ConditionalDataset("tasks", self.tasks, "label").combined()
        self.center = torch.as_tensor(scaling.center, dtype=torch.float32)
        self.scale = float(scaling.scale)
        self.fast_field = numpy_ncds(model.field)   # f(y; ϖ) in numpy, its dtype (weights read now), or None

    @property
    def dim(self) -> int:
        return self.model.config.dim

    @property
    def dtype(self) -> torch.dtype:
        return self.center.dtype

    @property
    def target(self) -> np.ndarray:
        return self.target_for(self.condition_of(0))

    @property
    def config(self) -> FieldConfig:
        return self.model.config

    @property
    def condition_config(self) -> ConditionConfig:
        return self.model.condition_config

    @property
    def n_tasks(self) -> int:
        return len(self.tasks)

    @property
    def equilibrium_rule(self) -> str:
        """Where x*(ϖ) comes from: ``common``, ``condition`` or ``task`` (``fields.conditional``)."""
        return self.model.equilibrium_rule

    def to(self, dtype: torch.dtype) -> "ConditionalSkill":
        other = copy.copy(self)
        other.model = copy.deepcopy(self.model).to(dtype)
        other.center = self.center.to(dtype)
        other.fast_field = numpy_ncds(other.model.field)
        return other

    def default_dt(self, condition) -> float:
        """The first task's mean sampling interval (the tasks may differ)."""
        return self.tasks[0].dt

    def condition_of(self, k: int):
        """Task k's raw condition: its vector, the label k, or (image skills) the example image
        of task k stored at training."""
        kind = self.condition_config.kind
        if kind == "image":
            if self.task_images is None:
                raise NCDSError("this image skill stores no example image per task (an older file): pass an image "
                                "as the condition, e.g. one of the training set's")
            return self.task_images[k]
        return self.conditions[k] if kind == "vector" else int(k)

    def nearest_task(self, condition: torch.Tensor, encoded: Encoded) -> int:
        """The trained task a (single, checked) condition is closest to: the most probable
        class, or the nearest trained condition vector."""
        if encoded.logits is not None:
            return int(encoded.logits[0].argmax())
        return int(np.argmin(np.linalg.norm(self.conditions - condition[0].double().numpy(), axis=1)))

    def bind(self, condition) -> BoundSkill:
        """The plain skill of one condition (see the module docstring)."""
        return BoundSkill(self, condition)

    # A control loop keeps the encoded condition while it does not change.
    def encode_condition(self, condition) -> tuple[Encoded, torch.Tensor | None]:
        """(encoded, x*) of one checked raw condition, for :meth:`velocity_at`."""
        cond, _ = check_condition(self.condition_config, condition)
        with torch.no_grad():
            encoded = self.model.encoder(cond[:1])
            return encoded, self.model.equilibrium(cond[:1], encoded)

    def velocity_at(self, x, encoded: Encoded, x_star) -> np.ndarray:
        """ẋ (D,) at one state and an encoded condition from :meth:`encode_condition`, in
        numpy where the field has its twin (``fields.ncds_numpy``, float32 like the torch
        model's weights), else in torch."""
        arr, _ = as_states(x, self.dim)
        if self.fast_field is not None:
            y = (arr - self.scaling.center) / self.scale
            target = None if x_star is None else x_star[0].double().numpy()
            return self.scale * self.fast_field(y, encoded.embedding[0].double().numpy(), target)[0]
        with torch.no_grad():
            y = (torch.from_numpy(arr).to(self.dtype) - self.center) / self.scale
            return (self.scale * self.model.velocity(y, encoded, x_star))[0].double().numpy()

    def equilibrium_of(self, x_star) -> np.ndarray:
        """x* (D,) in the dataset's units, from :meth:`encode_condition`'s model-unit x*."""
        y = self.model.field.target if x_star is None else x_star[0]
        return self.scaling.from_model(y.double().numpy())

    # The field at raw conditions, in the dataset's units.
    def field_at(self, condition, batch: int) -> Field:
        """Encodes the condition(s) once; the returned field keeps them (rows align with x)."""
        cond, _ = check_condition(self.condition_config, condition, batch)
        with torch.no_grad():
            encoded = self.model.encoder(cond)
            x_star = self.model.equilibrium(cond, encoded)
        return lambda x: self.scale * self.model.velocity((x - self.center) / self.scale, encoded, x_star)

    def jacobian_hat(self, x, *, condition) -> np.ndarray:
        """The designed Ĵ([x, ϖ]) (model coordinates, where the bound −ε holds): (B, D, D)."""
        xt, _ = self.states(x)
        cond, _ = check_condition(self.condition_config, condition, len(xt))
        with torch.no_grad():
            return self.model.jacobian_hat((xt - self.center) / self.scale, cond).double().numpy()

    def target_for(self, condition) -> np.ndarray:
        """x*(ϖ), the equilibrium the field has at this condition: (D,) or (B, D)."""
        cond, single = check_condition(self.condition_config, condition)
        with torch.no_grad():
            encoded = self.model.encoder(cond)
            x_star = self.model.equilibrium(cond, encoded)
        y = self.model.field.target.expand(len(cond), -1) if x_star is None else x_star
        x = self.scaling.from_model(y.double().numpy())
        return x[0] if single else x

    def classify(self, condition) -> np.ndarray:
        """Task probabilities (K,) or (B, K) of a label or image condition."""
        if self.condition_config.kind == "vector":
            raise NCDSError("a vector condition has no task classes to predict")
        cond, single = check_condition(self.condition_config, condition)
        with torch.no_grad():
            p = self.model.encoder(cond).weights().double().numpy()
        return p[0] if single else p

    # Files.
    def payload(self) -> dict:
        state = {k: v.detach().cpu().float() for k, v in self.model.state_dict().items()}
        if self.condition_config.backbone != "small-cnn":   # torchvision weights stay in the hub cache
            state = {k: v for k, v in state.items() if not k.startswith("encoder.backbone.")}
        return {"model_config": self.config.to_dict(), "condition_config": self.condition_config.to_dict(),
                "equilibrium": self.model.equilibrium_rule, "state_dict": state,
                "targets": self.model.targets.clone(), "model_center": self.model.center.clone(),
                "model_scale": self.model.scale,
                "scaling": {"center": torch.as_tensor(self.scaling.center), "scale": float(self.scaling.scale)},
                "tasks": [tensors_of(t.to_arrays()) for t in self.tasks], "task_names": self.task_names,
                "conditions": None if self.conditions is None else torch.as_tensor(self.conditions),
                "metadata": self.metadata, "train_config": self.train_config,
                **({} if self.task_images is None else {"task_images": torch.from_numpy(self.task_images)})}

    @classmethod
    def from_payload(cls, d: dict, path) -> "ConditionalSkill":
        condition = ConditionConfig(**d["condition_config"])
        model = ConditionalNCDS(FieldConfig(**d["model_config"]), condition, d["equilibrium"], d["targets"],
                                d["model_center"], d["model_scale"])
        strict = condition.backbone == "small-cnn"
        missing, unexpected = model.load_state_dict(d["state_dict"], strict=strict)
        if unexpected or any(not k.startswith("encoder.backbone.") for k in missing):
            raise KeyError(f"state_dict keys do not match: missing {missing}, unexpected {unexpected}")
        scaling = Scaling(d["scaling"]["center"].numpy().astype(np.float64), float(d["scaling"]["scale"]))
        tasks = [Dataset.from_arrays(arrays_of(t)) for t in d["tasks"]]
        conditions = None if d["conditions"] is None else d["conditions"].numpy()
        images = d["task_images"].numpy() if "task_images" in d else None
        return cls(model, scaling, tasks, conditions, d["task_names"], d["metadata"], d.get("train_config"), images)
