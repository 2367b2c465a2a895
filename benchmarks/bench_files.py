"""Demonstrations from files train the same skill as the bundled set (issue 17's first target).

The 7 LASA Angle demos as recorded in the .mat (positions, velocities, times: the raw
loader of ``ncds_drake/data/lasa.py``) are written as ``.npz``, as a folder of CSV files
(floats as '%.17g') and as a robomimic ``.h5``, read back with the file options that
reproduce LASA's own preprocessing (``--drop-first 10 --end-speed 0``, the rest at their
defaults), and each trained with the default model and seed 0, as ``lasa:Angle`` is.
Per layout: the max |difference| from ``lasa:Angle`` of the prepared data (positions,
velocities, times, target), of the loss curve (every epoch) and of the field on a 15×15
grid over the demos' box grown by 10%. Target: identical (0). A last row writes positions
only (``.npz`` without ``v_k``: velocities by finite differences), not expected to match:
it shows what giving the recorded velocities is worth.

Run alone: python benchmarks/bench_files.py [--threads 1] [--quick]
(``--quick``: 5 epochs, written to /tmp/bench_files_quick/ only).
"""

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

import h5py
import numpy as np
import torch
from _common import machine, table, write_report

from ncds_drake.data import load_dataset, write_demonstrations
from ncds_drake.data.lasa import raw_demos
from ncds_drake.training.loop import TrainConfig
from ncds_drake.training.plain import train_skill

SHAPE = "Angle"
FILE_OPTIONS = dict(drop_first=10, end_speed=0.0)     # LASA's preprocessing: `--drop-first 10 --end-speed 0`
GRID = 15
QUICK_OUT = Path("/tmp/bench_files_quick")


def write_layouts(demos, folder: Path) -> dict:
    """The raw demos in each layout: label → (path, load_dataset keywords)."""
    positions, velocities, times = [d[0] for d in demos], [d[1] for d in demos], [d[2] for d in demos]
    npz = write_demonstrations(folder / "angle.npz", positions, times, velocities=velocities, columns=["x", "y"],
                               units="mm")
    csv = folder / "angle_csv"
    csv.mkdir()
    for k, (x, v, t) in enumerate(demos):
        rows = ["t,x,y,v_x,v_y"] + [",".join("%.17g" % c for c in row) for row in np.column_stack([t, x, v])]
        (csv / f"demo_{k}.csv").write_text("\n".join(rows) + "\n")
    h5 = folder / "angle.hdf5"
    with h5py.File(h5, "w") as f:
        data = f.create_group("data")
        data.attrs["units"] = "mm"
        for k, (x, v, t) in enumerate(demos):
            data.create_dataset(f"demo_{k}/obs/pos", data=x)
            data.create_dataset(f"demo_{k}/v/pos", data=v)
            data.create_dataset(f"demo_{k}/t", data=t)
    positions_only = write_demonstrations(folder / "angle_positions.npz", positions, times, columns=["x", "y"],
                                          units="mm")
    return {".npz": (npz, {}), "CSV folder": (csv, {"units": "mm"}), "robomimic .h5": (h5, {"obs": "pos"}),
            ".npz, positions only": (positions_only, {})}


def data_difference(ds, ref) -> float:
    if ds.n_demos != ref.n_demos or any(a.shape != b.shape for a, b in zip(ds.positions, ref.positions)):
        return float("inf")
    parts = [np.abs(a - b).max() for a, b in zip(ds.positions + ds.velocities + ds.times,
                                                 ref.positions + ref.velocities + ref.times)]
    return float(max(parts + [np.abs(ds.target - ref.target).max()]))


def field_grid(dataset) -> np.ndarray:
    lo, hi = dataset.bounds()
    pad = 0.1 * (hi - lo)
    axes = [np.linspace(l - p, h + p, GRID) for l, h, p in zip(lo, hi, pad)]
    return np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 2)


