"""Demonstration files: the ``.npz`` layout the project writes, and the readers of the three
layouts a user's recordings come in (docs/data.md).

* ``.npz``: one array per demonstration, ``demo_0``, ``demo_1``, … of shape (T_k, D), and
  optionally ``t_k`` (T_k,) sample times [s] or one scalar ``dt``, ``v_k`` (T_k, D)
  velocities, ``columns`` (D,) the state's column names, ``units`` and ``rotation_columns``
  (the start index of each rotation-vector triple). No object arrays, so it loads without
  pickles.
* a folder of ``.csv`` files (or one file), one demonstration each, sorted by name; the
  header names the columns, ``t`` the times, ``v_NAME`` the velocity of column NAME.
* robomimic ``.h5``: ``data/demo_k/obs/KEY`` (T_k, …) chosen by ``obs``; our additions are
  ``data/demo_k/t`` (times), a ``dt`` attribute on ``data/demo_k`` or ``data``,
  ``data/demo_k/v/KEY`` (velocities) and a ``units`` attribute on ``data``.

A reader returns :class:`RawDemonstrations`: each demo's times and a table of named columns,
checked (sizes, finite, increasing times); ``prepare.py`` turns it into a ``Dataset``.
"""

import csv
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ncds_drake.errors import NCDSError
from ncds_drake.files import write_npz

NPZ_KEYS = "demo_k, t_k, v_k, dt, columns, units, rotation_columns"


def write_demonstrations(path, positions, times, *, velocities=None, columns=None, units: str = "unitless",
                         rotation_columns=()) -> Path:
    """Write demonstrations (lists of (T_k, D) positions and (T_k,) times) as the ``.npz``
    layout above, atomically; returns the path."""
    if len(positions) == 0 or len(positions) != len(times):
        raise NCDSError(f"{path}: expected one times array per demonstration and at least one demonstration, "
                        f"got {len(positions)} demonstrations and {len(times)} times arrays")
    arrays = {}
    for k, (p, t) in enumerate(zip(positions, times)):
        arrays[f"demo_{k}"] = np.asarray(p, dtype=np.float64)
        arrays[f"t_{k}"] = np.asarray(t, dtype=np.float64).reshape(-1)
        if velocities is not None:
            arrays[f"v_{k}"] = np.asarray(velocities[k], dtype=np.float64)
    if columns is not None:
        arrays["columns"] = np.array([str(c) for c in columns])
    arrays["units"] = np.array(str(units))
    arrays["rotation_columns"] = np.asarray(rotation_columns, dtype=np.int64).reshape(-1)
    return write_npz(path, arrays)


@dataclass
class RawDemonstrations:
    """Demonstrations as read: ``values[k]`` (T_k, C) in the named ``columns`` (states, and
    ``v_NAME`` velocities), ``times[k]`` (T_k,) in s; checked on construction."""

    source: str                         # the file or folder errors name
    labels: list[str]                   # each demo's name in it: demo_0, walk_03.csv, data/demo_0
    times: list[np.ndarray]
    values: list[np.ndarray]
    columns: list[str]
    units: str | None = None
    rotation_columns: tuple[str, ...] = ()   # the first column of each rotation-vector triple
    timed_by_rate: bool = False              # the file had no times: they are k / rate
    lines: list[np.ndarray] | None = None    # CSV: the file line of each sample

    def where(self, k: int, i: int) -> str:
        """'SOURCE: LABEL row i' (or 'line n' of a CSV file): the place an error names."""
        row = f"line {int(self.lines[k][i])}" if self.lines is not None else f"row {i}"
        return f"{self.source}: {self.labels[k]} {row}"

    def __post_init__(self):
        if not self.values:
            raise NCDSError(f"{self.source}: no demonstrations")
        if len(set(self.columns)) != len(self.columns):
            twice = sorted({c for c in self.columns if self.columns.count(c) > 1})
            raise NCDSError(f"{self.source}: the column name(s) {', '.join(twice)} appear more than once")
        C = len(self.columns)
        for k, (t, x) in enumerate(zip(self.times, self.values)):
            if x.ndim != 2 or x.shape[1] != C:
                raise NCDSError(f"{self.source}: {self.labels[k]} has {x.shape[1] if x.ndim == 2 else x.shape} "
                                f"columns, {self.labels[0]} has {C}; every demonstration needs the same state size")
            if len(x) < 2:
                raise NCDSError(f"{self.source}: {self.labels[k]} has {len(x) or 'no'} sample(s); "
                                "a demonstration needs at least 2")
            if t.shape != (len(x),):
                raise NCDSError(f"{self.source}: {self.labels[k]} has {len(x)} samples but {t.shape} times")
            bad = ~np.isfinite(x)
            if bad.any():
                i, j = np.argwhere(bad)[0]
                raise NCDSError(f"{self.where(k, i)}, column {self.columns[j]}: {x[i, j]} (expected finite numbers)")
            if not np.all(np.isfinite(t)):
                i = int(np.argmax(~np.isfinite(t)))
                raise NCDSError(f"{self.where(k, i)}: time {t[i]} (expected finite numbers)")
            step = np.diff(t)
            if np.any(step <= 0):
                i = int(np.argmax(step <= 0)) + 1
                raise NCDSError(f"{self.where(k, i)}: time {t[i]:.9g} does not increase from {t[i - 1]:.9g} "
                                "(times must increase strictly)")


