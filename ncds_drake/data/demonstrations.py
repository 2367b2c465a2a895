"""A user's own demonstrations as a ``Dataset``: from files (``load_demonstrations``, the
``file:PATH`` spec) and from Drake logs (``dataset_from_logs``), through one preparation
(``prepare.py``; schema and options in docs/data.md).

The core never imports pydrake: a log is anything with ``sample_times()`` (T,) and
``data()`` (D, T), as Drake's ``VectorLog``.
"""

import numpy as np

from ncds_drake.data.dataset import Dataset
from ncds_drake.data.demo_files import RawDemonstrations, read_demonstrations
from ncds_drake.data.prepare import prepare
from ncds_drake.errors import NCDSError


def load_demonstrations(path, *, columns=None, obs=None, quaternion_columns=None, quaternion_order=None,
                        rotation_columns=None, rate=None, smooth=None, drop_first: int = 0,
                        still_speed: float = 0.01, end_speed: float = 0.01, align_tolerance: float = 0.05,
                        units=None, log=print) -> Dataset:
    """The demonstrations in ``path`` (``.npz``, ``.h5`` robomimic, a ``.csv`` file or a
    folder of them), prepared for training; each step prints one ``data: ...`` line to ``log``.

    ``columns``: the state columns (default all); ``obs``: the ``.h5`` observation key(s);
    ``quaternion_columns`` with ``quaternion_order`` ('wxyz' or 'xyzw', required) and
    ``rotation_columns``: orientations; ``rate`` [Hz]: resample (or the times of a file
    without any); ``smooth``: Savitzky–Golay window for finite-difference velocities;
    ``drop_first``, ``still_speed``, ``end_speed``, ``align_tolerance``: see
    ``dataset.preprocess``; ``units`` overrides the file's.
    """
    raw = read_demonstrations(path, obs=obs, rate=rate)
    return prepare(raw, columns=columns, quaternion_columns=quaternion_columns, quaternion_order=quaternion_order,
                   rotation_columns=rotation_columns, rate=rate, smooth=smooth, drop_first=drop_first,
                   still_speed=still_speed, end_speed=end_speed, align_tolerance=align_tolerance, units=units,
                   log=log)


def dataset_from_logs(logs, *, columns=None, select=None, name: str = "drake-logs", units: str = "unitless",
                      log=print, **options) -> Dataset:
    """A ``Dataset`` from Drake ``VectorLog``s (one demonstration each) or ``(t, x)`` pairs,
    x (T, D) or (T,), prepared as ``load_demonstrations`` prepares a file.

    ``columns`` names the logged vector's D entries (default x0, x1, …; a ``v_NAME`` entry
    is the velocity of entry NAME, e.g. a plant state [q; v] named q0…, v_q0…); ``select``
    picks the state columns among them (``load_demonstrations``' ``columns``); ``options``
    are the other keywords of ``load_demonstrations`` but ``obs``.
    """
    one_pair = isinstance(logs, tuple) and len(logs) == 2 and isinstance(logs[0], np.ndarray) and logs[0].ndim == 1
    if hasattr(logs, "sample_times") or one_pair:
        logs = [logs]
    times, values = [], []
    for k, entry in enumerate(logs):
        if hasattr(entry, "sample_times") and hasattr(entry, "data"):
            t, x = np.asarray(entry.sample_times(), dtype=np.float64), np.asarray(entry.data(), dtype=np.float64).T
        elif isinstance(entry, (tuple, list)) and len(entry) == 2:
            t, x = np.asarray(entry[0], dtype=np.float64), np.asarray(entry[1], dtype=np.float64)
            x = x[:, None] if x.ndim == 1 else x
        else:
            raise NCDSError(f"{name}: log {k} is a {type(entry).__name__}; expected a Drake VectorLog "
                            "(sample_times(), data()) or a (t, x) pair")
        if x.ndim != 2 or t.ndim != 1 or len(t) != len(x):
            raise NCDSError(f"{name}: log {k} has times {t.shape} and values {x.shape}; expected (T,) and (T, D)")
        times.append(t)
        values.append(x)
    if not values:
        raise NCDSError(f"{name}: no logs (expected one VectorLog or (t, x) pair per demonstration)")
    D = values[0].shape[1]
    if columns is None:
        names = [f"x{j}" for j in range(D)]
    else:
        names = [str(c).strip() for c in (columns.split(",") if isinstance(columns, str) else columns)]
    if len(names) != D:
        raise NCDSError(f"{name}: {len(names)} column names ({','.join(names)}) for logs of D={D} entries")
    raw = RawDemonstrations(name, [f"log {k}" for k in range(len(values))], times, values, names, units=units)
    return prepare(raw, columns=select, name=name, log=log, **options)
