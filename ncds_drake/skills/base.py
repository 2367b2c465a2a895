"""The Skill contract: what every learned skill offers, and the one skill-file format.

A skill is a velocity field ẋ = f(x; ϖ) in its demonstrations' units (LASA: mm and mm/s;
poses: m and rad). Every kind (plain, latent, conditional, conditional-latent, modulated)
is a :class:`SkillBase` and answers the same calls:

- ``velocity(x, *, condition=None)`` → ẋ, ``jacobian(x, *, condition=None)`` → ∂f/∂x of
  the field the code computes (autograd), for one state (D,) or a batch (B, D);
- ``rollout(x0, steps, *, dt=None, method="rk4", condition=None)`` → integral curves
  (steps + 1, D) or (B, steps + 1, D), keyword-only after ``steps`` like ``odeint``;
- ``bind(condition)`` → the skill at one condition, answering ``velocity(x)`` alone
  (the skill itself when it is unconditional); ``to(dtype)``; ``save(path)``;
- ``kind``, ``dim``, ``units``, ``target``, ``dtype``, ``dataset``, ``is_latent`` and
  ``is_conditional`` say what it is.

Files: one header (format, version, kind, package versions) and one loader,
:func:`load_skill` (``Skill.load`` is its friendly name), which reads the file with
``torch.load(weights_only=True)`` (nothing is unpickled as code) and dispatches on
``kind`` through the registry that subclasses join by declaring ``kind="..."``.
"""

import abc
from importlib import metadata
from pathlib import Path
from typing import Callable, ClassVar

import numpy as np
import torch

from ncds_drake.errors import NCDSError, SkillFileError
from ncds_drake.fields.integrate import FIXED_STEP, rollout
from ncds_drake.fields.jacobian import jacobian_of
from ncds_drake.files import atomic_write
from ncds_drake.validate import as_states, positive, positive_int
from ncds_drake.version import __version__

SKILL_FORMAT = "ncds-drake-skill"
SKILL_VERSION = 2   # 2: a latent skill may carry a target sheet (``latent.sheet``); version-1 files load unchanged
KINDS: dict[str, type] = {}          # file kind → class, filled by ``class X(SkillBase, kind=...)``

Field = Callable[[torch.Tensor], torch.Tensor]


def tensors_of(d: dict) -> dict:
    """numpy arrays → tensors, for a file ``torch.load(weights_only=True)`` can read."""
    return {k: torch.as_tensor(v) if isinstance(v, np.ndarray) else v for k, v in d.items()}


def arrays_of(d: dict) -> dict:
    """The inverse of :func:`tensors_of`."""
    return {k: v.numpy() if isinstance(v, torch.Tensor) else v for k, v in d.items()}


def finite(values: np.ndarray, what: str) -> np.ndarray:
    """``values`` unchanged if every entry is finite; else an NCDSError naming ``what``."""
    if not np.all(np.isfinite(values)):
        raise NCDSError(f"{what} is not finite (NaN or inf): is the state far outside the demonstrations, "
                        "or the rollout step too large?")
    return values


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


def package_versions() -> dict:
    """The versions a skill file was written with (recorded, not enforced)."""
    out = {"ncds_drake": __version__, "torch": torch.__version__.split("+")[0]}
    for name in ("zuko", "drake"):
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = None
    return out


