"""Output files: checked before the work that makes them starts, and written atomically,
so a crash, an error or an interrupt mid-write never leaves a partial file behind and never
replaces a good file with a broken one."""

import os
import tempfile
from pathlib import Path
from typing import IO, Callable

from ncds_drake.errors import NCDSError

NAME_MAX = 255     # bytes in one file name (Linux, macOS)
TMP_NAME = 200     # characters of the file's name kept in its temporary's


def temporary_beside(path: Path) -> tuple[int, str]:
    """A new temporary file (descriptor, name) in ``path``'s folder: ``NAME.XXXXXXXX.tmp``."""
    return tempfile.mkstemp(prefix=path.name[:TMP_NAME] + ".", suffix=".tmp", dir=path.parent)


def check_output_file(path, example: str, suffix: str | None = None, what: str = "the output") -> Path:
    """The file a command will write, checked before its work starts (so that a long run
    never ends in a path it cannot write): not a folder nor a device, ending in ``suffix``
    when one is required, in a folder where this process can create files (folders that
    do not exist yet are made when the file is written). ``example`` names a file for the
    message about a folder; ``what`` the content, for the message about the suffix."""
    path = _nameable(path)
    kind = _kind(path)
    if kind == "folder":
        raise NCDSError(f"{path}: is a folder; give the file to write, e.g. {path / example}")
    if kind == "other":
        raise NCDSError(f"{path}: is not a regular file (a device, a pipe or a broken link); give the file to write")
    if suffix is not None and path.suffix != suffix:
        raise NCDSError(f"{path}: {what} is written as a {suffix} file; give a path ending in {suffix}")
    if path.name in ("", ".", ".."):
        raise NCDSError(f"{path}: names a folder; give the file to write, e.g. {path / example}")
    _check_creatable(path, path.absolute().parent, lambda folder: temporary_beside(folder / path.name))
    return path


def check_output_folder(path) -> Path:
    """The folder a command will write its files into, checked before its work starts: a
    folder (made if it does not exist yet) where this process can create files."""
    path = _nameable(path)
    if _kind(path) not in ("folder", None):
        raise NCDSError(f"{path}: is a file, not a folder; give the folder to write into")
    _check_creatable(path, path.absolute(), lambda folder: temporary_beside(folder / "probe"))
    return path


def _nameable(path) -> Path:
    """``path`` as a Path, if the system can name it: no NUL byte, each part at most
    NAME_MAX (255) bytes."""
    path = Path(path)
    if "\0" in str(path):
        raise NCDSError(f"{str(path)!r}: a path cannot contain a NUL byte")
    long = [part for part in path.parts if len(os.fsencode(part)) > NAME_MAX]
    if long:
        raise NCDSError(f"{str(path)[:80]}...: cannot be written: a name in it has {len(os.fsencode(long[0]))} "
                        f"bytes, more than the {NAME_MAX} a file system allows")
    return path


def _kind(path: Path) -> str | None:
    """'folder', 'file', 'other' or None (nothing there) for ``path``."""
    try:
        if not os.path.lexists(path):
            return None
        return "folder" if path.is_dir() else "file" if path.is_file() else "other"
    except OSError as exc:       # e.g. a folder above it that this user may not look into
        raise NCDSError(f"{path}: cannot be written ({exc.strerror})") from None


def _check_creatable(path: Path, folder: Path, probe: Callable[[Path], tuple[int, str]]) -> None:
    """Whether a file can be created in ``folder``, or (when it does not exist) in the
    nearest folder above it, where its missing folders would be made: by making one,
    the one test that holds for every user and file system."""
    existing = next((p for p in (folder, *folder.parents) if _kind(p) is not None), Path("/"))
    if _kind(existing) != "folder":
        raise NCDSError(f"{path}: cannot be written: {existing} is a file, not a folder")
    try:
        fd, name = probe(existing)
    except OSError as exc:
        raise NCDSError(f"{path}: cannot be written: no file can be created in {existing} ({exc.strerror})") from None
    os.close(fd)
    os.unlink(name)


def atomic_write(path, write: Callable[[IO], None], binary: bool = False) -> Path:
    """Call ``write(f)`` on a temporary file beside ``path``, then rename it into place."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = temporary_beside(path)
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
