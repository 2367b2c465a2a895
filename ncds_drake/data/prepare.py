"""From raw demonstrations (``demo_files.RawDemonstrations``) to a training ``Dataset``.

The steps, in order, each an option with a default and each one ``data: ...`` line in the
training log:

1. the state columns (``columns``; default every column but ``t`` and the ``v_NAME`` velocities);
2. orientations: quaternions (``quaternion_columns`` in the stated ``quaternion_order``)
   checked for unit norm, their double-cover sign made consistent along each demo, turned
   into the first-cover rotation vector r = Log(q), ‖r‖ ≤ π, that the latent pose skills
   use (``latent/lie.py``); rotation vectors given as such (``rotation_columns``) checked
   for ‖r‖ ≤ π. Both are marked in ``Dataset.orientation``;
3. resampling to a common ``rate`` by linear interpolation;
4. velocities as given, or by second-order finite differences (optionally of states
   smoothed by a Savitzky–Golay filter of window ``smooth``, order 3);
5. the paper's preprocessing, shared with LASA (``dataset.preprocess``): ``drop_first``,
   the still start (``still_speed``) and end (``end_speed``), and the end points aligned on
   their mean (within ``align_tolerance``), the velocity 0 there.
"""

import numpy as np
from scipy.signal import savgol_filter

from ncds_drake.data.dataset import Dataset, preprocess
from ncds_drake.data.demo_files import RawDemonstrations
from ncds_drake.errors import NCDSError
from ncds_drake.latent.lie import quat_log, so3_left_jacobian_inverse

QUATERNION_ORDERS = {"wxyz": [0, 1, 2, 3], "xyzw": [3, 0, 1, 2]}   # → (w, x, y, z)
QUATERNION_TOLERANCE = 1e-3   # |‖q‖ − 1| accepted, then normalised: recorders round to a few digits
SMOOTH_ORDER = 3
MAX_RESAMPLED = 10**6        # samples per resampled demo: hours at 100 Hz, and a few GB at most


def prepare(raw: RawDemonstrations, *, columns=None, quaternion_columns=None, quaternion_order=None,
            rotation_columns=None, rate=None, smooth=None, drop_first: int = 0, still_speed: float = 0.01,
            end_speed: float = 0.01, align_tolerance: float = 0.05, units=None, name=None, log=print) -> Dataset:
    """The ``Dataset`` of ``raw`` after the steps of the module docstring (names: a list or a
    comma-separated string; a vector's name ``KEY`` stands for its columns ``KEY[0]``, …)."""
    _check_options(rate, smooth, drop_first, still_speed, end_speed, align_tolerance, quaternion_columns,
                   quaternion_order)
    lengths = [len(t) for t in raw.times]
    log(f"data: {len(lengths)} demos from {raw.source}, {_span(lengths)} samples each, "
        f"columns {','.join(raw.columns)}")
    layout, names = _layout(raw, columns, quaternion_columns, rotation_columns)
    states = [c for c in raw.columns if not _is_velocity(c, raw.columns)]
    chosen = "" if columns is None else f", chosen from {','.join(states)}"
    log(f"data: state {','.join(names)} (D={len(names)}){chosen}")
    given = _given_velocities(raw, layout)
    if smooth is not None and given:
        raise NCDSError(f"{raw.source}: smoothing (window {smooth}) applies to velocities by finite differences; "
                        "this file gives velocities (v_NAME columns)")
    X, V, notes = [], [], {}
    for k in range(len(raw.values)):
        x, v = _convert(raw, k, layout, quaternion_order, given, notes)
        X.append(x)
        V.append(v)
    for kind, group in layout:
        if kind != "column":
            log(_orientation_line(kind, group, quaternion_order, notes[tuple(group)], names, layout))
    times = list(raw.times)
    if raw.timed_by_rate:
        log(f"data: times from the sample rate {rate:g} Hz (the file gives none)")
    elif rate is not None:
        times, X, V = _resample(raw, times, X, V, float(rate))
        log(f"data: resampled to {rate:g} Hz by linear interpolation (each demo's grid ends at its last sample): "
            f"{_span(len(t) for t in times)} samples per demo, were {_span(lengths)}")
    else:
        steps = np.concatenate([np.diff(t) for t in times])
        log(f"data: sampled every {_span_float(steps)} s, as recorded (--rate HZ resamples)")
    if given:
        log(f"data: velocities as given ({','.join('v_' + c for c in given)})"
            + (", quaternion rates turned into ṙ = J_l(r)⁻¹ ω" if any(k == "quaternion" for k, _ in layout) else ""))
    else:
        if smooth is not None:
            X = [_smooth(raw, k, t, x, int(smooth)) for k, (t, x) in enumerate(zip(times, X))]
        V = [np.gradient(x, t, axis=0, edge_order=2 if len(t) > 2 else 1) for t, x in zip(times, X)]
        log("data: velocities by second-order finite differences"
            + (f" of the states smoothed by Savitzky–Golay (window {smooth}, order {SMOOTH_ORDER})" if smooth else "")
            + " (none given)")
    orientation = tuple(i for i, (kind, _) in zip(_starts(layout), layout) if kind != "column")
    dataset = Dataset(name or f"file:{raw.source}", X, V, times, target=np.mean([x[-1] for x in X], axis=0),
                      units=units or raw.units or "unitless", orientation=orientation)
    dataset = preprocess(dataset, drop_first=drop_first, min_speed=still_speed, end_speed=end_speed,
                         align_tolerance=align_tolerance, labels=raw.labels, log=log)
    _check_first_cover(dataset, raw.labels, names)
    rot = f"; rotation vectors at {','.join(str(i) for i in dataset.orientation)}" if dataset.orientation else ""
    log(f"data: {dataset.n_demos} demos, {_span(len(p) for p in dataset.positions)} samples each, D={dataset.dim}, "
        f"columns {','.join(names)}{rot}, units {dataset.units}")
    return dataset


