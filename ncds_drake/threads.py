"""How many intra-op threads torch runs on, chosen by the size of the work (DESIGN: threads).

A small network's operations are too short to share: a second thread adds its
synchronisation at every operation, and beside another CPU-bound process (a laptop's
browser, a second job on a shared machine) the threads wait for each other at every one —
measured on 2 cores: one default LASA training 37 s alone on torch's default 2 threads,
426 s beside one busy process (``benchmarks/bench_threads.py`` measures it again). So work
below ``PARALLEL_WORK`` multiply-adds per network call runs on one thread, and larger work
(big batches through big networks) on the cores this process may use. The work of a call is
estimated as the network's parameters × the rows of its batch (a dense network's
multiply-adds; a convolution reuses its weights, so its real work is larger).

``NCDS_THREADS=N`` (``ncds-drake --threads N``) overrides the choice everywhere: training
(``training.loop.fit``), simulation (``systems.stations.simulate``) and the CLI's evaluation
commands; each says what it chose (the progress line, the result's ``torch_threads``).
"""

import contextlib
import os
from dataclasses import dataclass

import torch

from ncds_drake.errors import NCDSError

ENV = "NCDS_THREADS"
PARALLEL_WORK = 1e8     # multiply-adds per call from which a second thread pays, even when alone
EVALUATION_ROWS = 1000  # states a rollout, an audit or a plot evaluates in one call, about


@dataclass(frozen=True)
class ThreadChoice:
    """What runs on how many threads, and why."""

    what: str
    threads: int
    reason: str

    def __str__(self) -> str:
        return f"{self.what}: {self.threads} torch thread{'s' if self.threads > 1 else ''} ({self.reason})"


def available_cores() -> int:
    """The cores this process may run on (its CPU affinity where the system has one)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:
        return os.cpu_count() or 1


def override() -> int | None:
    """NCDS_THREADS as a positive integer, or None when it is unset or empty."""
    value = os.environ.get(ENV, "").strip()
    if not value:
        return None
    if not value.isdigit() or int(value) < 1:
        raise NCDSError(f"{ENV} (ncds-drake --threads) must be a positive whole number of threads, got {value!r}")
    return int(value)


def parameters_of(obj, depth: int = 3) -> int:
    """Weights in the torch modules ``obj`` is or holds (a skill's models, its latent skill's,
    a few attributes deep), each counted once."""
    seen, stack = set(), [(obj, depth)]
    while stack:
        o, d = stack.pop()
        if isinstance(o, torch.nn.Module):
            seen.update((id(p), p.numel()) for p in o.parameters())
        elif d > 0 and hasattr(o, "__dict__"):
            stack.extend((v, d - 1) for v in vars(o).values())
    return sum(n for _, n in seen)


def choose_threads(parameters: int, rows: int, what: str) -> ThreadChoice:
    """Threads for calls of a network of ``parameters`` weights on ``rows`` states at once:
    NCDS_THREADS if set, else 1 below PARALLEL_WORK multiply-adds (parameters × rows), else
    every available core."""
    n = override()
    if n is not None:
        return ThreadChoice(what, n, f"{ENV}={n}")
    work = float(parameters) * max(int(rows), 1)
    size = f"{parameters:.3g} parameters × {rows} rows = {work:.2g} multiply-adds per call"
    if work < PARALLEL_WORK:
        return ThreadChoice(what, 1, f"{size} < {PARALLEL_WORK:.0e}; {ENV} overrides")
    cores = available_cores()
    return ThreadChoice(what, cores, f"{size}, {cores} cores; {ENV} overrides")


@contextlib.contextmanager
def overridden(threads: int | None):
    """NCDS_THREADS = ``threads`` for the block (None: as it was), then as it was."""
    previous = os.environ.get(ENV)
    if threads is not None:
        os.environ[ENV] = str(threads)
    try:
        override()       # a bad value is an error before anything runs
        yield
    finally:
        if previous is None:
            os.environ.pop(ENV, None)
        else:
            os.environ[ENV] = previous


@contextlib.contextmanager
def torch_threads(choice: ThreadChoice):
    """Run the block on ``choice.threads`` torch threads, then restore the previous count."""
    previous = torch.get_num_threads()
    torch.set_num_threads(choice.threads)
    try:
        yield choice
    finally:
        torch.set_num_threads(previous)
