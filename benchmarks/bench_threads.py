"""Training beside another CPU-bound process, against the issue's target:

- the default training of one LASA shape (Angle, the certified default model) beside one
  concurrent CPU-bound process takes at most 2× its time alone, on the threads
  ``ncds_drake.threads`` chooses; torch's default (one thread per core) measured beside it.

Each training runs here, its thread count set through NCDS_THREADS; "beside" means while a
second process (started by this script) spins a busy loop on one core.
Run: python benchmarks/bench_threads.py [--shape Angle] [--epochs 300]
"""

import argparse
import os
import subprocess
import sys
from contextlib import contextmanager

import torch
from _common import table, write_report

from ncds_drake.data import load_lasa
from ncds_drake.fields.config import default_config
from ncds_drake.threads import ENV, available_cores, choose_threads, overridden, parameters_of
from ncds_drake.training.loop import TrainConfig
from ncds_drake.training.plain import train_skill

BUSY = "while True: pass"


@contextmanager
def busy_process():
    """A second process spinning on one core for the block."""
    process = subprocess.Popen([sys.executable, "-c", BUSY])
    try:
        yield process
    finally:
        process.kill()
        process.wait()


def train(data, epochs: int, threads: int | None) -> dict:
    """One default training on ``threads`` threads (None: the policy's choice)."""
    with overridden(threads):
        skill = train_skill(data, default_config(data), TrainConfig(epochs=epochs, progress=False))
    m = skill.metadata
    return {"seconds": m["training_seconds"], "epochs": m["epochs"], "final_loss": m["final_loss"],
            "parameters": parameters_of(skill.model), "samples": m["samples"]}


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--shape", default="Angle", help="LASA shape (default Angle)")
    p.add_argument("--epochs", type=int, default=TrainConfig().epochs, help="epochs (default: the default's)")
    a = p.parse_args()
    if ENV in os.environ:
        raise SystemExit(f"unset {ENV}: this benchmark sets it for each run")
    data = load_lasa(a.shape)
    config, cfg = default_config(data), TrainConfig().resolved("metric")
    cores = available_cores()
    runs = {}
    for threads in (None, cores):
        label = "chosen" if threads is None else f"{threads} (torch's default)"
        runs[(label, "alone")] = train(data, a.epochs, threads)
        with busy_process():
            runs[(label, "beside")] = train(data, a.epochs, threads)
        print(f"  {label}: alone {runs[(label, 'alone')]['seconds']:.1f} s, beside a busy process "
              f"{runs[(label, 'beside')]['seconds']:.1f} s", flush=True)
    first = runs[("chosen", "alone")]
    n = first["parameters"]
    chosen = choose_threads(n, min(cfg.batch_size, first["samples"]), "training")   # as training.loop.fit does
    rows = []
    for label in ("chosen", f"{cores} (torch's default)"):
        alone, beside = runs[(label, "alone")], runs[(label, "beside")]
        ratio = beside["seconds"] / alone["seconds"]
        name = f"{chosen.threads} (chosen)" if label == "chosen" else label
        target, ok = ("≤ 2×", "met" if ratio <= 2 else "MISSED") if label == "chosen" else ("", "")
        rows.append([name, f"{alone['seconds']:.1f} s", f"{beside['seconds']:.1f} s", f"{ratio:.2f}×", target, ok,
                     f"{alone['epochs']} / {beside['epochs']}"])
    body = (table(["torch threads", "alone", "beside one busy process", "beside / alone", "target", "",
                   "epochs (alone / beside)"], rows)
            + f"\n\nDefault training of LASA {a.shape} (`{config.model}` model, {n} parameters, batches of "
              f"{cfg.batch_size}, at most {a.epochs} epochs with early stopping); the policy's choice: {chosen}. "
              f"torch.get_num_threads() in a fresh process: {torch.get_num_threads()}.")
    raw = {"shape": a.shape, "epochs": a.epochs, "cores": cores, "chosen": chosen.threads, "reason": chosen.reason,
           "runs": [{"threads": k[0], "where": k[1], **v} for k, v in runs.items()]}
    write_report("threads", "Training beside another CPU-bound process", body, raw)


if __name__ == "__main__":
    main()
