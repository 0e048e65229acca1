"""From ray ranges to a binned scan: the simulated sensor and `scan_from_points`.

Both paths end in the same binning kernel (:func:`.grid_cast.bin_ranges`), so a scan
simulated here and one binned from a foreign point cloud mean the same thing. The one
difference: a simulated ray that lies exactly on a bin edge goes to the upper bin
(:meth:`LidarSpec.ray_bins`, exact), where a point's ``atan2`` may round to either side.
"""

from __future__ import annotations

import math
from typing import Protocol

import numpy as np

from ..checks import real_array
from .grid_cast import bin_ranges
from .spec import LidarSpec

__all__ = ["Raycaster", "LidarSensor", "scan_from_points", "bin_scan"]


class Raycaster(Protocol):
    """Anything that returns ranges (m, ``inf`` = no hit) along world-frame angles."""

    name: str

    def cast(self, x: float, y: float, angles: np.ndarray, max_range: float) -> np.ndarray: ...

    def cast_fan(self, x: float, y: float, theta: float, cos_rel: np.ndarray, sin_rel: np.ndarray,
                 max_range: float) -> np.ndarray: ...

    def cast_poses(self, poses: np.ndarray, rel_angles: np.ndarray, max_range: float) -> np.ndarray: ...


def bin_scan(ranges: np.ndarray, rel_angles: np.ndarray, spec: LidarSpec) -> np.ndarray:
    """Bin ranges (m; non-finite = no return) measured at robot-relative angles (rad, finite),
    two 1-D arrays of the same length, into a ``(bins,)`` float32 scan."""
    ranges = np.ascontiguousarray(ranges, dtype=np.float64)
    idx = np.ascontiguousarray(spec.bin_of(rel_angles))
    if ranges.ndim != 1 or idx.shape != ranges.shape:
        # the compiled kernel reads one index per range, unchecked
        raise ValueError(f"ranges and rel_angles must be 1-D arrays of the same length, got shapes "
                         f"{ranges.shape} and {idx.shape}")
    out = np.empty(spec.bins, dtype=np.float32)
    return bin_ranges(ranges, idx, spec.bins, spec.min_range, spec.max_range, out)


def scan_from_points(points_xy: np.ndarray, spec: LidarSpec | None = None) -> np.ndarray:
    """Bin a 2-D point cloud into a scan as the paper's data generation did.

    ``points_xy``: ``(n, 2)`` returns in the **robot frame** (x forward, y left, metres);
    ``n`` may be 0 (no return at all: the scan is all -1). Each point's bin is given by
    ``atan2(y, x)``, its value by ``hypot(x, y)``; a bin holds the mean range of its points
    within ``[min_range, max_range]``, -1 if none.
    """
    spec = LidarSpec.coerce(spec)
    pts = real_array(points_xy, "points_xy must be a numeric (n, 2) array of (x, y) points")
    if pts.size == 0 and (pts.ndim == 1 or (pts.ndim == 2 and pts.shape[1] == 2)):
        return np.full(spec.bins, -1.0, dtype=np.float32)
    if pts.ndim != 2 or pts.shape[1] != 2:
        raise ValueError(f"points_xy must have shape (n, 2) (x forward, y left), got {pts.shape}")
    if not np.all(np.isfinite(pts)):
        raise ValueError("points_xy contains NaN or inf")
    return bin_scan(np.hypot(pts[:, 0], pts[:, 1]), np.arctan2(pts[:, 1], pts[:, 0]), spec)


class LidarSensor:
    """A :class:`LidarSpec` attached to a raycaster: pose -> scan, with the spec's noise."""

    def __init__(self, spec: "LidarSpec | dict | None", raycaster: Raycaster) -> None:
        self.spec = spec = LidarSpec.coerce(spec)      # a dict, as scan_from_points takes (was an AttributeError)
        self.raycaster = raycaster
        self._rel = spec.ray_angles()
        self._cos, self._sin = np.cos(self._rel), np.sin(self._rel)
        self._bin_idx = np.ascontiguousarray(spec.ray_bins())

    def ranges(self, pose: tuple[float, float, float], rng: np.random.Generator | None = None
               ) -> tuple[np.ndarray, np.ndarray]:
        """Per-ray measured ranges (m, ``inf`` = none; with noise they may lie outside
        ``[min_range, max_range]``, which binning drops) and the robot-relative angles they
        were cast at (the nominal ones plus the spec's jitter)."""
        spec = self.spec
        x, y, theta = pose
        rel, cos, sin = self._rel, self._cos, self._sin
        if spec.angle_jitter > 0.0:
            rel = rel + _rng(rng).normal(0.0, spec.angle_jitter, rel.shape[0])
            cos, sin = np.cos(rel), np.sin(rel)
        # the noise acts on the true range: cast beyond max_range (LidarSpec.cast_range), or
        # a wall just past it would never return, as the censored Gaussian says it does
        r = self.raycaster.cast_fan(x, y, theta, cos, sin, spec.cast_range)
        if spec.noise_std > 0.0:
            r = r + _rng(rng).normal(0.0, spec.noise_std, r.shape[0])
        if spec.dropout > 0.0:
            r = np.where(_rng(rng).random(r.shape[0]) < spec.dropout, math.inf, r)
        return r, rel

    def scan(self, pose: tuple[float, float, float], rng: np.random.Generator | None = None) -> np.ndarray:
        """``(bins,)`` float32 scan at world pose (x, y, theta); -1 where no return."""
        r, rel = self.ranges(pose, rng)
        # a jittered ray is binned by the angle it was cast at, as a point cloud's points are
        # (scan_from_points); unjittered rays by their exact nominal bins (LidarSpec.ray_bins)
        idx = self._bin_idx if rel is self._rel else np.ascontiguousarray(self.spec.bin_of(rel))
        spec = self.spec
        return bin_ranges(np.ascontiguousarray(r), idx, spec.bins, spec.min_range, spec.max_range,
                          np.empty(spec.bins, dtype=np.float32))


def _rng(rng: np.random.Generator | None) -> np.random.Generator:
    if rng is None:
        raise ValueError("this LidarSpec is noisy (noise/dropout/jitter); pass a seeded rng")
    if not isinstance(rng, (np.random.Generator, np.random.RandomState)):
        # a seed passed for the generator was "'int' object has no attribute 'normal'"
        raise TypeError(f"rng must be a numpy Generator, e.g. np.random.default_rng(seed), "
                        f"got {type(rng).__name__}")
    return rng