# ---------------------------------------------------------------------------- options
def _check_options(rate, smooth, drop_first, still_speed, end_speed, align_tolerance, quaternion_columns,
                   quaternion_order) -> None:
    if rate is not None and not (np.isfinite(rate) and rate > 0):
        raise NCDSError(f"rate must be a positive number of Hz, got {rate}")
    if smooth is not None and (int(smooth) != smooth or smooth < SMOOTH_ORDER + 2 or smooth % 2 == 0):
        raise NCDSError(f"smooth is the Savitzky–Golay window: an odd number of samples >= {SMOOTH_ORDER + 2} "
                        f"(order {SMOOTH_ORDER}), got {smooth}")
    if int(drop_first) != drop_first or drop_first < 0:
        raise NCDSError(f"drop_first must be a whole number of samples >= 0, got {drop_first}")
    for label, value in (("still_speed", still_speed), ("end_speed", end_speed)):
        if not 0 <= value < 1:
            raise NCDSError(f"{label} is a fraction of each demo's peak speed, in [0, 1); got {value}")
    if align_tolerance is not None and not (np.isfinite(align_tolerance) and align_tolerance >= 0):
        raise NCDSError(f"align_tolerance is a fraction (>= 0) of the demos' extent, got {align_tolerance}")
    if quaternion_columns is not None and quaternion_order not in QUATERNION_ORDERS:
        given = "none was given" if quaternion_order is None else f"got {quaternion_order!r}"
        raise NCDSError("quaternion columns need their order stated (quaternion order 'wxyz' as Drake and Eigen, "
                        f"or 'xyzw' as ROS, scipy and robosuite); {given}")
    if quaternion_columns is None and quaternion_order is not None:
        raise NCDSError(f"a quaternion order ({quaternion_order}) was given without quaternion columns")


def _names(value) -> list[str]:
    """A list of names, from a list or a comma-separated string."""
    items = value.split(",") if isinstance(value, str) else list(value)
    return [str(n).strip() for n in items if str(n).strip()]


def _is_velocity(column: str, columns: list[str]) -> bool:
    """``v_NAME`` is the velocity of column NAME when there is one."""
    return column.startswith("v_") and column[2:] in columns


