"""Datasets: runs of (t, command, measured state, true state) on disk in Parquet with a metadata JSON."""

from core.data.format import SCHEMA_VERSION, Dataset, Run, load_dataset, save_dataset
from core.data.generate import generate_dataset
from core.data.presets import DATASET_PRESETS

__all__ = [
    "DATASET_PRESETS",
    "SCHEMA_VERSION",
    "Dataset",
    "Run",
    "generate_dataset",
    "load_dataset",
    "save_dataset",
]
