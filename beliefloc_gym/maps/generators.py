"""Seeded map generators: recursive-division rooms, random clutter, Kruskal mazes.

Every generator takes a ``seed`` (or a ``numpy.random.Generator``) and returns an
:class:`OccupancyMap` with a one-cell border wall; the same seed gives the same map.
"""

from __future__ import annotations

from typing import Any, Callable

import numpy as np

from .occupancy import OccupancyMap

__all__ = ["random_rooms", "random_clutter", "kruskal_maze", "generate_map", "GENERATORS"]

Seed = "int | np.random.Generator | None"


def _rng(seed: "int | np.random.Generator | None") -> np.random.Generator:
    return seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)


def _check_shape(shape: tuple[int, int], minimum: int) -> tuple[int, int]:
    h, w = (int(v) for v in shape)
    if h < minimum or w < minimum:
        raise ValueError(f"shape must be at least ({minimum}, {minimum}) cells, got {shape}")
    return h, w


def _bordered(h: int, w: int) -> np.ndarray:
    grid = np.zeros((h, w), dtype=np.uint8)
    grid[0, :] = grid[-1, :] = grid[:, 0] = grid[:, -1] = 1
    return grid


def random_rooms(shape: tuple[int, int] = (24, 24), *, min_room: int = 4, door: int = 2,
                 cell_size: float = 1.0, seed: "int | np.random.Generator | None" = None
                 ) -> OccupancyMap:
    """Rooms by recursive division: split the free area with a wall that has one door of
    ``door`` cells, recurse until rooms are narrower than ``2 * min_room + 1`` cells."""
    h, w = _check_shape(shape, 2 * min_room + 3)
    if min_room < 1 or door < 1:
        raise ValueError("min_room and door must be >= 1")
    rng = _rng(seed)
    grid = _bordered(h, w)
    stack = [(1, h - 1, 1, w - 1)]  # free interior, half-open rows/cols
    while stack:
        r0, r1, c0, c1 = stack.pop()
        hh, ww = r1 - r0, c1 - c0
        can_h, can_v = hh >= 2 * min_room + 1, ww >= 2 * min_room + 1
        if not (can_h or can_v):
            continue
        horizontal = can_h and (not can_v or (hh > ww) or (hh == ww and rng.random() < 0.5))
        if horizontal:
            r = int(rng.integers(r0 + min_room, r1 - min_room))
            grid[r, c0:c1] = 1
            d = int(rng.integers(c0, max(c0 + 1, c1 - door + 1)))
            grid[r, d:d + door] = 0
            stack += [(r0, r, c0, c1), (r + 1, r1, c0, c1)]
        else:
            c = int(rng.integers(c0 + min_room, c1 - min_room))
            grid[r0:r1, c] = 1
            d = int(rng.integers(r0, max(r0 + 1, r1 - door + 1)))
            grid[d:d + door, c] = 0
            stack += [(r0, r1, c0, c), (r0, r1, c + 1, c1)]
    return OccupancyMap(grid, cell_size=cell_size, name="rooms")


def random_clutter(shape: tuple[int, int] = (24, 24), *, density: float = 0.15,
                   max_box: int = 3, cell_size: float = 1.0,
                   seed: "int | np.random.Generator | None" = None) -> OccupancyMap:
    """A walled area with random axis-aligned boxes (1..``max_box`` cells a side) until
    about ``density`` of the interior is covered."""
    h, w = _check_shape(shape, 4)
    if not 0.0 <= density < 0.9:
        raise ValueError(f"density must be in [0, 0.9), got {density}")
    rng = _rng(seed)
    grid = _bordered(h, w)
    target = density * (h - 2) * (w - 2)
    for _ in range(10 * h * w):  # bounded: a box may land on filled cells
        if grid[1:-1, 1:-1].sum() >= target:
            break
        bh, bw = rng.integers(1, max_box + 1, size=2)
        r = int(rng.integers(1, max(2, h - 1 - bh + 1)))
        c = int(rng.integers(1, max(2, w - 1 - bw + 1)))
        grid[r:r + bh, c:c + bw] = 1
    grid[-1, :] = grid[:, -1] = 1
    return OccupancyMap(grid, cell_size=cell_size, name="clutter")


def kruskal_maze(cells: tuple[int, int] = (8, 8), *, corridor: int = 1, loops: float = 0.0,
                 cell_size: float = 1.0, seed: "int | np.random.Generator | None" = None
                 ) -> OccupancyMap:
    """A perfect maze by randomized Kruskal on a ``cells`` lattice; corridors and walls are
    ``corridor`` grid cells wide; ``loops`` in [0, 1] knocks out that fraction of the
    remaining inner walls (0 = exactly one path between any two places)."""
    ch, cw = _check_shape(cells, 1)
    if corridor < 1:
        raise ValueError("corridor must be >= 1")
    rng = _rng(seed)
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
    if kind not in GENERATORS:
        raise ValueError(f"unknown map generator {kind!r}; available: {sorted(GENERATORS)}")
    return GENERATORS[kind](seed=seed, **kwargs)
