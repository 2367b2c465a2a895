"""The paper's experiments as sweeps: shapes × variants × seeds, run on a local process
pool or on Ray, each writing JSON, a Markdown table with the paper's figures and plots."""

from ncds_drake.experiments.registry import EXPERIMENTS, run_experiment

__all__ = ["EXPERIMENTS", "run_experiment"]
