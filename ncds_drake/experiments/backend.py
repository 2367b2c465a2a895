"""Where sweep tasks run: a local process pool (default) or a Ray cluster (``--backend ray``).

Each finished task is handed to ``done(index, result)`` as it completes (the experiment's
journal), in whatever order the tasks finish. An interrupt (KeyboardInterrupt: Ctrl-C,
or the CLI's SIGTERM) stops the running tasks at once: the pool's workers are terminated,
Ray's tasks cancelled.
"""

import multiprocessing
import os
import signal
from typing import Callable

from tqdm.auto import tqdm

from ncds_drake.errors import NCDSError

BACKENDS = ("local", "ray")


def _init_worker(threads: int):
    import torch
    torch.set_num_threads(threads)
    # The parent decides when to stop: a worker ignores Ctrl-C (which the terminal sends to
    # every process of the group) and dies of the parent's terminate() (SIGTERM) at once.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)


def _apply(fn: Callable, task):
    return fn(task)


def _indexed(job):
    fn, index, task = job
    return index, fn(task)


def _ignore(_index, _result):
    pass


def run_local(fn: Callable, tasks: list, workers: int, progress: bool = True, done: Callable = _ignore) -> list:
    """``fn(task)`` for every task, ``workers`` processes sharing the cores."""
    results = [None] * len(tasks)
    with tqdm(total=len(tasks), desc="tasks", disable=not progress) as bar:
        if workers <= 1:
            for i, t in enumerate(tasks):
                results[i] = fn(t)
                done(i, results[i])
                bar.update()
            return results
        threads = max(1, (os.cpu_count() or 1) // workers)
        pool = multiprocessing.Pool(workers, initializer=_init_worker, initargs=(threads,))
        try:
            for i, result in pool.imap_unordered(_indexed, [(fn, i, t) for i, t in enumerate(tasks)]):
                results[i] = result
                done(i, result)
                bar.update()
        except BaseException:     # a task's error or an interrupt: stop the others mid-task
            pool.terminate()
            raise
        else:
            pool.close()
        finally:
            pool.join()
    return results


def run_ray(fn: Callable, tasks: list, address: str | None = None, progress: bool = True,
            done: Callable = _ignore, workers: int = 1) -> list:
    """The same on Ray: on the cluster at ``address`` (``ray.init(address)``; its own resources),
    or, when no address is given, on a local Ray instance of ``workers`` CPUs, one task per CPU.
    A Ray already initialised in this process is used as it is."""
    try:
        import ray
    except ImportError:
        raise NCDSError("the Ray backend needs Ray: pip install 'ncds-drake[ray]' (or pip install ray)") from None
    if not ray.is_initialized():
        local = {} if address else {"num_cpus": max(1, int(workers)), "include_dashboard": False}
        ray.init(address=address, ignore_reinit_error=True, log_to_driver=False, **local)
    remote = ray.remote(_apply)  # ray.remote needs a Python function; fn may be any callable
    refs = [remote.remote(fn, t) for t in tasks]
    index = {ref: i for i, ref in enumerate(refs)}
    results, pending = [None] * len(tasks), list(refs)
    try:
        with tqdm(total=len(tasks), desc="tasks", disable=not progress) as bar:
            while pending:
                ready, pending = ray.wait(pending, num_returns=1)
                i = index[ready[0]]
                results[i] = ray.get(ready[0])
                done(i, results[i])
                bar.update()
    except KeyboardInterrupt:
        for ref in pending:
            ray.cancel(ref, force=True)
        raise
    return results


def run_tasks(fn: Callable, tasks: list, backend: str = "local", workers: int = 1, address: str | None = None,
              progress: bool = True, done: Callable = _ignore) -> list:
    """``[fn(task) for task in tasks]`` on ``backend``; ``done(i, result)`` as each finishes."""
    if backend == "local":
        return run_local(fn, tasks, workers, progress, done)
    if backend == "ray":
        return run_ray(fn, tasks, address, progress, done, workers)
    raise NCDSError(f"unknown backend {backend!r}; expected one of {BACKENDS}")