def read_demonstrations(path, *, obs=None, rate: float | None = None) -> RawDemonstrations:
    """Read ``path`` by its form: ``.npz``, ``.h5``/``.hdf5``, a ``.csv`` file or a folder of
    them. ``obs`` picks the ``.h5`` observation key(s); ``rate`` [Hz] gives the times of a
    file that has none."""
    path = Path(path)
    if not path.exists():
        raise NCDSError(f"{path}: no such file or folder")
    suffix = path.suffix.lower()
    if obs is not None and suffix not in (".h5", ".hdf5"):
        raise NCDSError(f"{path}: the observation key ({obs}) applies to robomimic .h5 files only")
    if path.is_dir() or suffix == ".csv":
        return read_csv_demos(path, rate)
    if suffix == ".npz":
        return read_npz_demos(path, rate)
    if suffix in (".h5", ".hdf5"):
        return read_h5_demos(path, obs, rate)
    raise NCDSError(f"{path}: unknown demonstration format {path.suffix!r}; expected .npz, .h5 (robomimic), "
                    "a .csv file or a folder of .csv files (see docs/data.md)")


def _clock(T: int, rate: float | None, missing: str) -> np.ndarray:
    """Times k / rate for a demo the file gives no times for, or the error that says so."""
    if rate is None:
        raise NCDSError(f"{missing}; give the sample rate (--rate HZ)")
    return np.arange(T) / float(rate)


def _demo_order(names, pattern: str) -> list[tuple[int, str]]:
    """The names matching ``pattern`` (one integer group), in numeric order (demo_10 after demo_9)."""
    found = [(int(m.group(1)), n) for n in names if (m := re.fullmatch(pattern, n))]
    return sorted(found)


