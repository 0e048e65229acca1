"""What localizers are evaluated on: a fixed sequence of scans with their true poses.

An :class:`Episode` is produced once per protocol and seed, then every localizer sees the
same scans, so their numbers are comparable:

* :func:`oneshot_episode` — N independent teleport poses (the paper's one-shot setting);
* :func:`trajectory_episode` — one seeded collision-free random walk with noisy odometry;
* datasets from files come from :mod:`beliefloc_gym.evaluation.external`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym
import numpy as np

from ..checks import check_int
from ..lidar import LidarSpec
from ..maps import OccupancyMap

__all__ = ["Episode", "oneshot_episode", "trajectory_episode", "check_kidnap_at"]


@dataclass
class Episode:
    """Scans ``(N, bins)`` float32 with true poses ``(N, 3)`` (x, y, θ; m, rad) and cells
    ``(N, 2)`` (row, col) on ``map``; ``odometry[i]`` ``(N, 3)`` is the (noisy) motion from
    step i-1 to i in the robot frame of step i-1 (zeros at i = 0 and for teleports)."""

    map: OccupancyMap
    spec: LidarSpec
    scans: np.ndarray
    poses: np.ndarray
    cells: np.ndarray
    odometry: np.ndarray
    protocol: str
    meta: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        n = self.scans.shape[0]
        if self.scans.ndim != 2 or self.scans.shape[1] != self.spec.bins:
            raise ValueError(f"scans must have shape (N, {self.spec.bins}), got {self.scans.shape}")
        if n == 0:      # its scores would be means of nothing: NaN, saved as non-JSON NaN
            raise ValueError("an episode needs at least one scan, got none")
        for name, arr, width in (("poses", self.poses, 3), ("cells", self.cells, 2),
                                 ("odometry", self.odometry, 3)):
            if arr.shape != (n, width):
                raise ValueError(f"{name} must have shape ({n}, {width}), got {arr.shape}")
        for name, arr in (("scans", self.scans), ("poses", self.poses), ("odometry", self.odometry)):
            if not np.all(np.isfinite(arr)):
                raise ValueError(f"episode {name} contain NaN or inf")
        h, w = self.map.shape
        rows, cols = self.cells[:, 0], self.cells[:, 1]
        if np.any((rows < 0) | (rows >= h) | (cols < 0) | (cols >= w)):
            raise ValueError(f"episode has poses outside the {h}x{w} map (does the data match the map?)")

    def __len__(self) -> int:
        return int(self.scans.shape[0])


def _record(env: gym.Env, n: int, seed: int, *, kidnap_at: int | None = None) -> dict[str, np.ndarray]:
    base = env.unwrapped
    # gymnasium's own error for a negative seed is not a ValueError
    obs, info = env.reset(seed=check_int("seed", seed, 0))
    uniform = base.occupancy_map.free_mask.astype(np.float32)
    scans, poses, cells, odom = [], [], [], []
    for i in range(n):
        scans.append(obs["scan"])
        poses.append(info["pose"])
        cells.append(info["cell"])
        odom.append(obs["odometry"])
        if i + 1 == n:
            break
        if kidnap_at is not None and i + 1 == kidnap_at:
            base.kidnap()
        obs, _, _, _, info = env.step(uniform)
    return {"scans": np.stack(scans).astype(np.float32), "poses": np.array(poses, np.float64),
            "cells": np.array(cells, np.int64), "odometry": np.stack(odom).astype(np.float64)}


def _make_env(map: "OccupancyMap | str", lidar: "LidarSpec | dict | None", motion: str,
              n: int, **env_kwargs: Any) -> gym.Env:
    import beliefloc_gym  # noqa: F401  (registers the ids)

    return gym.make("GridLidarLoc-v0", map=map, lidar=lidar, motion=motion,
                    max_episode_steps=n + 1, disable_env_checker=True, **env_kwargs)


def oneshot_episode(map: "OccupancyMap | str" = "paper-10x10", n: int = 2000, seed: int = 2024,
                    lidar: "LidarSpec | dict | None" = None, **env_kwargs: Any) -> Episode:
    """``n`` independent teleport poses of ``GridLidarLoc-v0`` (reset with ``seed``)."""
    n = check_int("n", n, 1)
    env = _make_env(map, lidar, "teleport", n, **env_kwargs)
    data = _record(env, n, seed)
    base = env.unwrapped
    return Episode(base.occupancy_map, base.lidar, protocol="oneshot",
                   meta={"seed": seed, "n": n, **{k: str(v) for k, v in env_kwargs.items()}}, **data)


def check_kidnap_at(kidnap_at: "int | None", n: int) -> "int | None":
    """``kidnap_at`` as an int in ``[1, n - 1]`` (the step before which the robot is
    teleported: at least one scan before it and one after), None for no kidnapping."""
    return None if kidnap_at is None else check_int("kidnap_at (or None)", kidnap_at, 1, n - 1)


def trajectory_episode(map: "OccupancyMap | str" = "paper-10x10", n: int = 200, seed: int = 0,
                       lidar: "LidarSpec | dict | None" = None, kidnap_at: int | None = None,
                       **env_kwargs: Any) -> Episode:
    """One seeded ``random_walk`` path of ``n`` scans; ``kidnap_at`` teleports the robot
    silently before that step (the localizer is not told)."""
    n = check_int("n", n, 1)
    kidnap_at = check_kidnap_at(kidnap_at, n)
    env = _make_env(map, lidar, "random_walk", n, **env_kwargs)
    data = _record(env, n, seed, kidnap_at=kidnap_at)
    base = env.unwrapped
    return Episode(base.occupancy_map, base.lidar, protocol="trajectory",
                   meta={"seed": seed, "n": n, "kidnap_at": kidnap_at, "step_length": base.step_length,
                         "robot_radius": base.world.robot_radius}, **data)
