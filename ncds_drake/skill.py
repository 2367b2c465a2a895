"""The saved skill: one file with config, weights, preprocessing, demonstrations, metadata.

A ``Skill`` is the one object the Drake layer and the CLI need. It works in the
dataset's units (LASA: mm, mm/s) and hides the model coordinates y = (x − c)/s.
Files are written atomically and read with ``torch.load(weights_only=True)``: nothing in
them is unpickled as code.
"""

import dataclasses
from pathlib import Path

import numpy as np
import torch

from ncds_drake import __version__
from ncds_drake.data.dataset import Dataset, Scaling
from ncds_drake.errors import NCDSError, SkillFileError
from ncds_drake.fields import build_field
from ncds_drake.files import atomic_write
from ncds_drake.integrate import FIXED_STEP, rollout
from ncds_drake.jacobian import jacobian_of
from ncds_drake.ncds import NCDSConfig
from ncds_drake.validate import as_states, positive, positive_int

SKILL_FORMAT = "ncds-drake-skill"
SKILL_VERSION = 1


def _tensors(d: dict) -> dict:
    return {k: torch.as_tensor(v) if isinstance(v, np.ndarray) else v for k, v in d.items()}


def _arrays(d: dict) -> dict:
    return {k: v.numpy() if isinstance(v, torch.Tensor) else v for k, v in d.items()}


def rollout_step(dt, batch: int, method: str, default: float, dtype: torch.dtype):
    """A rollout's step: ``default`` for None, a positive number, or (fixed-step methods)
    one positive step per start as a (batch, 1) tensor."""
    if dt is None:
        return default
    if np.ndim(dt) == 0:
        return positive(dt, "dt")
    dt = np.asarray(dt, dtype=np.float64).reshape(-1)
    if dt.shape != (batch,) or not np.all(dt > 0) or method not in FIXED_STEP:
        raise NCDSError(f"dt must be a positive number or, for {FIXED_STEP}, a positive "
                        f"array of shape ({batch},); got shape {dt.shape} with method {method!r}")
    return torch.from_numpy(dt).to(dtype).unsqueeze(-1)


def no_condition(condition) -> None:
    """An unconditional skill refuses a condition (rather than ignoring it)."""
    if condition is not None:
        raise NCDSError("this skill is not conditional: it takes no condition (train one with "
                        "`ncds-drake train-conditional` to condition on a task)")


