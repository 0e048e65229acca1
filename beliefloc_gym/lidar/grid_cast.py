"""Exact ray casting on an occupancy grid (compiled with numba).

A ray walks the grid cell by cell, always crossing the nearer of the next vertical or
horizontal cell boundary (Amanatides & Woo, 1987), so it never skips a cell and the hit
distance is the exact distance to the face of the first occupied cell. Cells outside the
grid count as occupied, so every ray that starts inside the map hits something. Occupied
cells are closed squares, as pymunk's shapes are: a ray that only touches one (along a face,
exactly through a corner, from a start point on its boundary) hits it.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from ..checks import real_array
from ..maps.occupancy import OccupancyMap

__all__ = ["GridRaycaster", "cast_ray", "cast_rays", "cast_fan", "cast_poses", "bin_ranges"]


@nb.njit(cache=True, nogil=True)
def _blocked(grid, r, c):
    h, w = grid.shape
    return r < 0 or r >= h or c < 0 or c >= w or grid[r, c] != 0


@nb.njit(cache=True, nogil=True)
def _cast_along_line(grid, x0, y0, s, px, py, dx, dy, max_range, r, c, on_row):
    """:func:`cast_ray` for a ray that runs exactly along a grid line (``on_row``: the
    horizontal line at the bottom of row ``r``, else the vertical one left of column
    ``c``): cells on both sides touch it."""
    if on_row:
        step = 1 if dx > 0.0 else -1
        t = (x0 + (c + 1) * s - px) / dx if dx > 0.0 else (x0 + c * s - px) / dx
        d = s / abs(dx)
    else:
        step = 1 if dy > 0.0 else -1
        t = (y0 + (r + 1) * s - py) / dy if dy > 0.0 else (y0 + r * s - py) / dy
        d = s / abs(dy)
    while True:
        if t > max_range:
            return math.inf
        if on_row:
            c += step
            if _blocked(grid, r, c) or _blocked(grid, r - 1, c):
                return t
        else:
            r += step
            if _blocked(grid, r, c) or _blocked(grid, r, c - 1):
                return t
        t += d


@nb.njit(cache=True, nogil=True)
def _start(grid, x0, y0, s, px, py):
    """Where the rays from (px, py) start: ``(r, c, on_col, on_row, touching)``, the cell, whether
    the point lies on its left / bottom grid line, and whether it is in or on an occupied (or
    outside) cell, which every ray from it then hits at 0. Computed once per pose."""
    c = int(math.floor((px - x0) / s))
    r = int(math.floor((py - y0) / s))
    # The cell as the walk's own boundaries x0 + c*s place the start: the floor can round one
    # cell off within an ulp of a boundary (origin 1000.1, 0.1 m cells: x0 + 3*s fell in
    # cell 2), and the walk then missed the walls the start touches on that boundary.
    if px < x0 + c * s:
        c -= 1
    elif px >= x0 + (c + 1) * s:
        c += 1
    if py < y0 + r * s:
        r -= 1
    elif py >= y0 + (r + 1) * s:
        r += 1
    # On a grid line the point also touches the cells on the line's lower / left side.
    on_col = px == x0 + c * s
    on_row = py == y0 + r * s
    touching = (_blocked(grid, r, c) or (on_col and _blocked(grid, r, c - 1))
                or (on_row and _blocked(grid, r - 1, c)) or (on_col and on_row and _blocked(grid, r - 1, c - 1)))
    return r, c, on_col, on_row, touching


@nb.njit(cache=True, nogil=True)
def _walk(grid, x0, y0, s, px, py, r, c, on_col, on_row, dx, dy, max_range):
    """:func:`cast_ray` from a start (:func:`_start`) that touches no wall."""
    if not (abs(dx) > 0.0 or abs(dy) > 0.0):
        # No direction (zero or NaN): the walk below would step no cell, for ever at
        # max_range=inf. Nothing is hit, as pymunk's segment query finds.
        return math.inf
    if (on_row and dy == 0.0) or (on_col and dx == 0.0):
        return _cast_along_line(grid, x0, y0, s, px, py, dx, dy, max_range, r, c, on_row and dy == 0.0)
    # t* = distance to the next vertical / horizontal boundary; d* = distance between them.
    # Never negative: _start placed (px, py) within its cell's float boundaries.
    if dx > 0.0:
        sc, tx, ddx = 1, (x0 + (c + 1) * s - px) / dx, s / dx
    elif dx < 0.0:
        sc, tx, ddx = -1, (x0 + c * s - px) / dx, -s / dx
    else:
        sc, tx, ddx = 0, math.inf, math.inf
    if dy > 0.0:
        sr, ty, ddy = 1, (y0 + (r + 1) * s - py) / dy, s / dy
    elif dy < 0.0:
        sr, ty, ddy = -1, (y0 + r * s - py) / dy, -s / dy
    else:
        sr, ty, ddy = 0, math.inf, math.inf
    while True:
        if tx <= ty:
            t = tx
            if tx == ty:
                # Exactly through a corner: the ray touches both side cells there.
                if t <= max_range and (_blocked(grid, r, c + sc) or _blocked(grid, r + sr, c)):
                    return t
                r += sr
                ty += ddy
            c += sc
            tx += ddx
        else:
            t = ty
            r += sr
            ty += ddy
        if t > max_range:
            return math.inf
        if _blocked(grid, r, c):      # 1-2 % slower than written out (scratch ab_blocked.py)
            return t


@nb.njit(cache=True, nogil=True)
def cast_ray(grid, x0, y0, s, px, py, dx, dy, max_range):
    """Distance (m) from (px, py) along unit direction (dx, dy) to the first occupied cell.

    Returns 0 when the start point is in or on an occupied cell or outside the grid,
    ``inf`` when nothing is hit within ``max_range`` (a face at exactly ``max_range`` is a
    hit) or the direction is zero or NaN. Walls are closed sets, as pymunk's shapes are: a
    ray that touches a wall (starts on its face, runs along a face, passes exactly through a
    corner) hits it there.
    """
    r, c, on_col, on_row, touching = _start(grid, x0, y0, s, px, py)
    if touching:
        return 0.0
    return _walk(grid, x0, y0, s, px, py, r, c, on_col, on_row, dx, dy, max_range)


@nb.njit(cache=True, nogil=True)
def cast_rays(grid, x0, y0, s, px, py, angles, max_range, out):
    """Cast one ray per world-frame angle (radians) from (px, py) (world, m) into ``out``:
    ranges in metres, ``inf`` = no hit within ``max_range``."""
    r, c, on_col, on_row, touching = _start(grid, x0, y0, s, px, py)
    for j in range(angles.shape[0]):
        a = angles[j]
        out[j] = 0.0 if touching else _walk(grid, x0, y0, s, px, py, r, c, on_col, on_row,
                                            math.cos(a), math.sin(a), max_range)
    return out


@nb.njit(cache=True, nogil=True)
def cast_fan(grid, x0, y0, s, px, py, ct, st, ca, sa, max_range, out):
    """Cast a fan of rays with robot-relative directions (ca, sa) = (cos, sin) from a robot
    at (px, py) (world, m) with heading (ct, st) = (cos θ, sin θ) into ``out``: ranges in
    metres, ``inf`` = no hit within ``max_range``."""
    r, c, on_col, on_row, touching = _start(grid, x0, y0, s, px, py)
    for j in range(ca.shape[0]):
        out[j] = 0.0 if touching else _walk(grid, x0, y0, s, px, py, r, c, on_col, on_row,
                                            ct * ca[j] - st * sa[j], st * ca[j] + ct * sa[j], max_range)
    return out


@nb.njit(cache=True, nogil=True)
def cast_poses(grid, x0, y0, s, xs, ys, thetas, rel_angles, max_range, out):
    """Ranges (m, ``inf`` = no hit) for N poses ``(xs, ys, thetas)`` (world, m, rad) x R
    robot-relative angles (rad) into ``out`` of shape (N, R)."""
    ca = np.cos(rel_angles)
    sa = np.sin(rel_angles)
    for i in range(xs.shape[0]):
        # Rotate the fixed ray fan instead of calling cos/sin per ray.
        cast_fan(grid, x0, y0, s, xs[i], ys[i], math.cos(thetas[i]), math.sin(thetas[i]),
                 ca, sa, max_range, out[i])
    return out


@nb.njit(cache=True, nogil=True)
def bin_ranges(ranges, bin_idx, n_bins, min_range, max_range, out):
    """Mean range per bin of the returns in ``[min_range, max_range]``; -1 for empty bins.

    ``ranges[j]`` falls into ``bin_idx[j]``; non-finite ranges are "no return".
    """
    sums = np.zeros(n_bins)
    counts = np.zeros(n_bins, dtype=np.int64)
    for j in range(ranges.shape[0]):
        rj = ranges[j]
        if rj >= min_range and rj <= max_range:  # False for NaN and inf
            k = bin_idx[j]
            sums[k] += rj
            counts[k] += 1
    for k in range(n_bins):
        out[k] = sums[k] / counts[k] if counts[k] > 0 else -1.0
    return out


def check_cast(max_range: float, *pose: float) -> float:
    """``max_range`` as a float after checking the cast's arguments, with the same errors for
    both backends: ``ValueError`` for a NaN or negative ``max_range`` (``inf``: unlimited)
    or a non-finite robot position / heading ``pose`` (the grid caster read a NaN position
    as one inside a wall, pymunk's as one that sees nothing)."""
    max_range = float(max_range)
    if math.isnan(max_range) or max_range < 0:
        raise ValueError(f"max_range must be a number of metres >= 0 (inf: unlimited), got {max_range!r}")
    if not all(math.isfinite(v) for v in pose):
        raise ValueError(f"the ray origin / heading must be finite, got {tuple(pose)!r}")
    return max_range


def check_angles(angles: object) -> np.ndarray:
    """Ray angles (radians) as a contiguous 1-D float64 array, a scalar as one angle, with
    the same errors for both backends: ``TypeError`` for what is not numbers, ``ValueError``
    for another shape or a NaN / infinite angle (a ray that points nowhere)."""
    a = np.ascontiguousarray(real_array(angles, "angles must be a numeric 1-D array of radians"))
    if a.ndim != 1:
        raise ValueError(f"angles must be a 1-D array of radians, got shape {a.shape}")
    if not np.isfinite(a).all():
        raise ValueError(f"angles must be finite radians, got {np.count_nonzero(~np.isfinite(a))} "
                         f"NaN or infinite value(s)")
    return a


class GridRaycaster:
    """Ray casting on the static occupancy grid of an :class:`OccupancyMap`.

    The fast backend; it sees only the grid (no dynamic shapes).
    """

    name = "grid"

    def __init__(self, occupancy_map: OccupancyMap) -> None:
        self.map = occupancy_map
        self._grid = np.ascontiguousarray(occupancy_map.grid)
        self._x0, self._y0 = occupancy_map.origin
        self._s = occupancy_map.cell_size

    def cast(self, x: float, y: float, angles: np.ndarray, max_range: float) -> np.ndarray:
        """Ranges (m) from (x, y) along world-frame ``angles``; ``inf`` = no hit within range."""
        x, y = float(x), float(y)
        max_range = check_cast(max_range, x, y)
        angles = check_angles(angles)
        out = np.empty(angles.shape[0])
        return cast_rays(self._grid, self._x0, self._y0, self._s, x, y, angles, max_range, out)

    def cast_fan(self, x: float, y: float, theta: float, cos_rel: np.ndarray, sin_rel: np.ndarray,
                 max_range: float) -> np.ndarray:
        """Ranges for a robot at (x, y, theta) and rays with robot-relative direction
        cosines/sines ``cos_rel``/``sin_rel`` (contiguous float64); the sensor's fast path."""
        x, y, theta, max_range = float(x), float(y), float(theta), float(max_range)
        if not (max_range >= 0.0 and -math.inf < x + y + theta < math.inf):   # the sensor's hot path
            check_cast(max_range, x, y, theta)
        out = np.empty(cos_rel.shape[0])
        return cast_fan(self._grid, self._x0, self._y0, self._s, x, y,
                        math.cos(theta), math.sin(theta), cos_rel, sin_rel, max_range, out)

    def cast_poses(self, poses: np.ndarray, rel_angles: np.ndarray, max_range: float) -> np.ndarray:
        """Ranges for ``(N, 3)`` poses (x, y, theta) x robot-relative angles -> ``(N, R)``."""
        poses = np.ascontiguousarray(np.atleast_2d(poses), dtype=np.float64)
        if poses.ndim != 2 or poses.shape[1] != 3:
            raise ValueError(f"poses must have shape (N, 3), got {poses.shape}")
        max_range = check_cast(max_range)
        if not np.isfinite(poses).all():
            raise ValueError("poses must be finite (x, y, theta)")
        rel = check_angles(rel_angles)
        out = np.empty((poses.shape[0], rel.shape[0]))
        return cast_poses(self._grid, self._x0, self._y0, self._s, poses[:, 0].copy(),
                          poses[:, 1].copy(), poses[:, 2].copy(), rel, max_range, out)
