"""Run one sweep task, plain or latent (what a worker process or a Ray task executes)."""

from ncds_drake.experiments.latent_task import run_latent_task
from ncds_drake.experiments.plain_task import run_plain_task
from ncds_drake.experiments.task import Task


def run_task(task: Task) -> dict:
    """The task's measurements (``latent_task`` when ``task.latent_dim`` > 0, else ``plain_task``)."""
    return run_latent_task(task) if task.latent_dim else run_plain_task(task)