class Skill:
    """A learned contractive velocity field ẋ = f(x) in the demonstrations' units."""

    def __init__(self, model, scaling: Scaling, dataset: Dataset, metadata: dict,
                 train_config: dict | None = None):
        self.model = model.eval()
        self.scaling = scaling
        self.dataset = dataset
        self.metadata = dict(metadata)
        self.train_config = dict(train_config or {})
        self._sync_scaling()

    def _sync_scaling(self):
        dtype = next(self.model.parameters()).dtype
        self._center = torch.as_tensor(self.scaling.center, dtype=dtype)
        self._scale = float(self.scaling.scale)

    @property
    def dim(self) -> int:
        return self.model.config.dim

    @property
    def config(self) -> NCDSConfig:
        return self.model.config

    @property
    def dtype(self) -> torch.dtype:
        return self._center.dtype

    @property
    def target(self) -> np.ndarray:
        """The equilibrium in the dataset's units (for ``anchor="learned"``, the initial x0)."""
        return self.dataset.target.copy()

    def to(self, dtype: torch.dtype) -> "Skill":
        """A copy of this skill computing in ``dtype`` (e.g. float64 for audits)."""
        model = build_field(dataclasses.replace(self.config))
        model.load_state_dict(self.model.state_dict())
        return Skill(model.to(dtype), self.scaling, self.dataset, self.metadata, self.train_config)

    # The field in the dataset's units: ẋ = s · f((x − c) / s).
    def field(self, x: torch.Tensor) -> torch.Tensor:
        """f(x) for a torch batch (B, D) in the dataset's units; differentiable."""
        return self._scale * self.model((x - self._center) / self._scale)

    def _batch(self, x, name="state") -> tuple[torch.Tensor, bool]:
        arr, single = as_states(x, self.dim, name)
        return torch.from_numpy(arr).to(self.dtype), single

    def velocity(self, x, condition=None) -> np.ndarray:
        """ẋ = f(x) for one state (D,) or a batch (B, D); returns the same leading shape."""
        no_condition(condition)
        xt, single = self._batch(x)
        with torch.no_grad():
            v = self.field(xt).numpy().astype(np.float64)
        return v[0] if single else v

    def jacobian(self, x) -> np.ndarray:
        """∂f/∂x of the realized field by autograd: (D, D) or (B, D, D)."""
        xt, single = self._batch(x)
        J = jacobian_of(self.field, xt).detach().numpy().astype(np.float64)
        return J[0] if single else J

    def rollout(self, x0, steps: int, dt=None, method: str = "rk4", condition=None) -> np.ndarray:
        """Integral curves from x0 (D,) or (B, D): (steps + 1, D) or (B, steps + 1, D).

        ``dt`` defaults to the demonstrations' mean sampling interval; a (B,) array gives
        each start its own step (fixed-step methods). ``method`` is ``rk4``/``midpoint``/
        ``euler`` or any torchdiffeq method (``dopri5``, …).
        """
        no_condition(condition)
        xt, single = self._batch(x0, "x0")
        steps = positive_int(steps, "steps")
        dt = rollout_step(dt, len(xt), method, self.dataset.dt, self.dtype)
        with torch.no_grad():
            path = rollout(self.field, xt, steps, dt, method).numpy().astype(np.float64)
        if not np.all(np.isfinite(path)):
            raise NCDSError(f"the rollout left the finite range (dt={dt} may be too large for {method})")
        return path[0] if single else path

    # Files.
    def to_dict(self) -> dict:
        return {"format": SKILL_FORMAT, "version": SKILL_VERSION, "ncds_drake_version": __version__,
                "model_config": self.config.to_dict(), "train_config": self.train_config,
                "state_dict": {k: v.detach().cpu().float() for k, v in self.model.state_dict().items()},
                "scaling": {"center": torch.as_tensor(self.scaling.center), "scale": float(self.scaling.scale)},
                "dataset": _tensors(self.dataset.to_arrays()), "metadata": self.metadata}

    def save(self, path) -> Path:
        """Write the skill atomically: a crash mid-write never leaves a broken file at ``path``."""
        return atomic_write(path, lambda f: torch.save(self.to_dict(), f), binary=True)

    @classmethod
    def load(cls, path):
        """Read a skill file (a plain or a latent skill); any problem is one
        :class:`SkillFileError` naming the file."""
        path = Path(path)
        d = read_skill_file(path)
        if d.get("kind") == "latent":
            from ncds_drake.latent_skill import LatentSkill
            return LatentSkill.from_dict(d, path)
        if d.get("kind") == "conditional":
            from ncds_drake.conditional_skill import ConditionalSkill
            return ConditionalSkill.from_dict(d, path)
        if d.get("kind") == "conditional-latent":
            from ncds_drake.conditional_latent import ConditionalLatentSkill
            return ConditionalLatentSkill.from_dict(d, path)
        return cls.from_dict(d, path)

    @classmethod
    def from_dict(cls, d: dict, path) -> "Skill":
        try:
            model = build_field(NCDSConfig(**d["model_config"]))
            model.load_state_dict(d["state_dict"])
            scaling = Scaling(d["scaling"]["center"].numpy().astype(np.float64), float(d["scaling"]["scale"]))
            dataset = Dataset.from_arrays(_arrays(d["dataset"]))
            return cls(model, scaling, dataset, d["metadata"], d.get("train_config"))
        except (KeyError, TypeError, ValueError, RuntimeError) as exc:
            raise SkillFileError(path, f"skill file is incomplete or inconsistent: {exc}") from None


def read_skill_file(path: Path) -> dict:
    """The checked dictionary of a skill file (``weights_only``: nothing is unpickled as code)."""
    if not path.is_file():
        raise SkillFileError(path, "no such skill file")
    try:
        d = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # noqa: BLE001 - any unreadable file is the same user error
        raise SkillFileError(path, f"not a readable skill file (truncated, corrupt or foreign): "
                                   f"{type(exc).__name__}") from None
    if not isinstance(d, dict) or d.get("format") != SKILL_FORMAT:
        raise SkillFileError(path, "not an ncds-drake skill file")
    if int(d.get("version", -1)) > SKILL_VERSION:
        raise SkillFileError(path, f"skill file version {d['version']} is newer than this "
                                   f"ncds-drake reads ({SKILL_VERSION}); upgrade ncds-drake")
    return d
