"""Demonstration datasets: the shared ``Dataset`` type and the LASA loaders."""

from ncds_drake.data.dataset import Dataset, Scaling, preprocess
from ncds_drake.data.lasa import lasa_names, load_dataset, load_lasa, load_lasa_stacked

__all__ = ["Dataset", "Scaling", "preprocess", "lasa_names", "load_dataset", "load_lasa", "load_lasa_stacked"]
