"""Datasets: runs of (t, command, measured state, true state) on disk in Parquet with a metadata JSON."""

from core.data.format import SCHEMA_VERSION, Dataset, Run, load_dataset, save_dataset

__all__ = ["SCHEMA_VERSION", "Dataset", "Run", "load_dataset", "save_dataset"]
