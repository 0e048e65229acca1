"""Seeded map generators: recursive-division rooms, random clutter, Kruskal mazes.

Every generator takes a ``seed`` (a non-negative int, a ``numpy.random.Generator`` or
None) and returns an :class:`OccupancyMap` with a one-cell border wall; the same seed gives
the same map. Arguments of the wrong type raise ``TypeError``, out-of-range ones ``ValueError``.
"""

from __future__ import annotations

from typing import Any, Callable

import numpy as np

from ..checks import check_int, check_real, check_rng
from .occupancy import OccupancyMap

__all__ = ["random_rooms", "random_clutter", "kruskal_maze", "generate_map", "GENERATORS"]

Seed = "int | np.random.Generator | None"


def _check_shape(shape: object, minimum: int, name: str = "shape") -> tuple[int, int]:
    if isinstance(shape, (str, bytes)) or not hasattr(shape, "__len__") or len(shape) != 2:
        raise TypeError(f"{name} must be a pair (rows, cols) of ints, got {shape!r}")
    h, w = (check_int(f"{name}[{i}]", v) for i, v in enumerate(shape))
    if h < minimum or w < minimum:
        raise ValueError(f"{name} must be at least ({minimum}, {minimum}) cells, got {(h, w)}")
    return h, w


def _bordered(h: int, w: int) -> np.ndarray:
    grid = np.zeros((h, w), dtype=np.uint8)
    grid[0, :] = grid[-1, :] = grid[:, 0] = grid[:, -1] = 1
    return grid


def _wall_slots(lo: int, hi: int, end_a: np.ndarray, end_b: np.ndarray, door: int) -> np.ndarray:
    """Positions in ``[lo, hi)`` for a new wall whose two ends abut the cells ``end_a[i]``
    and ``end_b[i]`` of the enclosing walls.

    A free cell there is a door of an enclosing wall, and a one-cell-thick wall ending in
    front of it blocks that door cell from this side. A door of two or more cells always
    keeps a way through: walls meeting the same side of an enclosing wall are at least
    ``min_room + 1 >= 2`` cells apart, so each side blocks at most one of its cells, and the
    door cells are adjacent to each other. A one-cell door would be sealed, so only then are
    those positions excluded. Leaving wider doors unconstrained keeps their maps, and the
    random draws they consume from a shared Generator, unchanged, so data sets collected
    from generated maps still replay.
    """
    slots = np.arange(lo, hi)
    if door == 1:
        slots = slots[(end_a[lo:hi] != 0) & (end_b[lo:hi] != 0)]
    return slots


def random_rooms(shape: tuple[int, int] = (24, 24), *, min_room: int = 4, door: int = 2,
                 cell_size: float = 1.0, seed: "int | np.random.Generator | None" = None
                 ) -> OccupancyMap:
    """Rooms by recursive division: split the free area with a wall that has one door of
    ``door`` cells, recurse until rooms are narrower than ``2 * min_room + 1`` cells.

    ``shape`` must be at least ``2 * min_room + 3`` cells a side and ``1 <= door <= min_room``
    (every room is at least ``min_room`` cells wide, so a door always fits in its wall). The
    free space is always one 4-connected component: no wall is placed where it would seal
    a one-cell door; a room that can only be split that way is left whole.
    """
    min_room = check_int("min_room", min_room, 1)
    door = check_int("door", door, 1)
    if door > min_room:
        raise ValueError(
            f"door must be <= min_room ({min_room}) so that it fits in the shortest wall, "
            f"got {door}"
        )
    h, w = _check_shape(shape, 2 * min_room + 3)
    rng = check_rng(seed)
    grid = _bordered(h, w)
    stack = [(1, h - 1, 1, w - 1)]  # free interior, half-open rows/cols
    while stack:
        r0, r1, c0, c1 = stack.pop()
        hh, ww = r1 - r0, c1 - c0
        rows = _wall_slots(r0 + min_room, r1 - min_room, grid[:, c0 - 1], grid[:, c1], door)
        cols = _wall_slots(c0 + min_room, c1 - min_room, grid[r0 - 1], grid[r1], door)
        can_h, can_v = rows.size > 0, cols.size > 0
        if not (can_h or can_v):
            continue
        horizontal = can_h and (not can_v or (hh > ww) or (hh == ww and rng.random() < 0.5))
        if horizontal:
            r = int(rows[rng.integers(rows.size)])
            grid[r, c0:c1] = 1
            d = int(rng.integers(c0, c1 - door + 1))
            grid[r, d:d + door] = 0
            stack += [(r0, r, c0, c1), (r + 1, r1, c0, c1)]
        else:
            c = int(cols[rng.integers(cols.size)])
            grid[r0:r1, c] = 1
            d = int(rng.integers(r0, r1 - door + 1))
            grid[d:d + door, c] = 0
            stack += [(r0, r1, c0, c), (r0, r1, c + 1, c1)]
    return OccupancyMap(grid, cell_size=cell_size, name="rooms")


