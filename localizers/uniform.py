"""The reference localizer: a uniform belief over the free cells, whatever it sees."""

from __future__ import annotations

import numpy as np

from beliefloc_gym.lidar import LidarSpec
from beliefloc_gym.maps import OccupancyMap

from .base import Localizer

__all__ = ["UniformLocalizer"]


class UniformLocalizer(Localizer):
    """Ignores scans and odometry; any localizer worth using must beat it."""

    name = "uniform"

    def _reset(self, occupancy_map: OccupancyMap, spec: LidarSpec) -> np.ndarray:
        return occupancy_map.free_mask.astype(np.float64)

    def _update(self, scan: np.ndarray, odometry: np.ndarray | None) -> np.ndarray:
        assert self.map is not None
        return self.map.free_mask.astype(np.float64)

    def update_batch(self, scans: np.ndarray) -> np.ndarray:
        n = self._checked_batch(scans).shape[0]
        assert self.map is not None
        # From the map, not self.belief: that array is the caller's, who may have changed it.
        one = self.map.free_mask / self.map.n_free
        return np.broadcast_to(one, (n,) + self.map.shape).copy()
