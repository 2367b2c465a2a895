"""Boundary checks: turn user arrays into well-formed states or fail with a clear error."""

import numpy as np

from ncds_drake.errors import NCDSError


def as_states(x, dim: int, name: str = "state") -> tuple[np.ndarray, bool]:
    """Return ``x`` as a float64 array of shape (B, dim) and whether it was a single state.

    Accepts shape (dim,) or (B, dim). Raises :class:`NCDSError` naming the expected shape
    for anything else, and for NaN or inf entries.
    """
    try:
        arr = np.asarray(x, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise NCDSError(f"{name} must be numeric with shape ({dim},) or (B, {dim}); {exc}") from None
    single = arr.ndim == 1
    if single:
        arr = arr[None, :]
    if arr.ndim != 2 or arr.shape[1] != dim:
        raise NCDSError(
            f"{name} has shape {np.shape(x)}, but this skill expects states of dimension "
            f"D={dim}: shape ({dim},) or (B, {dim})")
    if arr.shape[0] == 0:
        raise NCDSError(f"{name} is empty; expected at least one state of dimension {dim}")
    if not np.all(np.isfinite(arr)):
        bad = np.argwhere(~np.isfinite(arr))[0]
        raise NCDSError(f"{name} contains NaN or inf (first at index {tuple(int(i) for i in bad)})")
    return arr, single


def positive(value: float, name: str) -> float:
    """Check that a scalar option is a finite positive number."""
    v = float(value)
    if not np.isfinite(v) or v <= 0:
        raise NCDSError(f"{name} must be a positive finite number, got {value!r}")
    return v


def positive_int(value: int, name: str) -> int:
    """Check that a count option is a positive integer."""
    if int(value) != value or int(value) < 1:
        raise NCDSError(f"{name} must be a positive integer, got {value!r}")
    return int(value)