def _expand(raw, value, states: list[str], what: str) -> list[str]:
    """Names → state columns; ``KEY`` stands for ``KEY[0]``, ``KEY[1]``, … where those exist."""
    out = []
    for n in _names(value):
        if n in states:
            out.append(n)
        elif f"{n}[0]" in states:
            j = 0
            while f"{n}[{j}]" in states:
                out.append(f"{n}[{j}]")
                j += 1
        else:
            raise NCDSError(f"{raw.source}: no column {n!r} (in the {what}); the state columns are: "
                            f"{', '.join(states)}")
    if len(set(out)) != len(out):
        raise NCDSError(f"{raw.source}: the {what} name a column twice: {','.join(out)}")
    return out


def _groups(raw, value, states, what: str, size: int) -> list[list[str]]:
    names = _expand(raw, value, states, what)
    if len(names) % size:
        raise NCDSError(f"{raw.source}: the {what} must name {size} columns per {what.split()[0]}, "
                        f"got {len(names)}: {','.join(names)}")
    return [names[i:i + size] for i in range(0, len(names), size)]


# ---------------------------------------------------------------------------- the state's layout
def _layout(raw, columns, quaternion_columns, rotation_columns):
    """The state as blocks [(kind, source columns)], kind 'column', 'quaternion' (4, in the
    stated order) or 'rotation' (3), in the chosen columns' order (a group at its first
    member; groups not among ``columns`` appended); and the state's column names."""
    states = [c for c in raw.columns if not _is_velocity(c, raw.columns)]
    chosen = states if columns is None else _expand(raw, columns, states, "columns")
    quaternions = _groups(raw, quaternion_columns, states, "quaternion columns", 4) if quaternion_columns else []
    if rotation_columns is not None:
        rotations = _groups(raw, rotation_columns, states, "rotation columns", 3)
    else:      # the file's own rotation vectors, where all three columns are chosen
        rotations = []
        for first in raw.rotation_columns:
            j = raw.columns.index(first)
            group = raw.columns[j:j + 3]
            inside = [c for c in group if c in chosen]
            if len(inside) == 3:
                rotations.append(group)
            elif inside:
                raise NCDSError(f"{raw.source}: the columns {','.join(inside)} of the rotation vector "
                                f"{','.join(group)} are chosen without the others")
    member = {}
    for kind, groups in (("quaternion", quaternions), ("rotation", rotations)):
        for group in groups:
            for c in group:
                if c in member:
                    raise NCDSError(f"{raw.source}: column {c} is in two orientation groups")
                member[c] = (kind, group)
    layout, placed = [], set()
    for c in chosen + [c for c in member if c not in chosen]:
        if c not in member:
            layout.append(("column", [c]))
        elif tuple(member[c][1]) not in placed:
            layout.append(member[c])
            placed.add(tuple(member[c][1]))
    if not layout:
        raise NCDSError(f"{raw.source}: no state columns chosen; the state columns are: {', '.join(states) or 'none'}")
    names = []
    n_quaternions = len(quaternions)
    for kind, group in layout:
        if kind == "quaternion":
            g = quaternions.index(group)
            names += [f"r{a}" + (str(g) if n_quaternions > 1 else "") for a in "xyz"]
        else:
            names += group
    if len(set(names)) != len(names):
        raise NCDSError(f"{raw.source}: the rotation vector of a quaternion is named rx,ry,rz (rx0, … for several), "
                        f"which clashes with a state column: {','.join(names)}")
    return layout, names


def _starts(layout) -> list[int]:
    """Each block's first index in the state (a quaternion becomes 3 columns)."""
    starts, i = [], 0
    for kind, group in layout:
        starts.append(i)
        i += 3 if kind == "quaternion" else len(group)
    return starts


