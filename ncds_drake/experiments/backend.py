"""Where sweep tasks run: a local process pool (default) or a Ray cluster (``--backend ray``)."""

import os
from concurrent.futures import ProcessPoolExecutor
from typing import Callable

from tqdm.auto import tqdm

from ncds_drake.errors import NCDSError

BACKENDS = ("local", "ray")


def _init_worker(threads: int):
    import torch
    torch.set_num_threads(threads)


def _apply(fn: Callable, task):
    return fn(task)


def run_local(fn: Callable, tasks: list, workers: int, progress: bool = True) -> list:
    """``fn(task)`` for every task, ``workers`` processes sharing the cores."""
    if workers <= 1:
        return [fn(t) for t in tqdm(tasks, desc="tasks", disable=not progress)]
    threads = max(1, (os.cpu_count() or 1) // workers)
    with ProcessPoolExecutor(workers, initializer=_init_worker, initargs=(threads,)) as pool:
        return list(tqdm(pool.map(fn, tasks), total=len(tasks), desc="tasks", disable=not progress))


def run_ray(fn: Callable, tasks: list, address: str | None = None, progress: bool = True) -> list:
    """The same on Ray: ``ray.init(address)``, or a local Ray instance when no address is given."""
    try:
        import ray
    except ImportError:
        raise NCDSError("the Ray backend needs Ray: pip install 'ncds-drake[ray]' (or pip install ray)") from None
    if not ray.is_initialized():
        ray.init(address=address, ignore_reinit_error=True, log_to_driver=False)
    remote = ray.remote(_apply)  # ray.remote needs a Python function; fn may be any callable
    refs = [remote.remote(fn, t) for t in tasks]
    out = []
    for ref in tqdm(refs, desc="tasks", disable=not progress):
        out.append(ray.get(ref))
    return out


def run_tasks(fn: Callable, tasks: list, backend: str = "local", workers: int = 1, address: str | None = None,
              progress: bool = True) -> list:
    if backend == "local":
        return run_local(fn, tasks, workers, progress)
    if backend == "ray":
        return run_ray(fn, tasks, address, progress)
    raise NCDSError(f"unknown backend {backend!r}; expected one of {BACKENDS}")
