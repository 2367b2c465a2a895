"""The plain skill: one velocity field ẋ = f(x) learned in the demonstrations' space.

It works in the dataset's units (LASA: mm, mm/s) and hides the model coordinates
y = (x − c)/s of training: ẋ = s · f((x − c)/s), which leaves ∂f/∂x unchanged.
"""

import dataclasses

import numpy as np
import torch

from ncds_drake.data.dataset import Dataset, Scaling
from ncds_drake.fields.build import build_field
from ncds_drake.fields.config import FieldConfig
from ncds_drake.skills.base import Field, SkillBase, arrays_of, finite, tensors_of
from ncds_drake.validate import as_states


class Skill(SkillBase, kind="plain"):
    """A learned velocity field ẋ = f(x) in the demonstrations' units (any ``FieldConfig.model``)."""

    def __init__(self, model, scaling: Scaling, dataset: Dataset, metadata: dict,
                 train_config: dict | None = None):
        self.model = model.eval()
        self.scaling = scaling
        self.dataset = dataset
        self.metadata = dict(metadata)
        self.train_config = dict(train_config or {})
        self.sync_scaling()
        numpy_field = getattr(self.model, "numpy_field", None)
        self.fast_field = numpy_field() if numpy_field else None   # the same f in numpy (weights read now), or None
        self.compiled = None                                       # the native query, once ``compile`` built it

    def sync_scaling(self) -> None:
        """Cache c and s in the model's dtype (after construction or a dtype change)."""
        dtype = next(self.model.parameters()).dtype
        self.center = torch.as_tensor(self.scaling.center, dtype=dtype)
        self.scale = float(self.scaling.scale)

    @property
    def dim(self) -> int:
        return self.model.config.dim

    @property
    def config(self) -> FieldConfig:
        return self.model.config

    @property
    def dtype(self) -> torch.dtype:
        return self.center.dtype

    @property
    def target(self) -> np.ndarray:
        """The equilibrium in the dataset's units (for ``anchor="learned"``, the initial x0)."""
        return self.dataset.target.copy()

    def to(self, dtype: torch.dtype) -> "Skill":
        model = build_field(dataclasses.replace(self.config))
        model.load_state_dict(self.model.state_dict())
        return Skill(model.to(dtype), self.scaling, self.dataset, self.metadata, self.train_config)

    def field(self, x: torch.Tensor) -> torch.Tensor:
        """ẋ = s · f((x − c)/s) for a torch batch (B, D) in the dataset's units; differentiable."""
        return self.scale * self.model((x - self.center) / self.scale)

    def field_at(self, condition, batch: int) -> Field:
        self.check_no_condition(condition)
        return self.field

    def velocity(self, x, *, condition=None) -> np.ndarray:
        """As :meth:`SkillBase.velocity`; a model with a numpy path (``metric`` on the coupling
        chart, in float64; ``ncds``, in the model's dtype) answers in numpy, which is several
        times quicker for one state, and after :meth:`compile` from its native library,
        quicker again."""
        if self.fast_field is None:
            return super().velocity(x, condition=condition)
        self.check_no_condition(condition)
        arr, single = as_states(x, self.dim, "state")
        if self.compiled is not None:
            v = finite(self.compiled(arr), "the velocity")
        else:
            v = finite(self.scale * self.fast_field((arr - self.scaling.center) / self.scale), "the velocity")
        return v[0] if single else v

    def compile(self, tolerance: float = 1e-5, *, cache=None, progress: bool = False) -> "Skill":
        """Build the field as a native library (the default model, ``metric`` on the coupling
        chart: ``compiled.native``; seconds, once per machine, then from the compile cache),
        checked against the eager float64 field; ``velocity`` then calls it. Another model,
        or no C++ compiler, is one clear NCDSError."""
        from ncds_drake.compiled.native import native_query

        self.compiled = native_query(self, tolerance=tolerance, cache=cache, progress=progress)
        return self

    def payload(self) -> dict:
        return {"model_config": self.config.to_dict(), "train_config": self.train_config,
                "state_dict": {k: v.detach().cpu().float() for k, v in self.model.state_dict().items()},
                "scaling": {"center": torch.as_tensor(self.scaling.center), "scale": float(self.scaling.scale)},
                "dataset": tensors_of(self.dataset.to_arrays()), "metadata": self.metadata}

    @classmethod
    def from_payload(cls, d: dict, path) -> "Skill":
        options = dict(d["model_config"])
        if options.get("model") == "metric":
            options.setdefault("chart", "spline")   # files from before the coupling chart (0.2)
        model = build_field(FieldConfig(**options))
        model.load_state_dict(d["state_dict"])
        scaling = Scaling(d["scaling"]["center"].numpy().astype(np.float64), float(d["scaling"]["scale"]))
        return cls(model, scaling, Dataset.from_arrays(arrays_of(d["dataset"])), d["metadata"], d.get("train_config"))
