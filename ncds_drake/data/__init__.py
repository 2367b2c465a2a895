"""Demonstration datasets: the shared ``Dataset`` type, the LASA loaders, dataset specs, and
a user's own demonstrations from files or Drake logs."""

from ncds_drake.data.dataset import Dataset, Scaling, preprocess
from ncds_drake.data.demo_files import write_demonstrations
from ncds_drake.data.demonstrations import dataset_from_logs, load_demonstrations
from ncds_drake.data.lasa import lasa_names, load_lasa, load_lasa_stacked
from ncds_drake.data.specs import load_dataset

__all__ = ["Dataset", "Scaling", "dataset_from_logs", "lasa_names", "load_dataset", "load_demonstrations",
           "load_lasa", "load_lasa_stacked", "preprocess", "write_demonstrations"]