def train(dataset, epochs):
    start = time.perf_counter()
    skill = train_skill(dataset, train_config=TrainConfig(seed=0, progress=False, **({"epochs": epochs} if epochs
                                                                                       else {})))
    return skill, time.perf_counter() - start


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--threads", type=int, default=1, help="torch threads (default 1)")
    p.add_argument("--quick", action="store_true", help="5 epochs per training, a smoke run")
    a = p.parse_args()
    torch.set_num_threads(a.threads)
    epochs = 5 if a.quick else None

    ref = load_dataset(f"lasa:{SHAPE}")
    ref_skill, ref_seconds = train(ref, epochs)
    grid = field_grid(ref)
    ref_field, ref_loss = ref_skill.velocity(grid), np.array(ref_skill.metadata["loss_history"])
    print(f"lasa:{SHAPE}: {len(ref_loss)} epochs, {ref_seconds:.0f} s", flush=True)
    rows, raw = [], {"shape": SHAPE, "file_options": FILE_OPTIONS, "threads": a.threads, "quick": a.quick,
                     "reference": {"epochs": len(ref_loss), "final_loss": float(ref_loss[-1]),
                                   "seconds": ref_seconds}, "layouts": {}}
    with tempfile.TemporaryDirectory() as tmp:
        for label, (path, options) in write_layouts(raw_demos(SHAPE), Path(tmp)).items():
            ds = load_dataset(f"file:{path}", **FILE_OPTIONS, **options, log=lambda line: None)
            skill, seconds = train(ds, epochs)
            loss = np.array(skill.metadata["loss_history"])
            n = min(len(loss), len(ref_loss))
            r = {"data": data_difference(ds, ref), "epochs": len(loss),
                 "loss": float(np.abs(loss[:n] - ref_loss[:n]).max()),
                 "field": float(np.abs(skill.velocity(grid) - ref_field).max()),
                 "field_scale": float(np.abs(ref_field).max()), "seconds": seconds}
            raw["layouts"][label] = r
            same = r["data"] == r["loss"] == r["field"] == 0.0 and len(loss) == len(ref_loss)
            rows.append([label, f"{r['data']:.3g}", f"{r['loss']:.3g}", f"{r['field']:.3g}",
                         f"{len(loss)} / {len(ref_loss)}", "identical" if same else "differs"])
            print(f"  {label}: data {r['data']:.3g}, loss {r['loss']:.3g}, field {r['field']:.3g} mm/s, "
                  f"{seconds:.0f} s", flush=True)
    body = ("The 7 LASA Angle demos as recorded, written in each layout and read with "
            "`--drop-first 10 --end-speed 0` (LASA's own preprocessing; the other file options at their "
            "defaults), trained with the default model, seed 0, against `lasa:Angle`. "
            f"Max |difference| of the prepared data (mm, mm/s, s), the loss curve (every common epoch) and the "
            f"field (mm/s) on a {GRID}×{GRID} grid (the field there reaches {raw['layouts']['.npz']['field_scale']:.0f} "
            "mm/s). Target: identical.\n\n"
            + table(["layout", "data", "loss curve", "field", "epochs (file / lasa)", "verdict"], rows)
            + "\n\nThe last row is not expected to match: without the recorded velocities they are "
              "second-order finite differences of the positions.")
    if a.quick:
        body = "**Quick smoke run (5 epochs); not the benchmark.**\n\n" + body
        QUICK_OUT.mkdir(parents=True, exist_ok=True)
        command = "python " + " ".join([os.path.relpath(sys.argv[0])] + sys.argv[1:])
        text = (f"# Demonstrations from files\n\nMade by `{command}` on {time.strftime('%Y-%m-%d')}.\n"
                f"Machine: {machine()}.\n\n{body}\n")
        print(text)
        (QUICK_OUT / "files.md").write_text(text)
        (QUICK_OUT / "files.json").write_text(json.dumps(raw, indent=1))
        return
    write_report("files", "Demonstrations from files: the same skill as the bundled set", body, raw)


if __name__ == "__main__":
    main()