# ---------------------------------------------------------------------------- .npz
def read_npz_demos(path, rate: float | None = None) -> RawDemonstrations:
    """The ``.npz`` layout of the module docstring."""
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as npz:
            arrays = {key: npz[key] for key in npz.files}
    except ValueError as exc:
        if "allow_pickle" in str(exc):
            raise NCDSError(f"{path}: contains object arrays (pickles), which are not read; "
                            f"expected numeric arrays {NPZ_KEYS}") from None
        raise NCDSError(f"{path}: not a readable npz file ({exc})") from None
    except Exception as exc:  # noqa: BLE001 - any unreadable file is the same user error
        raise NCDSError(f"{path}: not a readable npz file (truncated or corrupt: {type(exc).__name__})") from None
    demos = _demo_order(arrays, r"demo_(\d+)")
    if not demos:
        raise NCDSError(f"{path}: no demonstrations: expected arrays demo_0, demo_1, … of shape (T, D)")
    numbers = {k for k, _ in demos}
    for key in arrays:
        m = re.fullmatch(r"(demo|t|v)_(\d+)", key)
        if not (key in ("dt", "columns", "units", "rotation_columns") or (m and int(m.group(2)) in numbers)):
            raise NCDSError(f"{path}: unexpected array {key!r}; expected {NPZ_KEYS}")
    dt = arrays.get("dt")
    if dt is not None and not (dt.shape == () and (np.issubdtype(dt.dtype, np.integer) or np.issubdtype(dt.dtype, np.floating))
                               and np.isfinite(dt) and dt > 0):
        raise NCDSError(f"{path}: dt must be one positive number of seconds, got {_short(dt)}")
    states, times, labels = [], [], []
    with_velocities = [f"v_{k}" in arrays for k, _ in demos]
    if any(with_velocities) and not all(with_velocities):
        missing = [name for (k, name), w in zip(demos, with_velocities) if not w]
        raise NCDSError(f"{path}: velocities v_k are given for some demonstrations but not for "
                        f"{', '.join(missing)}; give them for every demonstration or for none")
    for k, name in demos:
        x = _numeric(path, name, arrays[name])
        if x.ndim != 2:
            raise NCDSError(f"{path}: {name} has shape {x.shape}, expected (T, D) (a 1-D state is (T, 1))")
        if f"v_{k}" in arrays:
            v = _numeric(path, f"v_{k}", arrays[f"v_{k}"])
            if v.shape != x.shape:
                raise NCDSError(f"{path}: v_{k} has shape {v.shape}, expected {name}'s {x.shape}")
            x = np.hstack([x, v])
        if f"t_{k}" in arrays:
            t = _numeric(path, f"t_{k}", arrays[f"t_{k}"])
            if t.ndim != 1:
                raise NCDSError(f"{path}: t_{k} has shape {t.shape}, expected ({len(x)},)")
        elif dt is not None:
            t = np.arange(len(x)) * float(dt)
        else:
            t = _clock(len(x), rate, f"{path}: {name} has no times (expected t_{k} or a scalar dt)")
        states.append(x)
        times.append(t)
        labels.append(name)
    D = states[0].shape[1] // (2 if with_velocities[0] else 1)
    names = _npz_columns(path, arrays.get("columns"), D)
    columns = names + ([f"v_{c}" for c in names] if with_velocities[0] else [])
    rotation = arrays.get("rotation_columns", np.zeros(0, dtype=np.int64)).reshape(-1)
    if not np.issubdtype(rotation.dtype, np.integer) or np.any((rotation < 0) | (rotation > D - 3)):
        raise NCDSError(f"{path}: rotation_columns must be start indices 0..{D - 3} of rotation-vector triples, "
                        f"got {rotation.tolist()}")
    units = arrays.get("units")
    if units is not None and not (units.shape == () and units.dtype.kind == "U"):
        raise NCDSError(f"{path}: units must be one string, got {_short(units)}")
    return RawDemonstrations(str(path), labels, times, states, columns,
                             units=None if units is None else str(units),
                             rotation_columns=tuple(names[i] for i in rotation.tolist()),
                             timed_by_rate=dt is None and not any(f"t_{k}" in arrays for k, _ in demos))


def _numeric(path, key: str, a) -> np.ndarray:
    """``a`` as float64, if it holds real numbers (a complex part would be dropped silently)."""
    if not hasattr(a, "dtype"):          # an .h5 group where a dataset belongs
        raise NCDSError(f"{path}: {key} is a group, expected a dataset of numbers")
    a = np.asarray(a[()])
    if not (np.issubdtype(a.dtype, np.integer) or np.issubdtype(a.dtype, np.floating) or a.dtype == bool):
        raise NCDSError(f"{path}: {key} has dtype {a.dtype}, expected real numbers")
    return a.astype(np.float64)


def _npz_columns(path, columns, D: int) -> list[str]:
    if columns is None:
        return [f"x{j}" for j in range(D)]
    names = [str(c) for c in np.asarray(columns).reshape(-1)]
    if len(names) != D:
        raise NCDSError(f"{path}: columns names {len(names)} columns ({', '.join(names)}), the demos have D={D}")
    return names


