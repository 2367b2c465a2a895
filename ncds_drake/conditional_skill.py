"""The saved conditional skill: ẋ = f(x; ϖ) in the dataset's units, for any task condition.

A :class:`ConditionalSkill` is what the CLI and the Drake layer use; every query takes the
raw condition (a vector, a task label or a uint8 image, checked by
``conditions.check_condition``). :meth:`ConditionalSkill.bind` fixes one condition and
returns a plain :class:`~ncds_drake.skill.Skill` (its ``velocity``, ``jacobian``,
``rollout``, ``target``), so every tool made for a skill (evaluation, audits, plots, a
latent skill's latent field) works for one task of a conditional one.
"""

import copy

import numpy as np
import torch
from torch import nn

from ncds_drake import __version__
from ncds_drake.conditional import ConditionalNCDS
from ncds_drake.conditions import ConditionConfig, check_condition
from ncds_drake.data.conditional import ConditionalDataset, translated
from ncds_drake.data.dataset import Dataset, Scaling
from ncds_drake.errors import NCDSError, SkillFileError
from ncds_drake.files import atomic_write
from ncds_drake.integrate import rollout
from ncds_drake.jacobian import jacobian_of
from ncds_drake.ncds import NCDSConfig
from ncds_drake.skill import SKILL_FORMAT, SKILL_VERSION, Skill, _arrays, _tensors, rollout_step
from ncds_drake.validate import as_states, positive_int


class _BoundModel(nn.Module):
    """f(y; ϖ) at one encoded condition, as an unconditional model y ↦ ẏ."""

    def __init__(self, model: ConditionalNCDS, embedding: torch.Tensor, x_star: torch.Tensor | None):
        super().__init__()
        self.inner = model
        self.register_buffer("embedding", embedding.detach().clone())
        self.register_buffer("x_star", None if x_star is None else x_star.detach().clone())
        self.config = model.config

    def _with_condition(self, y):
        return torch.cat([y, self.embedding.expand(len(y), -1)], dim=-1)

    def jacobian_hat(self, y):
        """The designed Ĵ([y, ϖ]) at this condition, (B, D, D)."""
        return self.inner.field.jacobian_hat(self._with_condition(y))

    def epsilon(self, y):
        return self.inner.field.epsilon(self._with_condition(y))

    def forward(self, y, integrator=None, nodes=None):
        B = len(y)
        x_star = None if self.x_star is None else self.x_star.expand(B, -1)
        return self.inner.field(y, integrator, nodes, condition=self.embedding.expand(B, -1), target=x_star)


class BoundSkill(Skill):
    """One task of a conditional skill: a plain Skill at a fixed condition (not saved on its own)."""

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
        super().__init__(_BoundModel(model, encoded.embedding, x_star), parent.scaling, dataset,
                         {**parent.metadata, "bound_task": int(task)}, parent.train_config)
        self.condition = condition
        self.task = int(task)

    def _sync_scaling(self):
        self._center = torch.as_tensor(self.scaling.center, dtype=self.model.embedding.dtype)
        self._scale = float(self.scaling.scale)

    def to(self, dtype: torch.dtype) -> "BoundSkill":
        """A copy computing in ``dtype`` (e.g. float64 for audits); the encoding is kept."""
        other = copy.copy(self)
        other.model = copy.deepcopy(self.model).to(dtype)
        other._sync_scaling()
        return other

    def save(self, path):
        raise NCDSError("save the conditional skill itself, not one bound condition of it")