def _given_velocities(raw, layout) -> list[str]:
    """The state's source columns whose velocities ``v_NAME`` the file gives: all or none."""
    sources = [c for _, group in layout for c in group]
    given = [c for c in sources if f"v_{c}" in raw.columns]
    if given and len(given) != len(sources):
        missing = [c for c in sources if c not in given]
        raise NCDSError(f"{raw.source}: velocities are given for {','.join(given)} but not for {','.join(missing)}; "
                        "give a v_NAME for every state column, or none (then they are finite differences)")
    return given


# ---------------------------------------------------------------------------- orientations
def _convert(raw, k: int, layout, order, given, notes) -> tuple[np.ndarray, np.ndarray | None]:
    """Demo k's state (T, D) and, when given, velocities; quaternions → rotation vectors."""
    table, cols = raw.values[k], raw.columns
    take = lambda names: table[:, [cols.index(c) for c in names]]  # noqa: E731
    xs, vs = [], []
    for kind, group in layout:
        x = take(group)
        v = take([f"v_{c}" for c in group]) if given else None
        if kind == "quaternion":
            x, v, note = _quaternions_to_rotation_vectors(raw, k, group, x[:, QUATERNION_ORDERS[order]],
                                                          None if v is None else v[:, QUATERNION_ORDERS[order]])
        elif kind == "rotation":
            norm = np.linalg.norm(x, axis=1)
            i = int(norm.argmax())
            if norm[i] > np.pi:
                raise NCDSError(f"{raw.where(k, i)}: the rotation vector {','.join(group)} has norm {norm[i]:.6g} "
                                "> π (expected the first cover, ‖r‖ ≤ π)")
            note = {"max_angle": float(norm[i])}
        if kind != "column":
            _merge(notes.setdefault(tuple(group), {}), note)
        xs.append(x)
        vs.append(v)
    return np.hstack(xs), (np.hstack(vs) if given else None)


def _quaternions_to_rotation_vectors(raw, k, group, q, q_dot):
    """(w, x, y, z) rows → r = Log(q) (T, 3), ‖r‖ ≤ π, and ṙ = J_l(r)⁻¹ ω where q̇ is given,
    ω = 2 vec(q̇ ⊗ q̄) the spatial angular velocity (q̇ = ½ ω ⊗ q, Hamilton, as Drake)."""
    norm = np.linalg.norm(q, axis=1)
    dev = np.abs(norm - 1.0)
    i = int(dev.argmax())
    if dev[i] > QUATERNION_TOLERANCE:
        raise NCDSError(f"{raw.where(k, i)}: the quaternion {','.join(group)} has norm {norm[i]:.6g}, expected a "
                        f"unit quaternion (|‖q‖ − 1| ≤ {QUATERNION_TOLERANCE:g})")
    q = q / norm[:, None]
    # q and −q are one rotation: flip rows so that neighbours agree (q_i · q_{i−1} ≥ 0).
    agree = np.einsum("ij,ij->i", q[1:], q[:-1]) >= 0
    sign = np.concatenate([[1.0], np.cumprod(np.where(agree, 1.0, -1.0))])
    q = q * sign[:, None]
    # With consistent signs, w changes sign only where the rotation passes through the angle π,
    # the first cover's boundary: there r = Log(q) jumps to the antipode −r.
    cross = np.flatnonzero(q[1:, 0] * q[:-1, 0] < 0)
    if cross.size:
        i = int(cross[0]) + 1
        raise NCDSError(f"{raw.where(k, i)}: the orientation {','.join(group)} passes through a rotation by π, "
                        "where the first-cover rotation vector jumps to its antipode; express the orientations "
                        "relative to a reference near them (e.g. the target's) so that every angle stays below π")
    r = quat_log(q)
    r_dot = None
    if q_dot is not None:
        q_dot = q_dot * (sign / norm)[:, None]
        w, u = q[:, :1], q[:, 1:]
        w_dot, u_dot = q_dot[:, :1], q_dot[:, 1:]
        omega = 2.0 * (w * u_dot - w_dot * u - np.cross(u_dot, u))    # 2 vec(q̇ ⊗ q̄)
        r_dot = np.einsum("nij,nj->ni", so3_left_jacobian_inverse(r), omega)
    note = {"max_deviation": float(dev.max()), "flips": int(np.count_nonzero(~agree)),
            "max_angle": float(np.linalg.norm(r, axis=1).max())}
    return r, r_dot, note


