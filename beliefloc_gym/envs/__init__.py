"""Gymnasium environments. Importing :mod:`beliefloc_gym` registers their ids."""

from .passive import GridLidarLocConfig, GridLidarLocEnv

__all__ = ["GridLidarLocEnv", "GridLidarLocConfig"]