def random_clutter(shape: tuple[int, int] = (24, 24), *, density: float = 0.15,
                   max_box: int = 3, cell_size: float = 1.0,
                   seed: "int | np.random.Generator | None" = None) -> OccupancyMap:
    """A walled area with random axis-aligned boxes (1..``max_box`` cells a side) until
    about ``density`` (in [0, 0.9)) of the interior is covered. ``shape`` is at least
    (4, 4); ``max_box >= 1`` (boxes are clipped to the interior)."""
    h, w = _check_shape(shape, 4)
    density = check_real("density", density, 0.0, 0.9, high_open=True)
    max_box = check_int("max_box", max_box, 1)
    rng = check_rng(seed)
    grid = _bordered(h, w)
    inner = grid[1:-1, 1:-1]
    target = density * inner.size
    for _ in range(10 * h * w):  # bounded: a box may land on filled cells
        if inner.sum() >= target:
            break
        bh, bw = rng.integers(1, max_box + 1, size=2)
        r = int(rng.integers(1, max(2, h - 1 - bh + 1)))
        c = int(rng.integers(1, max(2, w - 1 - bw + 1)))
        box = inner[r - 1:r - 1 + bh, c - 1:c - 1 + bw]
        if np.count_nonzero(box == 0) == inner.size - np.count_nonzero(inner):
            continue  # on a small map one box can cover what is left: the robot needs a cell
        grid[r:r + bh, c:c + bw] = 1
    grid[-1, :] = grid[:, -1] = 1
    return OccupancyMap(grid, cell_size=cell_size, name="clutter")


def kruskal_maze(cells: tuple[int, int] = (8, 8), *, corridor: int = 1, loops: float = 0.0,
                 cell_size: float = 1.0, seed: "int | np.random.Generator | None" = None
                 ) -> OccupancyMap:
    """A perfect maze by randomized Kruskal on a ``cells`` lattice (at least 1 x 1);
    corridors and walls are ``corridor`` (>= 1) grid cells wide; ``loops`` in [0, 1] knocks
    out that fraction of the remaining inner walls (0 = exactly one path between any two
    places). The grid has ``(2 * rows + 1) * corridor`` by ``(2 * cols + 1) * corridor`` cells."""
    ch, cw = _check_shape(cells, 1, name="cells")
    corridor = check_int("corridor", corridor, 1)
    loops = check_real("loops", loops, 0.0, 1.0)
    rng = check_rng(seed)
    parent = np.arange(ch * cw)

    def find(i: int) -> int:
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = int(parent[i])
        return i

    edges = [(r * cw + c, r * cw + c + 1) for r in range(ch) for c in range(cw - 1)]
    edges += [(r * cw + c, (r + 1) * cw + c) for r in range(ch - 1) for c in range(cw)]
    order = rng.permutation(len(edges))
    small = np.ones((2 * ch + 1, 2 * cw + 1), dtype=np.uint8)
    small[1::2, 1::2] = 0
    kept = []
    for k in order.tolist():
        a, b = edges[k]
        ra, rb = find(a), find(b)
        if ra != rb:
            parent[ra] = rb
            _open(small, a, b, cw)
        else:
            kept.append((a, b))
    if loops > 0 and kept:
        for k in rng.permutation(len(kept))[: int(round(loops * len(kept)))].tolist():
            _open(small, *kept[k], cw)
    grid = np.kron(small, np.ones((corridor, corridor), dtype=np.uint8))
    return OccupancyMap(grid, cell_size=cell_size, name="maze")


def _open(small: np.ndarray, a: int, b: int, cw: int) -> None:
    (ra, ca), (rb, cb) = divmod(a, cw), divmod(b, cw)
    small[ra + rb + 1, ca + cb + 1] = 0


GENERATORS: dict[str, Callable[..., OccupancyMap]] = {
    "rooms": random_rooms,
    "clutter": random_clutter,
    "maze": kruskal_maze,
}


def generate_map(kind: str, seed: "int | np.random.Generator | None" = None, **kwargs: Any
                 ) -> OccupancyMap:
    """``generate_map("rooms" | "clutter" | "maze", seed, **generator_kwargs)``."""
    if not isinstance(kind, str):
        raise TypeError(f"map generator kind must be a string, got {type(kind).__name__}")
    if kind not in GENERATORS:
        raise ValueError(f"unknown map generator {kind!r}; available: {sorted(GENERATORS)}")
    return GENERATORS[kind](seed=seed, **kwargs)