class SkillBase(abc.ABC):
    """The contract every skill kind implements (module docstring).

    A subclass sets ``dataset`` and ``metadata`` and provides ``dim``, ``target``,
    ``dtype``, ``field_at`` (the torch field at a checked condition), ``to``, ``payload``
    and ``from_payload``; the queries, the file header and the loader are here, once.
    """

    kind: ClassVar[str] = ""
    is_latent: ClassVar[bool] = False
    is_conditional: ClassVar[bool] = False
    dataset: object     # the demonstrations it was learned from (a Dataset; all tasks' for a conditional skill)
    metadata: dict      # training facts: dataset name, seconds, epochs, losses, …

    def __init_subclass__(cls, kind: str | None = None, **kwargs):
        super().__init_subclass__(**kwargs)
        if kind is not None:
            cls.kind = kind
            KINDS[kind] = cls

    # What the skill is.
    @property
    @abc.abstractmethod
    def dim(self) -> int:
        """D, the dimension of the state x."""

    @property
    @abc.abstractmethod
    def target(self) -> np.ndarray:
        """The equilibrium x* (D,) in the dataset's units."""

    @property
    @abc.abstractmethod
    def dtype(self) -> torch.dtype:
        """The torch dtype the skill computes in."""

    @property
    def units(self) -> str:
        return self.dataset.units

    # The field, as torch functions on batches (B, D) in the dataset's units.
    @abc.abstractmethod
    def field_at(self, condition, batch: int) -> Field:
        """x ↦ f(x; ϖ) (B, D) → (B, D) at the raw ``condition`` (checked here; one
        condition or ``batch`` of them), differentiable in x."""

    def chart_rollout(self, x: torch.Tensor, steps: int, dt, method: str, condition) -> torch.Tensor:
        """Integral curves (B, steps + 1, D) of ``field_at(condition)`` from x (B, D);
        latent kinds integrate in their chart instead."""
        return rollout(self.field_at(condition, len(x)), x, steps, dt, method)

    def states(self, x, name: str = "state") -> tuple[torch.Tensor, bool]:
        """A checked (B, D) tensor in the skill's dtype, and whether x was one state."""
        arr, single = as_states(x, self.dim, name)
        return torch.from_numpy(arr).to(self.dtype), single

    def check_no_condition(self, condition) -> None:
        """An unconditional skill refuses a condition rather than ignoring it."""
        if condition is not None:
            raise NCDSError(f"this {self.kind} skill is not conditional: it takes no condition (train one with "
                            "`ncds-drake train-conditional` to condition on a task)")

    # The queries every kind answers.
    def velocity(self, x, *, condition=None) -> np.ndarray:
        r"""The velocity the skill commands, :math:`\dot x = f(x; \varpi)`.

        Arguments:
            x: One state, shape (D,), or a batch, shape (B, D), in the dataset's units.
            condition: The raw condition ϖ of a conditional skill (one, or one per state);
                ``None`` for an unconditional one.

        Returns:
            ẋ with the leading shape of ``x``, float64. A non-finite value is an NCDSError.
        """
        xt, single = self.states(x)
        with torch.no_grad():
            v = self.field_at(condition, len(xt))(xt)
        v = finite(v.numpy().astype(np.float64), "the velocity")
        return v[0] if single else v

    def jacobian(self, x, *, condition=None) -> np.ndarray:
        r"""The Jacobian :math:`\partial f / \partial x` of the field the code computes, by
        autograd (what ``ncds-drake certify`` audits; not the designed Ĵ).

        Arguments:
            x: One state (D,) or a batch (B, D).
            condition: As for :meth:`velocity`.

        Returns:
            (D, D) or (B, D, D), float64.
        """
        xt, single = self.states(x)
        J = jacobian_of(self.field_at(condition, len(xt)), xt).detach().numpy().astype(np.float64)
        return J[0] if single else J

    def rollout(self, x0, steps: int, *, dt=None, method: str = "rk4", condition=None) -> np.ndarray:
        r"""Integral curves of :math:`\dot x = f(x; \varpi)` from x0.

        Arguments:
            x0: One start (D,) or a batch (B, D).
            steps: The number of steps.
            dt: The step [s]; default ``default_dt(condition)``, the demonstrations' mean
                sampling interval; a (B,) array gives each start its own step (fixed-step
                methods).
            method: ``rk4``, ``midpoint``, ``euler`` or any torchdiffeq method (``dopri5``, …).
            condition: As for :meth:`velocity`.

        Returns:
            (steps + 1, D) or (B, steps + 1, D), float64, the start included.
        """
        xt, single = self.states(x0, "x0")
        steps = positive_int(steps, "steps")
        dt = rollout_step(dt, len(xt), method, self.default_dt(condition), self.dtype)
        with torch.no_grad():
            path = self.chart_rollout(xt, steps, dt, method, condition).numpy().astype(np.float64)
        if not np.all(np.isfinite(path)):
            raise NCDSError(f"the rollout left the finite range (dt={dt} may be too large for {method})")
        return path[0] if single else path

    def default_dt(self, condition) -> float:
        """A rollout's step when none is given: the demonstrations' mean sampling interval."""
        return self.dataset.dt

    def bind(self, condition) -> "SkillBase":
        """The skill at one condition; an unconditional skill is its own binding (``None``)."""
        self.check_no_condition(condition)
        return self

    @abc.abstractmethod
    def to(self, dtype: torch.dtype) -> "SkillBase":
        """A copy computing in ``dtype`` (e.g. float64 for audits)."""

    # Files: one header, one loader.
    @abc.abstractmethod
    def payload(self) -> dict:
        """Everything but the header, as tensors and plain Python values."""

    @classmethod
    @abc.abstractmethod
    def from_payload(cls, d: dict, path) -> "SkillBase":
        """The skill of a checked file dictionary (the inverse of :meth:`payload`)."""

    def to_dict(self) -> dict:
        return {"format": SKILL_FORMAT, "version": SKILL_VERSION, "kind": self.kind,
                "ncds_drake_version": __version__, "versions": package_versions(), **self.payload()}

    def save(self, path) -> Path:
        """Write the skill atomically: a crash mid-write never leaves a broken file at ``path``."""
        return atomic_write(path, lambda f: torch.save(self.to_dict(), f), binary=True)

    @classmethod
    def from_dict(cls, d: dict, path) -> "SkillBase":
        """The skill of a file dictionary of this kind; any inconsistency is a SkillFileError.

        The skill made is written back (``to_dict``) and every tensor of the file compared
        with its counterpart: a tensor of another dtype or shape than the skill's own, or a
        non-finite one, is refused here rather than converted or met at the first query."""
        try:
            skill = cls.from_payload(d, path)
            check_tensors(d, skill.to_dict(), path)
            check_dimensions(skill, path)
            return skill
        except SkillFileError:
            raise
        except (KeyError, TypeError, ValueError, RuntimeError, AttributeError, IndexError) as exc:
            raise SkillFileError(path, f"{cls.kind} skill file is incomplete or inconsistent: "
                                       f"{type(exc).__name__}: {one_line(exc)}") from None

    @classmethod
    def load(cls, path) -> "SkillBase":
        """Read a skill file of any kind (the friendly name of :func:`load_skill`)."""
        return load_skill(path)


