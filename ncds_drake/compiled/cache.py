"""The on-disk cache of compiled queries: one AOTInductor package per skill, machine and torch.

Compiling a query takes minutes (``export.compile``: torch.export, then Inductor's C++);
loading a compiled package takes a second. So each package is kept under a key made of
everything that decides what it computes and where it runs: a digest of the skill's
weights and configuration (the query's input, e.g. obstacle centres, is not part of it),
the query's kind, the ncds-drake and torch versions, and the CPU (its model name and the
instruction set Inductor compiled for). The folder is ``$NCDS_DRAKE_CACHE``, else
``$XDG_CACHE_HOME/ncds-drake``, else ``~/.cache/ncds-drake`` (never the repository).

An entry is two files, ``NAME.pt2`` (``NAME.so`` for a native field, ``native``) and
``NAME.json`` (the key in full and what the build measured), NAME a digest of the key.
Nothing in an entry is trusted blindly: a JSON that is missing, unreadable or holds another
key (a stale or foreign entry) is no entry, and a package that loads is still checked against the eager query by its user
(``compiled.compile_query``), which rebuilds it when it fails. A folder that cannot be
written costs the cache, not the query: one ``CacheWarning``, and the package lives in a
temporary folder for this process only.
"""

import hashlib
import json
import os
import platform
import shutil
import tempfile
import warnings
from pathlib import Path

import numpy as np
import torch

from ncds_drake.files import atomic_write
from ncds_drake.version import __version__

ENV = "NCDS_DRAKE_CACHE"
FORMAT, VERSION = "ncds-drake-compiled", 1


class CacheWarning(UserWarning):
    """The compile cache could not be used (written, or read); the query works without it."""


def cache_folder() -> Path:
    """``$NCDS_DRAKE_CACHE``, else ``$XDG_CACHE_HOME/ncds-drake``, else ``~/.cache/ncds-drake``."""
    folder = os.environ.get(ENV, "").strip()
    if folder:
        return Path(folder).expanduser()
    return Path(os.environ.get("XDG_CACHE_HOME", "").strip() or "~/.cache").expanduser() / "ncds-drake"


def cpu() -> dict:
    """The CPU a package is compiled for: model name, Inductor's instruction set, architecture."""
    name = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as f:
            name = next(line.split(":", 1)[1].strip() for line in f if line.startswith("model name"))
    except (OSError, StopIteration):
        pass
    return {"cpu": name, "isa": torch.backends.cpu.get_cpu_capability(), "machine": platform.machine()}


def digest(value) -> str:
    """A SHA-256 of a skill's payload: nested dicts (sorted keys), lists, tensors and arrays
    (dtype, shape, bytes) and plain values (their JSON)."""
    h = hashlib.sha256()

    def feed(v):
        if isinstance(v, torch.Tensor):
            v = v.detach().cpu().contiguous()
            h.update(f"tensor {v.dtype} {tuple(v.shape)}".encode())
            h.update(v.view(torch.uint8).numpy().tobytes() if v.numel() else b"")
        elif isinstance(v, np.ndarray):
            h.update(f"array {v.dtype} {v.shape}".encode())
            h.update(np.ascontiguousarray(v).tobytes())
        elif isinstance(v, dict):
            h.update(b"{")
            for k in sorted(v, key=str):
                h.update(json.dumps(str(k)).encode())
                feed(v[k])
            h.update(b"}")
        elif isinstance(v, (list, tuple)):
            h.update(b"[")
            for item in v:
                feed(item)
            h.update(b"]")
        else:
            h.update(json.dumps(v, default=repr).encode())
    feed(value)
    return h.hexdigest()


def entry_key(kind: str, content) -> dict:
    """The full key of a compiled query of ``kind`` whose weights and configuration are ``content``."""
    return {"format": FORMAT, "version": VERSION, "kind": kind, "ncds_drake": __version__,
            "torch": torch.__version__, **cpu(), "content": digest(content)}


def entry_name(key: dict) -> str:
    return hashlib.sha256(json.dumps(key, sort_keys=True).encode()).hexdigest()[:32]


class Cache:
    """The compiled packages in one folder (module docstring)."""

    def __init__(self, folder=None):
        self.folder = Path(cache_folder() if folder is None else folder)
        self.scratch = None        # a temporary folder, once the cache folder failed to take a package

    def paths(self, key: dict, suffix: str = ".pt2") -> tuple[Path, Path]:
        name = entry_name(key)
        return self.folder / f"{name}{suffix}", self.folder / f"{name}.json"

    def lookup(self, key: dict, suffix: str = ".pt2") -> tuple[Path, dict] | None:
        """(package, its record) when the folder holds an entry for exactly ``key``, else None."""
        package, record = self.paths(key, suffix)
        try:
            info = json.loads(record.read_text())
        except (OSError, ValueError):
            return None
        if not isinstance(info, dict) or info.get("key") != key or not package.is_file():
            return None
        return package, info

    def store(self, key: dict, package: Path, info: dict, suffix: str = ".pt2") -> Path:
        """Keep ``package`` under ``key`` (atomically, the record last) and return where it is
        now; if the folder cannot be written, one CacheWarning and a temporary copy."""
        target, record = self.paths(key, suffix)
        try:
            atomic_write(target, lambda f: f.write(package.read_bytes()), binary=True)
            atomic_write(record, lambda f: json.dump({"key": key, **info}, f, indent=1))
            return target
        except OSError as exc:
            warnings.warn(f"cannot write the compile cache at {self.folder} ({exc.strerror or exc}); the compiled "
                          f"query is kept for this run only (set {ENV} to a writable folder)", CacheWarning,
                          stacklevel=3)
            if self.scratch is None:
                self.scratch = tempfile.TemporaryDirectory(prefix="ncds-compiled-")
            kept = Path(self.scratch.name) / target.name
            shutil.copyfile(package, kept)
            return kept

    def discard(self, key: dict, suffix: str = ".pt2") -> None:
        """Remove the entry for ``key`` (one that failed to load or to match the eager query)."""
        for path in self.paths(key, suffix):
            try:
                path.unlink()
            except OSError:
                pass
