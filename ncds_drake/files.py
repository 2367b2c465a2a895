"""Atomic file writes: a crash or an error mid-write never leaves a partial file behind,
and never replaces a good file with a broken one."""

import os
import tempfile
from pathlib import Path
from typing import IO, Callable


def atomic_write(path, write: Callable[[IO], None], binary: bool = False) -> Path:
    """Call ``write(f)`` on a temporary file beside ``path``, then rename it into place."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=path.name + ".", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb" if binary else "w") as f:
            write(f)
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)  # mkstemp makes 0600; give the file the usual mode
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    return path


def write_npz(path, arrays: dict) -> Path:
    """``np.savez_compressed`` of ``arrays`` at ``path``, atomically."""
    import io

    import numpy as np

    def write(f):
        buffer = io.BytesIO()
        np.savez_compressed(buffer, **arrays)
        f.write(buffer.getvalue())
    return atomic_write(path, write, binary=True)


def read_npz(path, fmt: str, version: int, what: str, error: Callable[[Path, str], Exception],
             file_noun: str = "dataset") -> dict:
    """The arrays of an npz dataset file (no pickles), its ``format`` and ``version`` checked;
    every problem is ``error(path, reason)`` (``what`` names the content, ``file_noun`` the file)."""
    import numpy as np
    path = Path(path)
    if not path.is_file():
        raise error(path, f"no such {file_noun} file")
    try:
        with np.load(path, allow_pickle=False) as npz:
            d = {key: npz[key] for key in npz.files}
    except Exception as exc:  # noqa: BLE001 - any unreadable file is the same user error
        raise error(path, f"not a readable npz file (truncated or corrupt: {type(exc).__name__})") from None
    if str(d.get("format", "")) != fmt:
        raise error(path, f"not a {what} (format {fmt!r} expected)")
    if int(d.get("version", -1)) != version:
        raise error(path, f"{what} version {d.get('version')} is not the supported version {version}")
    return d