def _merge(total: dict, note: dict) -> None:
    for key, value in note.items():
        total[key] = total.get(key, 0) + value if key == "flips" else max(total.get(key, 0.0), value)


def _orientation_line(kind, group, order, note, names, layout) -> str:
    start = _starts(layout)[layout.index((kind, group))]
    if kind == "rotation":
        return (f"data: rotation vectors {','.join(group)} (columns {start}-{start + 2}): "
                f"‖r‖ ≤ {note['max_angle']:.4g} rad, inside the first cover (≤ π)")
    return (f"data: quaternion {','.join(group)} ({order}) → rotation vector {','.join(names[start:start + 3])} "
            f"= Log(q) on the first cover: unit norm within {note['max_deviation']:.2g} (normalised), "
            f"{note['flips']} sign flip(s) made consistent, ‖r‖ ≤ {note['max_angle']:.4g} rad")


def _check_first_cover(dataset, labels, names) -> None:
    """Smoothing or aligning the end points must not move a rotation vector past π."""
    for s in dataset.orientation:
        for k, p in enumerate(dataset.positions):
            norm = np.linalg.norm(p[:, s:s + 3], axis=1)
            if norm.max() > np.pi:
                raise NCDSError(f"{dataset.name}: {labels[k]}: after smoothing and aligning the end points, the "
                                f"rotation vector {','.join(names[s:s + 3])} has norm {norm.max():.6g} > π "
                                "(the first cover); its demonstrations come too close to a rotation by π")


# ---------------------------------------------------------------------------- time
def _resample(raw, times, X, V, rate: float):
    """Linear interpolation onto t_end − j / rate (j = n, …, 0): a common rate, and each
    demo's last sample, where it arrives, kept exactly."""
    new_t, new_x, new_v = [], [], []
    for k, (t, x) in enumerate(zip(times, X)):
        n = int(np.floor((t[-1] - t[0]) * rate + 1e-9))
        if n < 1:
            raise NCDSError(f"{raw.source}: {raw.labels[k]} lasts {t[-1] - t[0]:.4g} s, less than one sample "
                            f"interval at {rate:g} Hz")
        if n > MAX_RESAMPLED:
            raise NCDSError(f"{raw.source}: {raw.labels[k]} lasts {t[-1] - t[0]:.4g} s: {n:.3g} samples at {rate:g} Hz, "
                            f"more than the {MAX_RESAMPLED:.0e} a demonstration may have (is the rate in Hz?)")
        grid = t[-1] - np.arange(n, -1, -1) / rate
        interp = lambda a: np.column_stack([np.interp(grid, t, a[:, j]) for j in range(a.shape[1])])  # noqa: E731
        new_t.append(grid)
        new_x.append(interp(x))
        new_v.append(None if V[k] is None else interp(V[k]))
    return new_t, new_x, new_v


def _smooth(raw, k: int, t: np.ndarray, x: np.ndarray, window: int) -> np.ndarray:
    step = np.diff(t)
    if np.ptp(step) > 1e-6 * step.mean():
        raise NCDSError(f"{raw.source}: {raw.labels[k]}: smoothing needs uniformly sampled demos; its intervals "
                        f"vary from {step.min():.4g} to {step.max():.4g} s (resample first with --rate HZ)")
    if window > len(t):
        raise NCDSError(f"{raw.source}: {raw.labels[k]} has {len(t)} samples, fewer than the smoothing window "
                        f"{window}")
    return savgol_filter(x, window, SMOOTH_ORDER, axis=0)


def _span(counts) -> str:
    counts = [int(c) for c in counts]
    return f"{min(counts)}" if min(counts) == max(counts) else f"{min(counts)}-{max(counts)}"


def _span_float(values) -> str:
    lo, hi = float(np.min(values)), float(np.max(values))
    return f"{lo:.4g}" if f"{lo:.4g}" == f"{hi:.4g}" else f"{lo:.4g}-{hi:.4g}"
