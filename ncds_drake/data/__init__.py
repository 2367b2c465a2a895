"""Demonstration datasets: the shared ``Dataset`` type, the LASA loaders, and dataset specs."""

from ncds_drake.data.dataset import Dataset, Scaling, preprocess
from ncds_drake.data.lasa import lasa_names, load_lasa, load_lasa_stacked
from ncds_drake.data.specs import load_dataset

__all__ = ["Dataset", "Scaling", "preprocess", "lasa_names", "load_dataset", "load_lasa", "load_lasa_stacked"]
