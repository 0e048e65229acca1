"""beliefloc-gym: Gymnasium environments for global LiDAR localization on occupancy grids.

Importing this package registers every environment id (``GridLidarLoc-v0``, ...).
"""

from __future__ import annotations

import gymnasium as gym

from .lidar import LidarSpec, scan_from_points
from .maps import OccupancyMap, builtin_map, generate_map, load_map
from .world import OdometryNoise, World

__version__ = "0.1.0"

__all__ = [
    "OccupancyMap", "LidarSpec", "builtin_map", "load_map", "generate_map", "scan_from_points",
    "World", "OdometryNoise", "ENV_IDS", "__version__",
]

# id -> (entry point, max_episode_steps)
_ENVS = {
    "GridLidarLoc-v0": ("beliefloc_gym.envs.passive:GridLidarLocEnv", 100),
}
ENV_IDS: tuple[str, ...] = tuple(_ENVS)

for _id, (_entry, _steps) in _ENVS.items():
    if _id not in gym.registry:
        gym.register(id=_id, entry_point=_entry, max_episode_steps=_steps)