# ---------------------------------------------------------------------------- .csv
def read_csv_demos(path, rate: float | None = None) -> RawDemonstrations:
    """A folder of ``.csv`` files (one demo each, sorted by name) or a single ``.csv`` file."""
    path = Path(path)
    files = sorted(path.glob("*.csv")) if path.is_dir() else [path]
    if not files:
        raise NCDSError(f"{path}: no .csv files in the folder (expected one .csv file per demonstration)")
    tables = [_read_csv(f) for f in files]
    header = tables[0][0]
    times, values, lines = [], [], []
    for f, (names, rows, numbers) in zip(files, tables):
        if sorted(names) != sorted(header):
            raise NCDSError(f"{f}: columns {','.join(names)} differ from {files[0].name}'s {','.join(header)} "
                            "(every demonstration needs the same columns)")
        rows = rows[:, [names.index(c) for c in header]]      # the first file's column order
        if "t" in header:
            t = rows[:, header.index("t")]
        else:
            t = _clock(len(rows), rate, f"{f}: no column t (times) in the header {','.join(names)}")
        times.append(t)
        values.append(np.delete(rows, header.index("t"), axis=1) if "t" in header else rows)
        lines.append(numbers)
    return RawDemonstrations(str(path), [f.name for f in files], times, values, [c for c in header if c != "t"],
                             timed_by_rate="t" not in header, lines=lines)


def _read_csv(path: Path) -> tuple[list[str], np.ndarray, np.ndarray]:
    """(header, rows (T, C), the file line of each row); blank lines are skipped."""
    records = []
    try:
        with open(path, newline="") as f:
            reader = csv.reader(f)
            for row in reader:
                if row:
                    records.append((reader.line_num, row))
    except (OSError, UnicodeDecodeError, csv.Error) as exc:
        raise NCDSError(f"{path}: not a readable CSV file ({type(exc).__name__}: {exc})") from None
    if not records:
        raise NCDSError(f"{path}: empty file (expected a header naming the columns, then one sample per line)")
    header = [name.strip() for name in records[0][1]]
    if all(_is_number(name) for name in header):
        raise NCDSError(f"{path}: the first line must name the columns (e.g. t,x,y), got {','.join(header)}")
    if "" in header:
        raise NCDSError(f"{path}: column {header.index('') + 1} of the header has no name")
    rows = np.empty((len(records) - 1, len(header)))
    for i, (line, row) in enumerate(records[1:]):
        if len(row) != len(header):
            raise NCDSError(f"{path} line {line}: {len(row)} fields, the header names {len(header)} "
                            f"({','.join(header)})")
        for j, field in enumerate(row):
            try:
                rows[i, j] = float(field)
            except ValueError:
                raise NCDSError(f"{path} line {line}, column {header[j]}: {field.strip()!r} is not a number") from None
    return header, rows, np.array([line for line, _ in records[1:]], dtype=np.int64)


def _short(value) -> str:
    """A value for a one-line message: an array by its shape and dtype."""
    a = np.asarray(value)
    return repr(value) if a.size == 1 else f"an array of shape {a.shape} and dtype {a.dtype}"


def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


# ---------------------------------------------------------------------------- robomimic .h5
def read_h5_demos(path, obs=None, rate: float | None = None) -> RawDemonstrations:
    """robomimic's ``data/demo_k/obs/KEY`` (``obs``: one key or several, comma-separated,
    concatenated; the only key when there is one), with our additions (module docstring)."""
    try:
        import h5py
    except ImportError:
        raise NCDSError(f"{path}: reading .h5 demonstrations needs h5py (pip install 'ncds-drake[h5]')") from None
    path = Path(path)
    try:
        f = h5py.File(path, "r")
    except OSError as exc:
        raise NCDSError(f"{path}: not a readable HDF5 file ({exc})") from None
    with f:
        data = f.get("data")
        if not isinstance(data, h5py.Group):
            raise NCDSError(f"{path}: no group 'data'; expected the robomimic layout data/demo_k/obs/KEY")
        demos = [(k, name) for k, name in _demo_order(data.keys(), r"demo_(\d+)") if isinstance(data[name], h5py.Group)]
        if not demos:
            raise NCDSError(f"{path}: no groups data/demo_0, data/demo_1, … (the robomimic layout)")
        keys = _obs_keys(path, data[demos[0][1]], obs)
        times, values, labels, columns, by_rate = [], [], [], None, []
        for _, name in demos:
            label = f"data/{name}"
            cols, x = _h5_columns(path, data[name], label, keys)
            if columns is not None and cols != columns:
                raise NCDSError(f"{path}: {label} has columns {','.join(cols)}, data/{demos[0][1]} has "
                                f"{','.join(columns)} (every demonstration needs the same columns)")
            columns = cols
            t, from_rate = _h5_times(path, data, name, len(x), rate)
            by_rate.append(from_rate)
            times.append(t)
            values.append(x)
            labels.append(label)
        units = data.attrs.get("units")
        units = units.decode(errors="replace") if isinstance(units, bytes) else units
        if units is not None and not isinstance(units, str):
            raise NCDSError(f"{path}: the units attribute of data must be a string, got {_short(units)}")
    return RawDemonstrations(str(path), labels, times, values, columns,
                             units=None if units is None else str(units), timed_by_rate=all(by_rate))


