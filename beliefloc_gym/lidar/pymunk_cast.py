"""Ray casting with pymunk segment queries.

Slower than :mod:`.grid_cast` but it sees every shape in the space, including dynamic
ones (other robots, moving obstacles). On a static grid world both agree to 1e-6 m.
"""

from __future__ import annotations

import math

import numpy as np
import pymunk

__all__ = ["PymunkRaycaster"]


class PymunkRaycaster:
    """Cast rays against all shapes of a pymunk ``Space`` that pass ``shape_filter``."""

    name = "pymunk"

    def __init__(self, space: pymunk.Space, shape_filter: pymunk.ShapeFilter | None = None) -> None:
        self.space = space
        self.shape_filter = shape_filter if shape_filter is not None else pymunk.ShapeFilter()

    def cast(self, x: float, y: float, angles: np.ndarray, max_range: float) -> np.ndarray:
        """Ranges (m) from (x, y) along world-frame ``angles``; ``inf`` = no hit within range."""
        angles = np.asarray(angles, dtype=np.float64)
        return self._cast_dirs(x, y, np.cos(angles), np.sin(angles), max_range)

    def cast_fan(self, x: float, y: float, theta: float, cos_rel: np.ndarray, sin_rel: np.ndarray,
                 max_range: float) -> np.ndarray:
        """Ranges for a robot at (x, y, theta) and rays with robot-relative direction
        cosines/sines (same directions, to the last bit, as the grid backend's)."""
        ct, st = math.cos(theta), math.sin(theta)
        return self._cast_dirs(x, y, ct * cos_rel - st * sin_rel, st * cos_rel + ct * sin_rel, max_range)

    def _cast_dirs(self, x: float, y: float, dx: np.ndarray, dy: np.ndarray, max_range: float) -> np.ndarray:
        x, y = float(x), float(y)
        out = np.full(dx.shape[0], math.inf)
        query = self.space.segment_query_first
        flt = self.shape_filter
        for j, (c, s) in enumerate(zip(dx.tolist(), dy.tolist())):
            hit = query((x, y), (x + max_range * c, y + max_range * s), 0.0, flt)
            if hit is not None:
                out[j] = hit.alpha * max_range
        return out

    def cast_poses(self, poses: np.ndarray, rel_angles: np.ndarray, max_range: float) -> np.ndarray:
        """Ranges for ``(N, 3)`` poses x robot-relative angles -> ``(N, R)``."""
        poses = np.atleast_2d(np.asarray(poses, dtype=np.float64))
        rel = np.asarray(rel_angles, dtype=np.float64)
        return np.stack([self.cast(px, py, th + rel, max_range) for px, py, th in poses])