def one_line(message) -> str:
    """A message on one line (torch's state-dict errors span several)."""
    return " ".join(str(message).split())


def check_tensors(found, written, path, where: str = "") -> None:
    """Every tensor in ``found`` (a skill file's dictionary) has the dtype and shape of the
    one at the same place in ``written`` (what the skill made of it writes) and is finite;
    places ``written`` does not have are left alone."""
    if isinstance(found, torch.Tensor):
        if not isinstance(written, torch.Tensor):
            raise SkillFileError(path, f"{where}: a tensor where the skill writes a {type(written).__name__}")
        if found.dtype != written.dtype or found.shape != written.shape:
            raise SkillFileError(path, f"{where}: a {found.dtype} tensor of shape {tuple(found.shape)}, expected "
                                       f"{written.dtype} of shape {tuple(written.shape)}")
        if (found.is_floating_point() or found.is_complex()) and not bool(torch.isfinite(found).all()):
            raise SkillFileError(path, f"{where}: a tensor with NaN or inf entries")
    elif isinstance(found, dict) and isinstance(written, dict):
        for key, value in found.items():
            if key in written:
                check_tensors(value, written[key], path, f"{where}/{key}" if where else str(key))
    elif isinstance(found, (list, tuple)) and isinstance(written, (list, tuple)):
        for k, (value, other) in enumerate(zip(found, written)):
            check_tensors(value, other, path, f"{where}[{k}]")


