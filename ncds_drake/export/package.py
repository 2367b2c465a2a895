"""The exported field file: an AOTInductor package (``.pt2``, a zip archive) whose metadata
names what it is.

The package holds one compiled function, x (1, D) float64 → ẋ (1, D) float64 in the
skill's units, and string metadata that both loaders read (``AOTIModelPackageLoader::
get_metadata`` in C++, :func:`load_exported` here): ``format`` and ``format_version``,
``kind``, ``model``, ``dim``, ``units``, ``target`` (JSON), ``dtype``, ``ncds_drake_version``,
``torch_version``, ``dataset``, ``start`` (JSON: the first demonstration's first state) and
``dt`` (the demonstrations' sampling interval, s), and the parity the export measured (``parity``,
``parity_states``). A file is written only after the compiled function agreed with the
skill on the parity states (``parity.py``), atomically.
"""

import json
import tempfile
import time
import zipfile
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from ncds_drake.errors import NCDSError
from ncds_drake.export.compile import compile_package
from ncds_drake.export.graph import field_module
from ncds_drake.export.parity import ENLARGE, STATES, TOLERANCE, parity_states, reference_velocity, relative_error
from ncds_drake.files import atomic_write
from ncds_drake.skills.base import SkillBase, finite
from ncds_drake.validate import as_states, positive
from ncds_drake.version import __version__

FORMAT = "ncds-drake-field"
VERSION = 1
METADATA = "data/aotinductor/model/"   # where an AOTI package keeps its *_metadata.json


class ExportFileError(NCDSError):
    """An exported field file that is missing, truncated, corrupt, foreign or of another format version."""

    def __init__(self, path, reason: str):
        super().__init__(f"{path}: {reason}")
        self.path = path


def model_name(skill: SkillBase) -> str:
    """The field model, e.g. ``metric (coupling chart)``; a latent skill's latent field."""
    config = (skill.latent if skill.kind == "latent" else skill).config
    return f"metric ({config.chart} chart)" if config.model == "metric" else config.model


def describe(skill: SkillBase) -> dict[str, str]:
    """The metadata of an export of ``skill`` (strings, as AOTInductor stores them)."""
    return {"format": FORMAT, "format_version": str(VERSION), "kind": skill.kind, "model": model_name(skill),
            "dim": str(skill.dim), "units": skill.units, "target": json.dumps(skill.target.tolist()),
            "dtype": "float64", "ncds_drake_version": __version__,
            "torch_version": torch.__version__.split("+")[0], "dataset": str(skill.dataset.name),
            "start": json.dumps(skill.dataset.positions[0][0].tolist()), "dt": repr(float(skill.dataset.dt))}


def read_metadata(path: Path) -> dict[str, str]:
    """The ncds-drake metadata of a package, checked: format and format version."""
    if not path.is_file():
        raise ExportFileError(path, "no such exported field file")
    try:
        with zipfile.ZipFile(path) as archive:
            if archive.testzip() is not None:
                raise zipfile.BadZipFile("a member fails its CRC check")
            files = [n for n in archive.namelist() if METADATA in n and n.endswith("wrapper_metadata.json")]
            metadata = json.loads(archive.read(files[0])) if files else {}
    except (zipfile.BadZipFile, OSError, EOFError, ValueError) as exc:
        raise ExportFileError(path, f"not a readable exported field (truncated, corrupt or not a .pt2 package: "
                                    f"{type(exc).__name__})") from None
    if not isinstance(metadata, dict) or metadata.get("format") != FORMAT:
        raise ExportFileError(path, f"not an ncds-drake exported field (no {FORMAT!r} metadata; make one with "
                                    "`ncds-drake export SKILL --out FILE`)")
    if metadata.get("format_version") != str(VERSION):
        raise ExportFileError(path, f"exported field format version {metadata.get('format_version')!r}, but this "
                                    f"ncds-drake ({__version__}) reads version {VERSION}: export the skill again "
                                    "with this version")
    return metadata


