"""`OccupancyMap`: a binary occupancy grid placed in the world frame.

Conventions (DESIGN §3): ``grid[row, col]`` is ``uint8`` with 1 = occupied, 0 = free;
row indexes y and row 0 is the *lowest* y (as ROS ``nav_msgs/OccupancyGrid``); cell
(r, c) covers ``x in [x0 + c*s, x0 + (c+1)*s)``, ``y in [y0 + r*s, y0 + (r+1)*s)`` with
``s = cell_size`` (metres) and ``(x0, y0) = origin``. Everything outside the grid counts
as occupied.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ..checks import check_int, check_real, real_array, real_vector

__all__ = ["OccupancyMap", "validate_grid"]


def validate_grid(grid: object, *, name: str = "grid") -> np.ndarray:
    """Return ``grid`` as a C-contiguous ``uint8`` 0/1 array, or raise a clear error.

    Accepts bool, integer and float arrays whose values are exactly 0 or 1.
    """
    if isinstance(grid, (str, bytes)) or grid is None:
        raise TypeError(f"{name} must be a 2-D array of 0/1 values, got {type(grid).__name__}")
    arr = np.asarray(grid)
    if arr.dtype.kind not in "biuf":     # np.number let complex (cast with a warning) and timedelta in
        raise TypeError(f"{name} must be a numeric or boolean array (bool, integer or float), got dtype {arr.dtype}")
    if arr.ndim != 2:
        raise ValueError(f"{name} must be 2-D (rows, cols), got shape {arr.shape}")
    if arr.size == 0:
        raise ValueError(f"{name} is empty (shape {arr.shape}); a map needs at least one cell")
    if np.issubdtype(arr.dtype, np.floating) and not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} contains NaN or inf; expected only 0 (free) and 1 (occupied)")
    bad = (arr != 0) & (arr != 1)
    if np.any(bad):
        vals = np.unique(arr[bad])[:5]
        raise ValueError(
            f"{name} must be binary (0 = free, 1 = occupied); found other values {vals.tolist()}"
        )
    return np.ascontiguousarray(arr, dtype=np.uint8)


def _coarse_axis(n: int, ratio: float) -> tuple[int, np.ndarray, np.ndarray, np.ndarray]:
    """One axis of :meth:`OccupancyMap.resample`: the coarse length, the coarse index of each
    of the ``n`` source cells (the one holding its centre), the source cells per coarse
    cell and the same count including the wall padding beyond the grid. The padding fills
    the last coarse cell up to ``ceil(coarse length * ratio)`` source cells, all of it in
    that cell (the padded cells' centres lie beyond ``(coarse length - 1) * ratio``)."""
    coarse = max(1, math.ceil(n / ratio - 1e-9))
    idx = np.minimum(((np.arange(n) + 0.5) / ratio).astype(np.int64), coarse - 1)
    real = np.bincount(idx, minlength=coarse)
    total = real.astype(np.float64)
    total[-1] += np.ceil(coarse * ratio - 1e-9) - n     # float: inf for an infinite ratio
    return coarse, idx, real, total


@dataclass(frozen=True, eq=False)
class OccupancyMap:
    """A binary occupancy grid with a cell size (metres) and an origin (metres).

    Parameters
    ----------
    grid:
        ``(H, W)`` array of 0 (free) / 1 (occupied); row 0 is the lowest y.
    cell_size:
        Edge length of one square cell in metres (> 0).
    origin:
        World coordinates ``(x0, y0)`` of the lower-left corner of cell (0, 0).
    name:
        Optional label used in plots and reports.
    """

    grid: np.ndarray
    cell_size: float = 1.0
    origin: tuple[float, float] = (0.0, 0.0)
    name: str = field(default="map", compare=False)

    def __post_init__(self) -> None:
        grid = validate_grid(self.grid)
        if grid is self.grid or np.shares_memory(grid, np.asarray(self.grid)):
            grid = grid.copy()  # the map is immutable: never freeze or alias the caller's array
        grid.setflags(write=False)
        cs = check_real("cell_size", self.cell_size, 0.0, low_open=True, unit="metres")
        ox, oy = real_vector(self.origin, 2, "origin must be (x0, y0) in metres, two real numbers")   # "12" is no (1, 2)
        if not np.any(grid == 0):
            raise ValueError(
                f"map {self.name!r} has no free cell (all {grid.size} cells occupied); "
                "a robot needs somewhere to be"
            )
        object.__setattr__(self, "grid", grid)
        object.__setattr__(self, "cell_size", float(cs))
        object.__setattr__(self, "origin", (ox, oy))

    def __setstate__(self, state: dict) -> None:
        # pickle and copy restore the fields directly; numpy unpickles arrays writable, and
        # a copied map must not share the original's grid object either: freeze a copy.
        grid = validate_grid(state["grid"]).copy()
        grid.setflags(write=False)
        self.__dict__.update({**state, "grid": grid})

    # ------------------------------------------------------------------ geometry
    @property
    def shape(self) -> tuple[int, int]:
        """``(H, W)``: rows (y) and columns (x)."""
        return self.grid.shape  # type: ignore[return-value]

    @property
    def free_mask(self) -> np.ndarray:
        """Boolean ``(H, W)`` array, True on free cells."""
        return self.grid == 0

    @property
    def n_free(self) -> int:
        return int(np.count_nonzero(self.grid == 0))

    @property
    def extent(self) -> tuple[float, float, float, float]:
        """World bounds ``(xmin, xmax, ymin, ymax)`` in metres."""
        h, w = self.shape
        x0, y0 = self.origin
        return (x0, x0 + w * self.cell_size, y0, y0 + h * self.cell_size)

    def cell_of(self, x: float, y: float) -> tuple[int, int]:
        """``(row, col)`` of the cell containing world point ``(x, y)`` (may lie outside the grid)."""
        x0, y0 = self.origin
        try:
            return (
                int(math.floor((y - y0) / self.cell_size)),
                int(math.floor((x - x0) / self.cell_size)),
            )
        except (TypeError, ValueError, OverflowError):   # checked only on failure: a hot path
            check_real("x", x)
            check_real("y", y)
            raise ValueError(f"position ({x!r}, {y!r}) is too far from the map to index a cell") from None

    def cells_of(self, xy: np.ndarray) -> np.ndarray:
        """Vectorized `cell_of`: ``(..., 2)`` points (x, y) -> ``(..., 2)`` int (row, col)."""
        xy = real_array(xy, "xy must be a numeric (..., 2) array of (x, y) positions")
        if xy.ndim == 0 or xy.shape[-1] != 2:
            raise ValueError(f"xy must have shape (..., 2) (x, y), got {xy.shape}")
        if not np.isfinite(xy).all():
            raise ValueError("xy contains a non-finite position (NaN or inf); expected finite (x, y) metres")
        x0, y0 = self.origin
        col = np.floor((xy[..., 0] - x0) / self.cell_size)
        row = np.floor((xy[..., 1] - y0) / self.cell_size)
        rc = np.stack([row, col], axis=-1)
        if not (np.abs(rc) < 2.0**62).all():   # beyond int64: the cast would wrap
            raise ValueError("xy holds a position too far from the map to index a cell")
        return rc.astype(np.int64)

    def center_of(self, row: int, col: int) -> tuple[float, float]:
        """World ``(x, y)`` of the centre of cell ``(row, col)``."""
        x0, y0 = self.origin
        return (x0 + (col + 0.5) * self.cell_size, y0 + (row + 0.5) * self.cell_size)

    def cell_centers(self) -> np.ndarray:
        """``(H, W, 2)`` array of cell-centre world coordinates (x, y)."""
        h, w = self.shape
        x0, y0 = self.origin
        xs = x0 + (np.arange(w) + 0.5) * self.cell_size
        ys = y0 + (np.arange(h) + 0.5) * self.cell_size
        gx, gy = np.meshgrid(xs, ys)
        return np.stack([gx, gy], axis=-1)

    def in_bounds(self, row: int, col: int) -> bool:
        h, w = self.shape
        return 0 <= row < h and 0 <= col < w

    def is_free(self, row: int, col: int) -> bool:
        """True when (row, col) is inside the grid and free (outside counts as occupied)."""
        return self.in_bounds(row, col) and self.grid[row, col] == 0

    def is_free_point(self, x: float, y: float) -> bool:
        return self.is_free(*self.cell_of(x, y))

    # ------------------------------------------------------------------ transforms
    def resample(self, cell_size: float, threshold: float = 0.0) -> "OccupancyMap":
        """Coarsen to ``cell_size`` metres.

        A coarse cell is occupied when the fraction of occupied source cells it covers
        exceeds ``threshold`` (0 = any occupied source cell, 0.5 = majority). Source cells
        are assigned to the coarse cell that contains their centre; area beyond the source
        grid counts as occupied (DESIGN §3), so a partial edge cell is padded with walls.
        """
        cell_size = check_real("cell_size", cell_size, 0.0, low_open=True, unit="metres")
        threshold = check_real("threshold", threshold, 0.0, 1.0, high_open=True)
        ratio = cell_size / self.cell_size
        if ratio < 1.0 - 1e-9:
            raise ValueError(
                f"resample only coarsens: new cell_size {cell_size} m is finer than "
                f"the map's {self.cell_size} m"
            )
        h, w = self.shape
        nh, ri, real_r, cnt_r = _coarse_axis(h, ratio)
        nw, ci, real_c, cnt_c = _coarse_axis(w, ratio)
        # Occupied source cells per coarse cell, plus the walls padding the edge cells:
        # counted, not allocated (a huge cell_size pads with ~ratio^2 cells).
        flat = (ri[:, None] * nw + ci[None, :]).ravel()
        occ = np.bincount(flat, weights=self.grid.ravel(), minlength=nh * nw).reshape(nh, nw)
        with np.errstate(over="ignore", invalid="ignore"):
            cnt = np.outer(cnt_r, cnt_c)
            occ += cnt - np.outer(real_r, real_c)
            frac = occ / np.maximum(cnt, 1)
        frac[np.isnan(frac)] = 1.0   # inf / inf: a cell of astronomically many walls
        grid = (frac > threshold).astype(np.uint8)
        if not np.any(grid == 0):
            raise ValueError(
                f"resampling {self.name!r} to {cell_size} m cells (threshold {threshold}) "
                "leaves no free cell; use a smaller cell size or a higher threshold "
                "(e.g. 0.5 for a majority rule)"
            )
        return OccupancyMap(grid, cell_size=cell_size, origin=self.origin, name=self.name)

    def with_border(self, width: int = 1) -> "OccupancyMap":
        """Add ``width`` cells of wall around the map, keeping world coordinates fixed."""
        width = check_int("width", width, low=0)
        grid = np.pad(self.grid, width, constant_values=1)
        x0, y0 = self.origin
        s = self.cell_size
        return OccupancyMap(grid, s, (x0 - width * s, y0 - width * s), name=self.name)

    def __repr__(self) -> str:
        h, w = self.shape
        return (
            f"OccupancyMap(name={self.name!r}, shape=({h}, {w}), cell_size={self.cell_size}, "
            f"origin={self.origin}, free={self.n_free})"
        )

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, OccupancyMap):
            return NotImplemented
        return (
            self.cell_size == other.cell_size
            and self.origin == other.origin
            and np.array_equal(self.grid, other.grid)
        )

    __hash__ = None  # type: ignore[assignment]

    def to_ascii(self) -> str:
        """Rows from the top (highest y) down, ``#`` occupied and ``.`` free."""
        return "\n".join("".join("#" if v else "." for v in row) for row in self.grid[::-1])
