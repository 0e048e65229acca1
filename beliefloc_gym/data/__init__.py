"""Datasets of (scan, pose, cell) samples: the on-disk format, its validating loader and
the (multi-process, resumable) collector. Needs only numpy — no torch."""

from .collect import CollectConfig, MapFamily, collect, collect_samples, sample_poses, simulate_scans
from .format import Dataset, load_dataset, read_shard, save_shard

__all__ = ["Dataset", "load_dataset", "read_shard", "save_shard", "collect", "collect_samples",
           "CollectConfig", "MapFamily", "sample_poses", "simulate_scans"]