def _h5_group(path, demo, name: str):
    """The group ``demo/name``, or None where there is none."""
    node = demo.get(name)
    if node is not None and not hasattr(node, "keys"):
        raise NCDSError(f"{path}: {demo.name.lstrip('/')}/{name} is a dataset, expected a group of datasets KEY")
    return node


def _obs_keys(path, demo, obs) -> list[str]:
    group, label = _h5_group(path, demo, "obs"), demo.name.lstrip("/")
    there = sorted(group.keys()) if group is not None else []
    if not there:
        raise NCDSError(f"{path}: {label} has no observations (expected {label}/obs/KEY)")
    if obs is None:
        if len(there) == 1:
            return there
        raise NCDSError(f"{path}: choose the observation key (--obs KEY, comma-separated for several); "
                        f"{label}/obs has: {', '.join(there)}")
    return [key.strip() for key in str(obs).split(",") if key.strip()]


def _h5_columns(path, demo, label: str, keys: list[str]) -> tuple[list[str], np.ndarray]:
    """The obs keys' columns (KEY, or KEY[j] for a vector key) and values, then their
    velocities v_… from our ``v/KEY`` datasets where the demo has them."""
    columns, parts = [], []
    for group, prefix in (("obs", ""), ("v", "v_")):
        node = _h5_group(path, demo, group)
        for key in keys:
            if group == "v" and (node is None or key not in node):
                continue
            if node is None:
                raise NCDSError(f"{path}: {label} has no observations (expected {label}/obs/KEY)")
            if key not in node:
                raise NCDSError(f"{path}: {label}/{group} has no key {key!r}; it has: {', '.join(sorted(node))}")
            a = _numeric(path, f"{label}/{group}/{key}", node[key])
            if a.ndim not in (1, 2):
                raise NCDSError(f"{path}: {label}/{group}/{key} has shape {a.shape}, "
                                "expected numbers of shape (T,) or (T, k)")
            if parts and len(a) != len(parts[0]):
                raise NCDSError(f"{path}: {label}/{group}/{key} has {len(a)} samples, "
                                f"{label}/obs/{keys[0]} has {len(parts[0])}")
            columns += [prefix + key] if a.ndim == 1 else [f"{prefix}{key}[{j}]" for j in range(a.shape[1])]
            parts.append((a[:, None] if a.ndim == 1 else a).astype(np.float64))
    return columns, np.hstack(parts)


def _h5_times(path, data, name: str, T: int, rate) -> tuple[np.ndarray, bool]:
    demo = data[name]
    if "t" in demo:
        t = _numeric(path, f"data/{name}/t", demo["t"])
        if t.ndim != 1:
            raise NCDSError(f"{path}: data/{name}/t has shape {t.shape}, expected ({T},)")
        return t, False
    dt = demo.attrs.get("dt", data.attrs.get("dt"))
    if dt is not None:
        real = np.ndim(dt) == 0 and (np.issubdtype(np.asarray(dt).dtype, np.integer)
                                     or np.issubdtype(np.asarray(dt).dtype, np.floating))
        if not (real and np.isfinite(float(dt)) and float(dt) > 0):
            raise NCDSError(f"{path}: the dt attribute must be one positive number of seconds, got {_short(dt)}")
        return np.arange(T) * float(dt), False
    return _clock(T, rate, f"{path}: data/{name} has no times (expected a dataset data/{name}/t or a dt "
                           f"attribute on data/{name} or data)"), True