def check_dimensions(skill: SkillBase, path) -> None:
    """What a skill keeps besides its weights fits its state space (D): the demonstrations,
    the scaling (x − c)/s (c finite of shape (D,), s finite > 0) and a finite target; the
    same for the skill inside a latent one."""
    for data in getattr(skill, "tasks", None) or [skill.dataset]:
        dims = {p.shape[1] if p.ndim == 2 else -1 for p in data.positions}
        if dims != {skill.dim}:
            raise SkillFileError(path, f"its demonstrations have dimension(s) {sorted(dims)}, its field D={skill.dim}")
    scaling = getattr(skill, "scaling", None)
    if scaling is not None:
        center, scale = np.asarray(scaling.center), float(scaling.scale)
        if center.shape != (skill.dim,) or not np.all(np.isfinite(center)) or not (np.isfinite(scale) and scale > 0):
            raise SkillFileError(path, f"its scaling needs a finite centre of shape ({skill.dim},) and a finite scale "
                                       f"> 0, got shape {center.shape} and scale {scale}")
    if not np.all(np.isfinite(skill.target)):
        raise SkillFileError(path, f"its target {skill.target} is not finite")
    inner = getattr(skill, "latent", None)
    if isinstance(inner, SkillBase):
        check_dimensions(inner, path)


def read_skill_file(path) -> dict:
    """The checked dictionary of a skill file (``weights_only``: nothing is unpickled as code)."""
    path = Path(path)
    if not path.is_file():
        raise SkillFileError(path, "no such skill file")
    try:
        d = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # noqa: BLE001 - any unreadable file is the same user error
        raise SkillFileError(path, f"not a readable skill file (truncated, corrupt or foreign): "
                                   f"{type(exc).__name__}") from None
    if not isinstance(d, dict) or not isinstance(d.get("format"), str) or d["format"] != SKILL_FORMAT:
        raise SkillFileError(path, "not an ncds-drake skill file")
    version = d.get("version")
    if isinstance(version, bool) or not isinstance(version, int):
        raise SkillFileError(path, f"skill file version {version!r} is not a whole number (this ncds-drake reads "
                                   f"version {SKILL_VERSION})")
    if version > SKILL_VERSION:
        raise SkillFileError(path, f"skill file version {version} is newer than this "
                                   f"ncds-drake reads ({SKILL_VERSION}); upgrade ncds-drake")
    if version < 1:
        raise SkillFileError(path, f"skill file version {version} does not exist (versions start at 1; this "
                                   f"ncds-drake reads {SKILL_VERSION})")
    if not isinstance(d.get("kind", "plain"), str):
        raise SkillFileError(path, f"the skill kind {d['kind']!r} is not a name; this ncds-drake reads {sorted(KINDS)}")
    return d


def load_skill(path) -> SkillBase:
    """Reads a skill file of any kind.

    Arguments:
        path: A file written by ``SkillBase.save`` (``torch.load(weights_only=True)``: nothing
            in it is unpickled as code).

    Returns:
        The skill, of the kind its header names (``KINDS``). Any problem — missing,
        truncated, corrupt, foreign, newer, inconsistent — is one :class:`SkillFileError`
        naming the file.
    """
    d = read_skill_file(path)
    kind = d.get("kind", "plain")
    if kind not in KINDS:
        raise SkillFileError(path, f"unknown skill kind {kind!r}; this ncds-drake reads {sorted(KINDS)}")
    return KINDS[kind].from_dict(d, Path(path))
