"""Ray casting with pymunk segment queries.

Slower than :mod:`.grid_cast` but it sees every shape in the space, including dynamic
ones (other robots, moving obstacles). On a static grid world both agree to 1e-6 m, faces
at exactly ``max_range`` included. Rays that only graze a wall can differ: one that passes
within rounding error of a cell corner (562 of 120,000 rays cast on purpose from grid
points through corners) or runs exactly along a face from a point on its line (313 of
4,000 axis-aligned rays: pymunk's segment query misses a collinear edge at some start
points; the grid caster counts the touch, walls being closed squares). None of 384,000
rays from random poses differed.
"""

from __future__ import annotations

import math

import numpy as np
import pymunk

from .grid_cast import check_angles, check_cast

__all__ = ["PymunkRaycaster"]


class PymunkRaycaster:
    """Cast rays against all shapes of a pymunk ``Space`` that pass ``shape_filter``."""

    name = "pymunk"

    def __init__(self, space: pymunk.Space, shape_filter: pymunk.ShapeFilter | None = None) -> None:
        self.space = space
        self.shape_filter = shape_filter if shape_filter is not None else pymunk.ShapeFilter()

    def cast(self, x: float, y: float, angles: np.ndarray, max_range: float) -> np.ndarray:
        """Ranges (m) from (x, y) along world-frame ``angles``; ``inf`` = no hit within range."""
        x, y = float(x), float(y)
        max_range = check_cast(max_range, x, y)
        angles = check_angles(angles)
        return self._cast_dirs(x, y, np.cos(angles), np.sin(angles), max_range)

    def cast_fan(self, x: float, y: float, theta: float, cos_rel: np.ndarray, sin_rel: np.ndarray,
                 max_range: float) -> np.ndarray:
        """Ranges for a robot at (x, y, theta) and rays with robot-relative direction
        cosines/sines (same directions, to the last bit, as the grid backend's)."""
        x, y = float(x), float(y)
        max_range = check_cast(max_range, x, y, float(theta))
        # in float64, as the grid kernel rotates them: float32 arrays stayed float32 here
        cos_rel, sin_rel = np.asarray(cos_rel, dtype=np.float64), np.asarray(sin_rel, dtype=np.float64)
        ct, st = math.cos(theta), math.sin(theta)
        return self._cast_dirs(x, y, ct * cos_rel - st * sin_rel, st * cos_rel + ct * sin_rel, max_range)

    def _cast_dirs(self, x: float, y: float, dx: np.ndarray, dy: np.ndarray, max_range: float) -> np.ndarray:
        """Ranges along directions (dx, dy) from (x, y), arguments checked by the caller
        (:func:`check_cast`)."""
        reach = self._beyond_every_shape(x, y) if math.isinf(max_range) else max_range
        # A segment that ends exactly on a face may miss it; the grid caster counts a face
        # at exactly max_range as a hit, so query a little farther and clip.
        tol = 1e-9 * reach + 1e-12
        length = reach + 2.0 * tol
        out = np.full(dx.shape[0], math.inf)
        query = self.space.segment_query_first
        flt = self.shape_filter
        for j, (c, s) in enumerate(zip(dx.tolist(), dy.tolist())):
            hit = query((x, y), (x + length * c, y + length * s), 0.0, flt)
            if hit is not None:
                d = hit.alpha * length
                if d <= max_range + tol:
                    out[j] = min(d, max_range)
        return out

    def _beyond_every_shape(self, x: float, y: float) -> float:
        """A distance from (x, y) past every shape of the space (for ``max_range=inf``)."""
        far = 1.0
        for shape in self.space.shapes:
            bb = shape.bb
            far = max(far, math.hypot(max(abs(bb.left - x), abs(bb.right - x)),
                                      max(abs(bb.bottom - y), abs(bb.top - y))))
        return 2.0 * far

    def cast_poses(self, poses: np.ndarray, rel_angles: np.ndarray, max_range: float) -> np.ndarray:
        """Ranges for ``(N, 3)`` poses x robot-relative angles -> ``(N, R)``."""
        poses = np.atleast_2d(np.asarray(poses, dtype=np.float64))
        if poses.ndim != 2 or poses.shape[1] != 3:
            raise ValueError(f"poses must have shape (N, 3), got {poses.shape}")
        max_range = check_cast(max_range)
        if not np.isfinite(poses).all():
            raise ValueError("poses must be finite (x, y, theta)")
        rel = check_angles(rel_angles)
        if poses.shape[0] == 0:     # np.stack needs one scan at least
            return np.empty((0, rel.shape[0]))
        # the fixed fan rotated per pose, as cast_fan and the grid backend do (cos(th + rel)
        # per pose gave other last bits than the grid's cast_poses)
        ca, sa = np.cos(rel), np.sin(rel)
        return np.stack([self._cast_dirs(px, py, math.cos(th) * ca - math.sin(th) * sa,
                                         math.sin(th) * ca + math.cos(th) * sa, max_range)
                         for px, py, th in poses.tolist()])
