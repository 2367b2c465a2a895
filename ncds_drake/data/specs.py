"""Dataset specs, the ``--data`` strings of the command line.

- ``lasa:NAME`` (2-D) or ``lasa:A,B[,…]`` (stacked 2k-D);
- ``lasa4d`` / ``lasa8d`` / ``lasa44``: the stacks our experiments use (Angle+Sine;
  Angle+Sine+Line+Sharpc; the first 22 shapes by name, 44-D, standing in for the paper's
  44-D human-motion data, which is not available offline); each also takes ``:A,B,…``;
- ``pose[:P,O]``: the paper's synthetic R³×SO(3) set (position shape P, orientation
  shape O; default Angle,Sine), state [p; Log R] in R⁶;
- ``panda-v``: joint-space demonstrations of the Panda drawing a V (7-D, rad);
- ``reach``: the Panda's tool centre point reaching down to a grasp pose, in the pose
  state [p − c_W; Log(R R_homeᵀ)] of the ``full_pose`` scenario (6-D, m, rad);
- ``file:PATH``: your own demonstrations, an ``.npz``, a robomimic ``.h5``, a ``.csv`` file
  or a folder of them (``demonstrations.load_demonstrations``; docs/data.md).

The bundled sets drop the first 10 samples of each demonstration (the paper's LASA
preprocessing), files none, unless ``drop_first`` says otherwise.
"""

from ncds_drake.data.dataset import Dataset
from ncds_drake.data.lasa import check_name, lasa_names, load_lasa, load_lasa_stacked
from ncds_drake.errors import NCDSError

STACKS = {"lasa4d": ("Angle", "Sine"), "lasa8d": ("Angle", "Sine", "Line", "Sharpc")}
SHAPES_PER_STACK = {"lasa4d": 2, "lasa8d": 4, "lasa44": 22}
SPEC_HELP = ("'lasa:NAME', 'lasa:A,B,...', 'lasa4d[:A,B]', 'lasa8d[:A,B,C,D]', 'lasa44[:22 names]', "
             "'pose[:POSITION,ORIENTATION]', 'panda-v', 'reach' or 'file:PATH'")
BUNDLED_DROP_FIRST = 10


def _names(rest: str) -> list[str]:
    return [check_name(n.strip()) for n in rest.split(",") if n.strip()]


def load_dataset(spec: str, drop_first: int | None = None, log=print, **file_options) -> Dataset:
    """The dataset a spec names (see the module docstring); unknown specs list the valid forms.

    ``file_options`` (and ``log``, where its ``data: ...`` lines go) are for ``file:PATH``:
    the keywords of ``load_demonstrations``; with a bundled set they are an error.
    """
    kind, _, rest = spec.partition(":")
    if kind == "file":
        from ncds_drake.data.demonstrations import load_demonstrations
        if not rest:
            raise NCDSError("file:PATH needs the path of a .npz, .h5, .csv file or folder of .csv files")
        return load_demonstrations(rest, drop_first=0 if drop_first is None else drop_first, log=log, **file_options)
    if file_options:
        raise NCDSError(f"the file options {', '.join(sorted(file_options))} apply to file:PATH datasets, "
                        f"not to the bundled {spec!r}")
    drop_first = BUNDLED_DROP_FIRST if drop_first is None else drop_first
    if kind == "lasa" and rest:
        names = _names(rest)
        return load_lasa(names[0], drop_first) if len(names) == 1 else load_lasa_stacked(names, drop_first)
    if kind in SHAPES_PER_STACK:
        k = SHAPES_PER_STACK[kind]
        names = _names(rest) if rest else list(STACKS.get(kind) or lasa_names()[:k])
        if len(names) != k:
            raise NCDSError(f"{kind} stacks {k} LASA shapes; got {len(names)} ({','.join(names)})")
        ds = load_lasa_stacked(names, drop_first)
        ds.name = kind if not rest else f"{kind}:{rest}"
        return ds
    if kind == "pose":
        from ncds_drake.data.pose import load_pose
        names = _names(rest) if rest else ["Angle", "Sine"]
        if len(names) != 2:
            raise NCDSError(f"pose takes two LASA shapes, POSITION,ORIENTATION; got {rest!r}")
        return load_pose(names[0], names[1], drop_first=drop_first)
    if kind == "panda-v" and not rest:
        from ncds_drake.data.robot import load_panda_v
        return load_panda_v()
    if kind == "reach" and not rest:
        from ncds_drake.data.reach import load_reach
        return load_reach()
    raise NCDSError(f"unknown dataset {spec!r}; expected {SPEC_HELP} (see `ncds-drake datasets`)")