class ExportedField:
    """An exported field loaded in Python: ``velocity(x)`` as the skill's, from the compiled
    package. It runs without locking (``run_single_threaded``): use one per thread."""

    def __init__(self, path: Path, metadata: dict[str, str], loader):
        self.path, self.metadata, self.loader = path, metadata, loader
        self.dim = int(metadata["dim"])
        self.kind, self.units = metadata["kind"], metadata["units"]
        self.target = np.array(json.loads(metadata["target"]), dtype=np.float64)

    @classmethod
    def load(cls, path) -> "ExportedField":
        path = Path(path)
        metadata = read_metadata(path)
        import torch._inductor  # a slow import, only when loading

        try:   # one caller thread, so no locking; ``loader.run`` skips the per-call pytree work of ``__call__``
            loader = torch._inductor.aoti_load_package(str(path), run_single_threaded=True).loader
        except Exception as exc:  # noqa: BLE001 - whatever the runtime says, the file cannot be used here
            raise ExportFileError(path, f"the compiled field does not load here ({type(exc).__name__}: "
                                        f"{str(exc).splitlines()[0] if str(exc) else ''}); it was compiled by torch "
                                        f"{metadata.get('torch_version')}, this is torch {torch.__version__}") from None
        return cls(path, metadata, loader)

    def raw_velocity(self, x: np.ndarray) -> np.ndarray:
        """ẋ for a checked (B, D) float64 array, one state per call (the package takes (1, D));
        the output is not checked (the parity check sees NaN as NaN)."""
        x = torch.from_numpy(np.ascontiguousarray(x, dtype=np.float64))
        if len(x) == 1:   # a controller's query: no copies
            return self.loader.run([x])[0].numpy()
        return torch.cat([self.loader.run([row])[0] for row in x.split(1)]).numpy()

    def velocity(self, x) -> np.ndarray:
        """ẋ for one state (D,) or a batch (B, D), float64; a non-finite velocity (a state
        outside the chart, e.g. a rotation vector beyond the first cover) is an NCDSError."""
        arr, single = as_states(x, self.dim, "state")
        v = finite(self.raw_velocity(arr), "the exported velocity")
        return v[0] if single else v


def load_exported(path) -> ExportedField:
    """Read an exported field (:func:`export_skill`); any problem is one :class:`ExportFileError`."""
    return ExportedField.load(path)


def with_metadata(source: Path, extra: dict[str, str]):
    """A writer of ``source`` with ``extra`` merged into its ncds-drake metadata (the parity,
    known only once the compiled package has been checked)."""
    def write(f):
        with zipfile.ZipFile(source) as src, zipfile.ZipFile(f, "w", zipfile.ZIP_STORED) as dst:
            for info in src.infolist():
                data = src.read(info)
                if METADATA in info.filename and info.filename.endswith("_metadata.json"):
                    data = json.dumps({**json.loads(data), **extra}).encode()
                dst.writestr(info, data)
    return write


def export_skill(skill: SkillBase, path, *, tolerance: float = TOLERANCE, seed: int = 0,
                 progress: bool = False) -> ExportedField:
    """Export ``skill``'s velocity field (a latent skill's decoded ẋ) to an AOTInductor package.

    Arguments:
        skill: A plain or latent skill (``graph.EXPORTABLE``); other kinds are refused.
        path: The ``.pt2`` file to write.
        tolerance: The largest relative error allowed against the skill in float64 on
            1000 random states of the demonstrations' box grown by 50% (``parity.py``).
        seed: The seed of those states.
        progress: Show a progress bar over the stages (compiling takes about a minute).

    Returns:
        The written file, loaded. If the compiled field misses the tolerance, nothing is
        written and the NCDSError says by how much.
    """
    tolerance = positive(tolerance, "tolerance")
    path = Path(path)
    module = field_module(skill)
    with tqdm(total=3, desc="export", disable=not progress) as bar:
        states = parity_states(skill, seed=seed)
        reference = reference_velocity(skill, states)
        with tempfile.TemporaryDirectory(prefix="ncds-export-") as tmp:
            package = Path(tmp) / "field.pt2"
            bar.set_postfix_str("compiling (AOTInductor)")
            started = time.perf_counter()
            try:
                compile_package(module, skill.dim, package, describe(skill))
            except Exception as exc:  # noqa: BLE001 - a failed trace or compile is one line, whatever failed
                first = (str(exc).strip().splitlines() or [""])[0][:300]
                raise NCDSError(f"compiling the {skill.kind} skill's field with AOTInductor failed ({type(exc).__name__}: "
                                f"{first}); it needs a C++ compiler (g++); nothing was written to {path}") from None
            bar.update()
            bar.set_postfix_str("parity")
            error = relative_error(ExportedField.load(package).raw_velocity(states), reference)
            bar.update()
            if not error <= tolerance:
                raise NCDSError(f"the exported field differs from the skill by {error:.3g} (relative, the largest over "
                                f"{STATES} states of the demonstrations' box grown by {ENLARGE:.0%}; tolerance "
                                f"{tolerance:g}); nothing was written to {path}")
            extra = {"parity": f"{error:.3e}", "parity_states": str(STATES),
                     "compile_seconds": f"{time.perf_counter() - started:.1f}"}
            atomic_write(path, with_metadata(package, extra), binary=True)
            bar.update()
    return load_exported(path)