class ConditionalSkill:
    """A learned conditional field ẋ = f(x; ϖ) in the demonstrations' units."""

    def __init__(self, model: ConditionalNCDS, scaling: Scaling, tasks: list[Dataset], conditions,
                 task_names: list[str], metadata: dict, train_config: dict | None = None):
        self.model = model.eval()
        self.scaling = scaling
        self.tasks = list(tasks)
        self.conditions = None if conditions is None else np.asarray(conditions, dtype=np.float64)
        self.task_names = list(task_names)
        self.metadata = dict(metadata)
        self.train_config = dict(train_config or {})
        self._center = torch.as_tensor(scaling.center, dtype=torch.float32)
        self._scale = float(scaling.scale)

    @property
    def dim(self) -> int:
        return self.model.config.dim

    @property
    def config(self) -> NCDSConfig:
        return self.model.config

    @property
    def condition_config(self) -> ConditionConfig:
        return self.model.condition_config

    @property
    def n_tasks(self) -> int:
        return len(self.tasks)

    @property
    def dataset(self) -> Dataset:
        """All tasks' demonstrations as one Dataset (bounds, plots)."""
        return ConditionalDataset("tasks", self.tasks, "label").combined()

    def condition_of(self, k: int):
        """Task k's raw condition (its vector, or the label k)."""
        return self.conditions[k] if self.condition_config.kind == "vector" else int(k)

    def nearest_task(self, condition: torch.Tensor, encoded) -> int:
        """The trained task a (single, checked) condition is closest to: the most probable
        class, or the nearest trained condition vector."""
        if encoded.logits is not None:
            return int(encoded.logits[0].argmax())
        return int(np.argmin(np.linalg.norm(self.conditions - condition[0].double().numpy(), axis=1)))

    def bind(self, condition) -> BoundSkill:
        """The plain skill of one condition (see the module docstring)."""
        return BoundSkill(self, condition)

    def encode(self, condition):
        """(encoded, x*) of one checked raw condition: what a control loop keeps while the
        condition does not change (``velocity_at`` uses it)."""
        cond, _ = check_condition(self.condition_config, condition)
        with torch.no_grad():
            encoded = self.model.encoder(cond[:1])
            return encoded, self.model.equilibrium(cond[:1], encoded)

    def velocity_at(self, x, encoded, x_star) -> np.ndarray:
        """ẋ (D,) at one state and an encoded condition from :meth:`encode`."""
        arr, _ = as_states(x, self.dim)
        with torch.no_grad():
            y = (torch.from_numpy(arr).float() - self._center) / self._scale
            return (self._scale * self.model.velocity(y, encoded, x_star))[0].double().numpy()

    # Queries, in the dataset's units.
    def field(self, x: torch.Tensor, condition: torch.Tensor) -> torch.Tensor:
        """f(x; ϖ) for a torch batch (B, D) and checked raw conditions (B, …); differentiable in x."""
        return self._scale * self.model((x - self._center) / self._scale, condition)

    def _inputs(self, x, condition, name="state"):
        arr, single = as_states(x, self.dim, name)
        cond, _ = check_condition(self.condition_config, condition, len(arr))
        return torch.from_numpy(arr).float(), cond, single

    def velocity(self, x, condition) -> np.ndarray:
        """ẋ = f(x; ϖ) for one state (D,) or a batch (B, D), with one condition or one per state."""
        xt, cond, single = self._inputs(x, condition)
        with torch.no_grad():
            v = self.field(xt, cond).numpy().astype(np.float64)
        return v[0] if single else v

    def jacobian(self, x, condition) -> np.ndarray:
        """∂f/∂x of the realized field at fixed ϖ (autograd): (D, D) or (B, D, D)."""
        xt, cond, single = self._inputs(x, condition)
        J = jacobian_of(lambda y: self.field(y, cond), xt).detach().numpy().astype(np.float64)
        return J[0] if single else J

    def jacobian_hat(self, x, condition) -> np.ndarray:
        """The designed Ĵ([x, ϖ]) (model coordinates, where the bound −ε holds): (B, D, D)."""
        xt, cond, _ = self._inputs(x, condition)
        with torch.no_grad():
            return self.model.jacobian_hat((xt - self._center) / self._scale, cond).double().numpy()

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

    def rollout(self, x0, steps: int, condition, dt=None, method: str = "rk4") -> np.ndarray:
        """Integral curves from x0 (D,) or (B, D) at the condition(s): (steps + 1, D) or (B, steps + 1, D)."""
        xt, cond, single = self._inputs(x0, condition, "x0")
        steps = positive_int(steps, "steps")
        dt = rollout_step(dt, len(xt), method, self.tasks[0].dt, torch.float32)
        with torch.no_grad():
            encoded = self.model.encoder(cond)          # encoded once: the condition is fixed
            x_star = self.model.equilibrium(cond, encoded)
            field = lambda x: self._scale * self.model.velocity((x - self._center) / self._scale,  # noqa: E731
                                                                encoded, x_star)
            path = rollout(field, xt, steps, dt, method).numpy().astype(np.float64)
        if not np.all(np.isfinite(path)):
            raise NCDSError(f"the rollout left the finite range (dt={dt} may be too large for {method})")
        return path[0] if single else path

    # Files.
    def to_dict(self) -> dict:
        state = {k: v.detach().cpu().float() for k, v in self.model.state_dict().items()}
        if self.condition_config.backbone != "small-cnn":   # torchvision weights stay in the hub cache
            state = {k: v for k, v in state.items() if not k.startswith("encoder.backbone.")}
        return {"format": SKILL_FORMAT, "version": SKILL_VERSION, "kind": "conditional",
                "ncds_drake_version": __version__, "model_config": self.config.to_dict(),
                "condition_config": self.condition_config.to_dict(),
                "equilibrium": self.model.equilibrium_rule, "state_dict": state,
                "targets": self.model.targets.clone(), "model_center": self.model.center.clone(),
                "model_scale": self.model.scale,
                "scaling": {"center": torch.as_tensor(self.scaling.center), "scale": float(self.scaling.scale)},
                "tasks": [_tensors(t.to_arrays()) for t in self.tasks], "task_names": self.task_names,
                "conditions": None if self.conditions is None else torch.as_tensor(self.conditions),
                "metadata": self.metadata, "train_config": self.train_config}

    def save(self, path):
        """Write the skill atomically (a failed write never replaces a good file)."""
        return atomic_write(path, lambda f: torch.save(self.to_dict(), f), binary=True)

    @classmethod
    def from_dict(cls, d: dict, path) -> "ConditionalSkill":
        try:
            condition = ConditionConfig(**d["condition_config"])
            model = ConditionalNCDS(NCDSConfig(**d["model_config"]), condition, d["equilibrium"], d["targets"],
                                    d["model_center"], d["model_scale"])
            strict = condition.backbone == "small-cnn"
            missing, unexpected = model.load_state_dict(d["state_dict"], strict=strict)
            if unexpected or any(not k.startswith("encoder.backbone.") for k in missing):
                raise KeyError(f"state_dict keys do not match: missing {missing}, unexpected {unexpected}")
            scaling = Scaling(d["scaling"]["center"].numpy().astype(np.float64), float(d["scaling"]["scale"]))
            tasks = [Dataset.from_arrays(_arrays(t)) for t in d["tasks"]]
            conditions = None if d["conditions"] is None else d["conditions"].numpy()
            return cls(model, scaling, tasks, conditions, d["task_names"], d["metadata"], d.get("train_config"))
        except (KeyError, TypeError, ValueError, RuntimeError) as exc:
            raise SkillFileError(path, f"conditional skill file is incomplete or inconsistent: {exc}") from None
