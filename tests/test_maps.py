"""OccupancyMap validation and geometry, resampling, file loaders, built-ins, generators."""

from __future__ import annotations

import dataclasses

import math
from collections import deque
from pathlib import Path

import numpy as np
import pytest

from beliefloc_gym import OccupancyMap, builtin_map, generate_map, load_map
from beliefloc_gym.maps import builtin_names, kruskal_maze, parse_ascii, random_clutter, random_rooms

SHARED_MAPS = Path(__file__).resolve().parents[2] / "shared" / "maps"


def _free_components(grid: np.ndarray) -> int:
    """Number of 4-connected components of free cells (independent BFS)."""
    free = grid == 0
    seen = np.zeros_like(free)
    h, w = grid.shape
    n = 0
    for start in zip(*np.nonzero(free)):
        if seen[start]:
            continue
        n += 1
        seen[start] = True
        queue = deque([start])
        while queue:
            r, c = queue.popleft()
            for rr, cc in ((r + 1, c), (r - 1, c), (r, c + 1), (r, c - 1)):
                if 0 <= rr < h and 0 <= cc < w and free[rr, cc] and not seen[rr, cc]:
                    seen[rr, cc] = True
                    queue.append((rr, cc))
    return n


def _free_edges(grid: np.ndarray) -> int:
    """Number of 4-adjacent pairs of free cells."""
    free = grid == 0
    return int(np.sum(free[1:, :] & free[:-1, :]) + np.sum(free[:, 1:] & free[:, :-1]))


def _padded_resample_grid(m: OccupancyMap, cell_size: float, threshold: float) -> np.ndarray:
    """The resample rule computed the way it was first written: allocate the source grid
    padded with walls to whole coarse cells, then average each block (the reference that
    resample, which only counts the padding, must match bit for bit)."""
    ratio = cell_size / m.cell_size
    h, w = m.shape
    nh, nw = math.ceil(h / ratio - 1e-9), math.ceil(w / ratio - 1e-9)
    ph, pw = math.ceil(nh * ratio - 1e-9), math.ceil(nw * ratio - 1e-9)
    src = np.ones((ph, pw), dtype=np.float64)
    src[:h, :w] = m.grid
    ri = np.minimum(((np.arange(ph) + 0.5) / ratio).astype(np.int64), nh - 1)
    ci = np.minimum(((np.arange(pw) + 0.5) / ratio).astype(np.int64), nw - 1)
    flat = (ri[:, None] * nw + ci[None, :]).ravel()
    occ = np.bincount(flat, weights=src.ravel(), minlength=nh * nw)
    cnt = np.bincount(flat, minlength=nh * nw)
    frac = (occ / np.maximum(cnt, 1)).reshape(nh, nw)
    return (frac > threshold).astype(np.uint8)


# ---------------------------------------------------------------------- validation
@dataclasses.dataclass(frozen=True, eq=False)
class _TaggedMap(OccupancyMap):
    tag: str = "default"


class TestOccupancyMapValidation:
    @pytest.mark.parametrize(
        "grid, match",
        [
            (np.zeros(5), "2-D"),
            (np.zeros((2, 3, 4)), "2-D"),
            (np.zeros((0, 4)), "empty"),
            (np.array([[0, 2], [0, 0]]), "binary"),
            (np.array([[0, -1], [0, 0]]), "binary"),
            (np.array([[0.0, 0.5], [1.0, 0.0]]), "binary"),
            (np.array([[0.0, np.nan], [1.0, 0.0]]), "NaN"),
            (np.array([[0.0, np.inf], [1.0, 0.0]]), "NaN or inf"),
            (np.ones((3, 3), dtype=np.uint8), "no free cell"),
        ],
    )
    def test_bad_grid_raises_value_error(self, grid, match):
        with pytest.raises(ValueError, match=match):
            OccupancyMap(grid)

    @pytest.mark.parametrize("grid", ["##..", None, np.array([[object(), 0]], dtype=object),
                                      np.array([[0, 1 + 0j]]),                   # was accepted, cast with a warning
                                      np.array([[0, 1]], dtype="m8[s]")])        # was accepted as 0/1
    def test_non_array_grid_raises_type_error(self, grid):
        with pytest.raises(TypeError, match="grid"):
            OccupancyMap(grid)

    @pytest.mark.parametrize("cell_size", [0, 0.0, -1.0, math.nan, math.inf])
    def test_bad_cell_size_value(self, cell_size):
        with pytest.raises(ValueError, match="cell_size"):
            OccupancyMap(np.zeros((2, 2)), cell_size=cell_size)

    @pytest.mark.parametrize("cell_size", ["1.0", None, True])
    def test_bad_cell_size_type(self, cell_size):
        with pytest.raises(TypeError, match="cell_size"):
            OccupancyMap(np.zeros((2, 2)), cell_size=cell_size)

    @pytest.mark.parametrize("origin", [(1.0,), (0.0, math.nan), "ab", (0.0, math.inf)])
    def test_bad_origin(self, origin):
        with pytest.raises(ValueError, match="origin"):
            OccupancyMap(np.zeros((2, 2)), origin=origin)

    @pytest.mark.parametrize("origin", ["12", b"12", ("1", "2"), {1.0, 2.0}, {1.0: 2.0, 3.0: 4.0},
                                        [[1.0], [2.0]], (1.0, 2.0, 3.0), None, (1 + 2j, 0.0)])
    def test_non_numeric_origin_is_refused_not_parsed(self, origin):
        # "12" used to become (1.0, 2.0): a str's characters parsed as the two numbers
        with pytest.raises(ValueError, match="origin must be"):
            OccupancyMap(np.zeros((2, 2)), origin=origin)
        assert OccupancyMap(np.zeros((2, 2)), origin=np.array([1, -2])).origin == (1.0, -2.0)
        assert OccupancyMap(np.zeros((2, 2)), origin=[np.float32(0.5), 3]).origin == (0.5, 3.0)

    @pytest.mark.parametrize("dtype", [np.bool_, np.int64, np.float32, np.float64, np.uint8])
    def test_accepts_binary_arrays_of_any_numeric_dtype(self, dtype):
        src = np.array([[1, 0, 0], [0, 1, 0]], dtype=dtype)
        m = OccupancyMap(src, cell_size=2, origin=(1, -1))
        assert m.grid.dtype == np.uint8
        np.testing.assert_array_equal(m.grid, src.astype(np.uint8))
        assert m.shape == (2, 3)
        assert m.cell_size == 2.0 and isinstance(m.cell_size, float)
        assert m.origin == (1.0, -1.0)
        assert m.n_free == 4
        np.testing.assert_array_equal(m.free_mask, src == 0)

    def test_map_is_immutable_and_does_not_alias_the_callers_array(self):
        src = np.zeros((3, 3), dtype=np.uint8)
        m = OccupancyMap(src)
        assert src.flags.writeable, "constructing a map must not freeze the caller's array"
        src[1, 1] = 1
        assert m.grid[1, 1] == 0, "the map must not change when the caller's array does"
        with pytest.raises(ValueError):
            m.grid[0, 0] = 1

    def test_pickled_and_copied_maps_stay_immutable(self):
        import copy
        import pickle

        m = OccupancyMap(np.array([[0, 1], [0, 0]]), 0.5, origin=(1.0, -2.0), name="m")
        for other in (pickle.loads(pickle.dumps(m)), copy.deepcopy(m), copy.copy(m)):
            assert other == m and other.name == "m"
            with pytest.raises(ValueError):
                other.grid[0, 0] = 1        # numpy unpickles arrays writable
        t = _TaggedMap(np.array([[0, 1], [0, 0]]), 0.5, tag="semantic")    # a subclass keeps its fields
        for other in (pickle.loads(pickle.dumps(t)), copy.deepcopy(t)):
            assert type(other) is _TaggedMap and other.tag == "semantic" and not other.grid.flags.writeable

    def test_equality(self):
        g = np.array([[0, 1], [0, 0]])
        assert OccupancyMap(g, 1.0) == OccupancyMap(g.copy(), 1.0, name="other")
        assert OccupancyMap(g, 1.0) != OccupancyMap(g, 2.0)
        assert OccupancyMap(g, 1.0) != OccupancyMap(g, 1.0, origin=(1.0, 0.0))
        assert OccupancyMap(g, 1.0) != OccupancyMap(1 - g, 1.0)


# ---------------------------------------------------------------------- geometry
class TestGeometry:
    def test_row_zero_is_lowest_y(self):
        grid = np.zeros((4, 5), dtype=np.uint8)
        grid[0, 1] = 1  # bottom row
        m = OccupancyMap(grid, cell_size=0.5, origin=(-1.0, 2.0))
        # a point just above the origin, second column -> cell (0, 1): bottom row
        assert m.cell_of(-1.0 + 0.75, 2.0 + 0.1) == (0, 1)
        assert not m.is_free_point(-1.0 + 0.75, 2.0 + 0.1)
        # the highest y inside the map belongs to the last row
        assert m.cell_of(-1.0 + 0.1, 2.0 + 4 * 0.5 - 1e-9) == (3, 0)
        assert m.extent == (-1.0, 1.5, 2.0, 4.0)

    def test_cell_bounds_are_half_open(self):
        m = OccupancyMap(np.zeros((4, 4)), cell_size=0.25, origin=(1.0, 1.0))
        assert m.cell_of(1.25, 1.5) == (2, 1)  # lower/left boundary belongs to the cell
        assert m.cell_of(1.25 - 1e-12, 1.5 - 1e-12) == (1, 0)
        assert m.cell_of(0.9, 0.9) == (-1, -1)  # outside: indices still well defined
        assert not m.is_free(-1, -1) and not m.is_free(0, 4) and not m.is_free(4, 0)
        assert m.is_free(0, 0)

    def test_cell_of_center_of_round_trip(self, rng):
        h, w, s, origin = 7, 9, 0.3, (-2.5, 4.75)
        m = OccupancyMap(np.zeros((h, w)), cell_size=s, origin=origin)
        for r in range(h):
            for c in range(w):
                x, y = m.center_of(r, c)
                assert math.isclose(x, origin[0] + (c + 0.5) * s)
                assert math.isclose(y, origin[1] + (r + 0.5) * s)
                assert m.cell_of(x, y) == (r, c)
        # any point of a cell maps back to it
        pts = np.column_stack([rng.uniform(origin[0], origin[0] + w * s, 500),
                               rng.uniform(origin[1], origin[1] + h * s, 500)])
        cells = m.cells_of(pts)
        for (x, y), (r, c) in zip(pts, cells):
            assert m.cell_of(x, y) == (r, c)
            cx, cy = m.center_of(r, c)
            assert abs(x - cx) <= s / 2 + 1e-12 and abs(y - cy) <= s / 2 + 1e-12
        centers = m.cell_centers()
        assert centers.shape == (h, w, 2)
        assert tuple(centers[3, 5]) == pytest.approx(m.center_of(3, 5))

    def test_with_border_keeps_world_coordinates(self):
        g = np.array([[0, 1], [0, 0]])
        m = OccupancyMap(g, cell_size=2.0, origin=(1.0, 1.0))
        b = m.with_border(2)
        assert b.shape == (6, 6)
        assert b.grid[:2].all() and b.grid[-2:].all() and b.grid[:, :2].all() and b.grid[:, -2:].all()
        for r in range(2):
            for c in range(2):
                x, y = m.center_of(r, c)
                assert b.grid[b.cell_of(x, y)] == m.grid[r, c]

    def test_ascii_round_trip(self):
        m = OccupancyMap(np.array([[1, 0, 0], [0, 0, 1]]))
        text = m.to_ascii()
        assert text.splitlines() == ["..#", "#.."]  # top line = highest y = last row
        np.testing.assert_array_equal(parse_ascii(text), m.grid)


    @pytest.mark.parametrize("x, y", [(math.inf, 0.0), (0.0, -math.inf), (math.nan, 0.0)])
    def test_cell_of_a_non_finite_point_is_a_value_error(self, x, y):
        m = builtin_map("paper-10x10")
        with pytest.raises(ValueError, match="must be a finite number, got"):   # was OverflowError
            m.cell_of(x, y)
        with pytest.raises(TypeError, match="x must be a number, got str"):
            m.cell_of("1", 0.0)

    @pytest.mark.parametrize("xy", [[[math.nan, 0.0]], [[0.0, math.inf]],
                                    np.array([[1.0, 2.0], [-math.inf, 0.0]])])
    def test_cells_of_a_non_finite_point_is_a_value_error(self, xy):
        m = builtin_map("paper-10x10")
        with pytest.raises(ValueError, match="non-finite position"):     # was INT64_MIN
            m.cells_of(xy)

    def test_cells_of_checks_its_array(self):
        m = builtin_map("paper-10x10")
        with pytest.raises(ValueError, match="too far"):
            m.cells_of([[1e300, 0.0]])                  # beyond int64: the cast wrapped
        with pytest.raises(ValueError, match=r"shape \(\.\.\., 2\)"):
            m.cells_of(np.zeros((4, 3)))
        for bad in ([["1", "2"]], [[1 + 1j, 0.0]], {1: 2}):
            with pytest.raises(TypeError, match="xy must be a numeric"):
                m.cells_of(bad)
        np.testing.assert_array_equal(m.cells_of(np.zeros((0, 2))), np.zeros((0, 2), np.int64))
        np.testing.assert_array_equal(m.cells_of([[15.0, 25.0], [-1.0, 119.0]]), [[2, 1], [11, -1]])

    @pytest.mark.parametrize("width, error, match", [
        (-1, ValueError, "width must be an integer >= 0, got -1"),
        (1.5, TypeError, "width must be an integer, got float 1.5"),
        (True, TypeError, "width must be an integer"),
        ("2", TypeError, "width must be an integer"),
    ])
    def test_with_border_checks_its_width(self, width, error, match):
        with pytest.raises(error, match=match):
            builtin_map("paper-10x10").with_border(width)
        assert builtin_map("paper-10x10").with_border(np.int64(0)) == builtin_map("paper-10x10")


# ---------------------------------------------------------------------- resample
class TestResample:
    def test_factor_two_any_rule(self, rng):
        grid = (rng.random((8, 12)) < 0.08).astype(np.uint8)
        grid[:2, :2] = 0  # make sure a free coarse cell exists
        m = OccupancyMap(grid, cell_size=0.5, origin=(3.0, -1.0))
        r = m.resample(1.0)  # default threshold 0: any occupied source cell
        blocks = grid.reshape(4, 2, 6, 2)
        np.testing.assert_array_equal(r.grid, blocks.max(axis=(1, 3)))
        assert r.cell_size == 1.0 and r.origin == (3.0, -1.0) and r.shape == (4, 6)

    def test_factor_two_majority_rule(self):
        grid = np.array([
            [1, 1, 1, 0, 0, 0],
            [1, 0, 1, 0, 0, 1],
            [0, 0, 1, 1, 1, 1],
            [0, 0, 1, 1, 1, 0],
        ])
        m = OccupancyMap(grid, cell_size=1.0)
        # block fractions: [[3/4, 2/4, 1/4], [0, 4/4, 3/4]]
        np.testing.assert_array_equal(m.resample(2.0, threshold=0.5).grid, [[1, 0, 0], [0, 1, 1]])
        np.testing.assert_array_equal(m.resample(2.0, threshold=0.0).grid, [[1, 1, 1], [0, 1, 1]])
        np.testing.assert_array_equal(m.resample(2.0, threshold=0.75).grid, [[0, 0, 0], [0, 1, 0]])

    def test_non_integer_factor(self):
        # 3x3 source at 1 m -> 1.5 m cells: source centres 0.5 | 1.5, 2.5 fall into coarse 0 | 1
        grid = np.array([
            [0, 0, 1],
            [0, 0, 0],
            [1, 0, 0],
        ])
        m = OccupancyMap(grid, cell_size=1.0, origin=(0.0, 0.0))
        r = m.resample(1.5)
        assert r.shape == (2, 2) and r.cell_size == 1.5
        # coarse (0,0) <- src (0,0); (0,1) <- src (0,1),(0,2); (1,0) <- (1,0),(2,0); (1,1) <- 4 cells
        np.testing.assert_array_equal(r.grid, [[0, 1], [1, 0]])

    def test_partial_edge_cells_are_padded_with_walls(self):
        m = OccupancyMap(np.zeros((3, 3)), cell_size=1.0)
        r = m.resample(2.0)  # coarse 2x2; the last row/col half lies outside -> occupied
        np.testing.assert_array_equal(r.grid, [[0, 1], [1, 1]])
        # edge cells are half outside (2/4: no majority); the corner one is 3/4 outside
        r = m.resample(2.0, threshold=0.5)
        np.testing.assert_array_equal(r.grid, [[0, 0], [0, 1]])

    def test_finer_raises(self):
        m = OccupancyMap(np.zeros((4, 4)), cell_size=1.0)
        with pytest.raises(ValueError, match="finer"):
            m.resample(0.5)

    @pytest.mark.parametrize("cell_size", [0.0, -2.0, math.nan])
    def test_bad_cell_size(self, cell_size):
        with pytest.raises(ValueError, match="cell_size"):
            OccupancyMap(np.zeros((4, 4))).resample(cell_size)

    @pytest.mark.parametrize("threshold", [-0.1, 1.0, 2.0])
    def test_bad_threshold(self, threshold):
        with pytest.raises(ValueError, match="threshold"):
            OccupancyMap(np.zeros((4, 4))).resample(2.0, threshold=threshold)

    def test_no_free_cell_left_raises(self):
        grid = np.zeros((4, 4), dtype=np.uint8)
        grid[::2, ::2] = 1  # one occupied cell in every 2x2 block
        m = OccupancyMap(grid)
        with pytest.raises(ValueError, match="no free cell"):
            m.resample(2.0)
        assert m.resample(2.0, threshold=0.5).n_free == 4

    @pytest.mark.parametrize("cell_size", [1e5, 1e9, 1e200])
    def test_huge_cell_size_leaves_no_free_cell_without_allocating(self, cell_size):
        # the padded source grid was allocated first: 1e5 took ~800 MB, 1e9 a MemoryError
        import tracemalloc

        tracemalloc.start()
        try:
            with pytest.raises(ValueError, match="leaves no free cell"):
                builtin_map("paper-10x10").resample(cell_size)
            with pytest.raises(ValueError, match="leaves no free cell"):
                load_map("paper-10x10", cell_size=cell_size)
            peak = tracemalloc.get_traced_memory()[1]
        finally:
            tracemalloc.stop()
        assert peak < 20e6

    def test_huge_ratios_are_walls(self):
        tiny = OccupancyMap(np.zeros((3, 3)), cell_size=5e-324)    # ratio 1e10 / 5e-324 = inf
        with pytest.raises(ValueError, match="leaves no free cell"):
            tiny.resample(1e10, threshold=0.999)
        m = OccupancyMap(np.zeros((3, 3)), cell_size=1.0)
        with pytest.raises(ValueError, match="leaves no free cell"):
            m.resample(1e12, threshold=0.5)            # ceil(3 / 1e12 - 1e-9) was 0 coarse rows
        # one coarse cell over the whole map: 9 free of 16 source cells (7 of them padding)
        np.testing.assert_array_equal(m.resample(4.0, threshold=0.5).grid, [[0]])
        with pytest.raises(ValueError, match="leaves no free cell"):
            m.resample(4.0, threshold=0.4)

    @pytest.mark.parametrize("ratio", [1.0, 1.0 - 1e-10, 1.5, 2.0, 2.5, 3.0, 3.7, 7.0, 11.3, 56.0])
    @pytest.mark.parametrize("threshold", [0.0, 0.5, 0.9])
    def test_bit_identical_to_the_padded_grid_computation(self, ratio, threshold):
        maps = [builtin_map("paper-10x10"), builtin_map("paper-50x50"), builtin_map("lse-arena"),
                generate_map("rooms", seed=3), OccupancyMap(np.zeros((7, 5)), 0.3, origin=(1.0, 2.0))]
        for m in maps:
            want = _padded_resample_grid(m, m.cell_size * ratio, threshold)
            if not np.any(want == 0):
                with pytest.raises(ValueError, match="no free cell"):
                    m.resample(m.cell_size * ratio, threshold)
                continue
            r = m.resample(m.cell_size * ratio, threshold)
            np.testing.assert_array_equal(r.grid, want)
            assert r.cell_size == m.cell_size * ratio and r.origin == m.origin

    def test_bit_identical_to_the_padded_grid_computation_on_random_grids(self):
        rng = np.random.default_rng(7)
        compared = 0
        for _ in range(300):
            grid = (rng.random(rng.integers(1, 40, 2)) < rng.random()).astype(np.uint8)
            grid.flat[0] = 0
            m = OccupancyMap(grid, float(rng.choice([1.0, 0.05, 0.3])))
            cell_size = m.cell_size * float(rng.choice([rng.uniform(1, 10), rng.integers(1, 12)]))
            threshold = float(rng.choice([0.0, 0.25, 0.5, rng.random()]))
            want = _padded_resample_grid(m, cell_size, threshold)
            if np.any(want == 0):
                np.testing.assert_array_equal(m.resample(cell_size, threshold).grid, want)
                compared += 1
        assert compared > 100

    @pytest.mark.parametrize("kwargs, error, match", [
        (dict(cell_size="x"), TypeError, "cell_size must be a number of metres, got str"),
        (dict(cell_size=True), TypeError, "cell_size must be a number"),
        (dict(cell_size=None), TypeError, "cell_size must be a number"),
        (dict(cell_size=2.0, threshold="0.5"), TypeError, "threshold must be a number, got str"),
        (dict(cell_size=2.0, threshold=False), TypeError, "threshold must be a number"),
        (dict(cell_size=2.0, threshold=math.nan), ValueError, "threshold"),
    ])
    def test_argument_types(self, kwargs, error, match):
        with pytest.raises(error, match=match):
            OccupancyMap(np.zeros((4, 4))).resample(**kwargs)

    @pytest.mark.parametrize("cell_size, error", [("x", TypeError), (True, TypeError), (-1.0, ValueError),
                                                  (math.inf, ValueError)])
    def test_load_map_checks_cell_size(self, cell_size, error):
        with pytest.raises(error, match="cell_size must be a"):
            load_map("paper-10x10", cell_size=cell_size)
        assert load_map("paper-10x10", cell_size=np.float64(10.0)) == builtin_map("paper-10x10")

    def test_load_map_resamples(self, tmp_path):
        grid = np.zeros((6, 6), dtype=np.uint8)
        grid[0, 0] = 1
        np.save(tmp_path / "g.npy", grid)
        m = load_map(tmp_path / "g.npy", cell_size=2.0, source_cell_size=1.0)
        np.testing.assert_array_equal(m.grid, [[1, 0, 0], [0, 0, 0], [0, 0, 0]])
        m = load_map(tmp_path / "g.npy", cell_size=3.0, threshold=0.5)
        np.testing.assert_array_equal(m.grid, np.zeros((2, 2)))


# ---------------------------------------------------------------------- loaders
class TestFileLoaders:
    def test_ascii_file(self, tmp_path):
        (tmp_path / "room.txt").write_text("#####\n#..##\n#...#\n#####\n")
        m = load_map(tmp_path / "room.txt", source_cell_size=0.5, origin=(1.0, 2.0))
        expected = np.array([  # bottom row first
            [1, 1, 1, 1, 1],
            [1, 0, 0, 0, 1],
            [1, 0, 0, 1, 1],
            [1, 1, 1, 1, 1],
        ])
        np.testing.assert_array_equal(m.grid, expected)
        assert m.cell_size == 0.5 and m.origin == (1.0, 2.0)
        # the '##' near the top right is at high y: cell (2, 3), x in [2.5, 3), y in [3, 3.5)
        assert m.cell_of(2.75, 3.25) == (2, 3) and not m.is_free_point(2.75, 3.25)
        assert m.cell_of(2.75, 2.75) == (1, 3) and m.is_free_point(2.75, 2.75)

    def test_ascii_space_rows_are_free_rows(self):
        # a space means free, so a row of spaces is a row of free cells, not a blank line
        grid = parse_ascii("#####\n#   #\n     \n#   #\n#####")
        assert grid.shape == (5, 5)
        np.testing.assert_array_equal(grid[2], [0, 0, 0, 0, 0])
        np.testing.assert_array_equal(grid[1], [1, 0, 0, 0, 1])

    def test_ascii_only_empty_outer_lines_are_ignored(self):
        grid = parse_ascii("\n\n#.#\r\n...\r\n\n")
        np.testing.assert_array_equal(grid, [[0, 0, 0], [1, 0, 1]])  # bottom row first

    @pytest.mark.parametrize("text, line", [("#####\n#..\n#####", 2),
                                            ("###\n\n###", 2),
                                            ("\n#.#\n#.#.\n", 3)])
    def test_ascii_ragged_rows_raise(self, text, line):
        # padding a short row (with free or occupied cells) would guess; free cells once
        # opened gaps in walls
        with pytest.raises(ValueError, match=f"same width.*line {line} has"):
            parse_ascii(text)

    def test_ascii_not_text(self):
        with pytest.raises(TypeError, match="str"):
            parse_ascii(b"#.#")

    def test_ascii_bad_characters_and_empty(self, tmp_path):
        (tmp_path / "bad.txt").write_text("#.x\n...\n")
        with pytest.raises(ValueError, match="ASCII"):
            load_map(tmp_path / "bad.txt")
        (tmp_path / "empty.txt").write_text("\n\n")
        with pytest.raises(ValueError, match="empty"):
            load_map(tmp_path / "empty.txt")

    def test_npy_file(self, tmp_path, rng):
        grid = (rng.random((5, 7)) < 0.3).astype(np.int64)
        grid[2, 3] = 0
        np.save(tmp_path / "g.npy", grid)
        m = load_map(str(tmp_path / "g.npy"), source_cell_size=0.2, origin=(-1.0, -1.0))
        np.testing.assert_array_equal(m.grid, grid)  # .npy is already row 0 = lowest y
        assert m.cell_size == 0.2 and m.origin == (-1.0, -1.0)

    def test_npy_bad_content(self, tmp_path):
        (tmp_path / "corrupt.npy").write_bytes(b"\x93NUMPY garbage")
        with pytest.raises(ValueError, match="npy"):
            load_map(tmp_path / "corrupt.npy")
        np.save(tmp_path / "nonbinary.npy", np.array([[0, 3], [0, 0]]))
        with pytest.raises(ValueError, match="binary"):
            load_map(tmp_path / "nonbinary.npy")
        np.save(tmp_path / "flat.npy", np.zeros(4))
        with pytest.raises(ValueError, match="2-D"):
            load_map(tmp_path / "flat.npy")

    def test_unknown_sources(self, tmp_path):
        with pytest.raises(ValueError, match="neither a built-in"):
            load_map("no-such-map")
        with pytest.raises(ValueError, match="neither a built-in"):
            load_map(tmp_path / "missing.npy")
        (tmp_path / "m.csv").write_text("0,1\n")
        with pytest.raises(ValueError, match="unsupported"):
            load_map(tmp_path / "m.csv")
        with pytest.raises(TypeError, match="map must be"):
            load_map(42)

    def test_load_map_passes_maps_through(self):
        m = OccupancyMap(np.zeros((2, 2)))
        assert load_map(m) is m

    @pytest.mark.parametrize("source", ["paper-10x10", "map-object", "file.npy"])
    def test_a_bad_unknown_is_refused_for_every_source(self, source, tmp_path):
        # it was ignored for built-ins, map objects and .npy/.txt files, which have no unknown cells
        if source == "map-object":
            source = OccupancyMap(np.zeros((2, 2)))
        elif source == "file.npy":
            np.save(tmp_path / "m.npy", np.zeros((2, 2)))
            source = tmp_path / "m.npy"
        with pytest.raises(ValueError, match="unknown must be 'occupied' or 'free', got 'fre'"):
            load_map(source, unknown="fre")
        assert load_map(source, unknown="free").n_free > 0          # a good value still loads

    @pytest.mark.parametrize("cell_size", [None, 10.0])
    def test_a_bad_threshold_is_refused_when_no_resampling_is_needed(self, cell_size):
        # resample checked it, and a map already at cell_size (or none given) skips resample:
        # evaluate --map paper-10x10 --cell-size 10 --threshold 1.5 ran, --cell-size 20 refused it
        with pytest.raises(ValueError, match=r"threshold must be a finite number in \[0\.0, 1\.0\), got 1\.5"):
            load_map("paper-10x10", cell_size, threshold=1.5)
        with pytest.raises(ValueError, match="threshold"):
            load_map("paper-10x10", cell_size, threshold=float("nan"))
        with pytest.raises(TypeError, match="threshold must be a number"):
            load_map("paper-10x10", cell_size, threshold="0.5")
        assert load_map("paper-10x10", cell_size, threshold=0.5) == builtin_map("paper-10x10")


    def test_unreadable_ascii_files_are_value_errors_naming_the_file(self, tmp_path):
        (tmp_path / "folder.txt").mkdir()
        with pytest.raises(ValueError, match="cannot read ASCII map .*folder.txt"):   # was IsADirectoryError
            load_map(tmp_path / "folder.txt")
        (tmp_path / "latin1.txt").write_bytes("###\n#\xe9#\n###\n".encode("latin-1"))
        with pytest.raises(ValueError, match="cannot read ASCII map .*latin1.txt.*utf-8"):   # was UnicodeDecodeError
            load_map(tmp_path / "latin1.txt")


# ---------------------------------------------------------------------- built-ins
class TestBuiltins:
    def test_names(self):
        assert {"paper-10x10", "paper-50x50", "lse-arena"} <= set(builtin_names())
        with pytest.raises(ValueError, match="unknown built-in"):
            builtin_map("paper-3x3")

    def test_paper_10x10(self):
        m = builtin_map("paper-10x10")
        assert m.shape == (12, 12) and m.cell_size == 10.0 and m.origin == (0.0, 0.0)
        assert int(m.grid.sum()) == 61 and m.n_free == 83  # DESIGN §6
        assert m.grid[0].all() and m.grid[-1].all() and m.grid[:, 0].all() and m.grid[:, -1].all()
        assert load_map("paper-10x10") == m

    def test_paper_50x50(self):
        m = builtin_map("paper-50x50")
        assert m.shape == (56, 56) and m.cell_size == 2.0
        assert 0 < m.n_free < m.grid.size

    @pytest.mark.parametrize("name, fname", [("paper-10x10", "paper_10x10.npy"),
                                             ("paper-50x50", "paper_50x50.npy")])
    def test_shipped_data_equals_shared(self, name, fname):
        src = SHARED_MAPS / fname
        if not src.exists():
            pytest.skip(f"{src} not present")
        np.testing.assert_array_equal(builtin_map(name).grid, np.load(src))


# ---------------------------------------------------------------------- generators
GEN_CASES = [
    ("rooms", dict(shape=(20, 26))),
    ("clutter", dict(shape=(16, 18), density=0.2)),
    ("maze", dict(cells=(6, 7))),
]


class TestGenerators:
    @pytest.mark.parametrize("kind, kwargs", GEN_CASES)
    def test_deterministic_per_seed(self, kind, kwargs):
        a = generate_map(kind, seed=7, **kwargs)
        b = generate_map(kind, seed=7, **kwargs)
        assert a == b
        c = generate_map(kind, seed=np.random.default_rng(7), **kwargs)
        assert c == a  # a Generator with the same seed is the same stream
        others = [generate_map(kind, seed=s, **kwargs) for s in range(8, 14)]
        assert any(o != a for o in others), "different seeds should give different maps"

    @pytest.mark.parametrize("kind, kwargs", GEN_CASES)
    @pytest.mark.parametrize("seed", range(10))
    def test_free_cells_and_border_walls(self, kind, kwargs, seed):
        m = generate_map(kind, seed=seed, cell_size=0.5, **kwargs)
        g = m.grid
        assert m.n_free > 0
        assert g[0].all() and g[-1].all() and g[:, 0].all() and g[:, -1].all()
        assert m.cell_size == 0.5

    @pytest.mark.parametrize("door", [1, 2, 3])
    @pytest.mark.parametrize("shape, min_room", [((24, 30), 4), ((24, 24), 3), ((17, 40), 3)])
    def test_rooms_are_connected(self, door, shape, min_room):
        # A later wall that ends in front of a door blocks one of its cells from that side.
        # Doors of two or more cells keep a way through; a one-cell door is sealed unless
        # the generator avoids such wall positions (it once sealed ~half the door=1 maps).
        for seed in range(60):
            m = random_rooms(shape, min_room=min_room, door=door, seed=seed)
            assert _free_components(m.grid) == 1, f"door={door} seed={seed} has sealed rooms"
            assert m.grid[1:-1, 1:-1].sum() > 0  # it did divide the area

    @pytest.mark.parametrize("seed", range(10))
    def test_rooms_doors_never_cut_the_walls_beside_them(self, seed):
        # door == min_room is the widest allowed: a door fills a shortest wall but must not
        # reach into the perpendicular walls at its ends, the border included
        m = random_rooms((20, 20), min_room=2, door=2, seed=seed)
        g = m.grid
        assert g[0].all() and g[-1].all() and g[:, 0].all() and g[:, -1].all()
        assert _free_components(g) == 1

    @pytest.mark.parametrize("seed", range(10))
    def test_clutter_density(self, seed):
        h, w, density, max_box = 20, 22, 0.2, 3
        m = random_clutter((h, w), density=density, max_box=max_box, seed=seed)
        interior = m.grid[1:-1, 1:-1]
        frac = interior.mean()
        # boxes are added until the target is reached; the last adds at most max_box^2 cells
        assert density <= frac <= density + max_box**2 / interior.size

    @pytest.mark.parametrize("shape", [(4, 4), (4, 5), (5, 5)])
    def test_clutter_on_the_smallest_maps_keeps_a_free_cell(self, shape):
        # one box could cover the whole interior: 106 of 200 seeds failed at (4, 4)
        for seed in range(200):
            assert random_clutter(shape, seed=seed).n_free > 0

    @pytest.mark.parametrize("seed", range(15))
    @pytest.mark.parametrize("cells", [(1, 1), (1, 6), (5, 5), (7, 4)])
    def test_perfect_maze_is_a_spanning_tree(self, seed, cells):
        ch, cw = cells
        m = kruskal_maze(cells, seed=seed)
        assert m.shape == (2 * ch + 1, 2 * cw + 1)
        g = m.grid
        # every lattice cell is free; the even/even "posts" are walls
        assert (g[1::2, 1::2] == 0).all() and g[::2, ::2].all()
        # a spanning tree of ch*cw lattice cells opens exactly ch*cw - 1 walls
        assert m.n_free == ch * cw + (ch * cw - 1)
        # and the free-cell adjacency graph is a tree: connected with V - 1 edges
        assert _free_components(g) == 1
        assert _free_edges(g) == m.n_free - 1

    @pytest.mark.parametrize("seed", range(5))
    def test_maze_with_loops_and_wide_corridors(self, seed):
        m = kruskal_maze((6, 6), loops=0.5, seed=seed)
        assert _free_components(m.grid) == 1
        assert _free_edges(m.grid) > m.n_free - 1  # loops exist
        wide = kruskal_maze((4, 5), corridor=3, seed=seed)
        assert wide.shape == (27, 33)
        assert _free_components(wide.grid) == 1
        # same topology as the corridor-1 maze, blown up 3x
        np.testing.assert_array_equal(wide.grid[::3, ::3], kruskal_maze((4, 5), seed=seed).grid)

    def test_generator_errors(self):
        with pytest.raises(ValueError, match="unknown map generator"):
            generate_map("cave", seed=0)
        with pytest.raises(ValueError, match="shape"):
            random_rooms((5, 5), seed=0)
        with pytest.raises(ValueError, match="density"):
            random_clutter((10, 10), density=0.95, seed=0)
        with pytest.raises(ValueError, match="corridor"):
            kruskal_maze((3, 3), corridor=0, seed=0)

    @pytest.mark.parametrize("make, kwargs, error, match", [
        (kruskal_maze, dict(loops=-1), ValueError, r"loops must be a finite number in \[0\.0, 1\.0\]"),
        (kruskal_maze, dict(loops=5), ValueError, "loops"),
        (kruskal_maze, dict(loops="0.5"), TypeError, "loops"),
        (kruskal_maze, dict(loops=math.nan), ValueError, "loops"),
        (kruskal_maze, dict(corridor=1.5), TypeError, "corridor"),
        (kruskal_maze, dict(cells=(3,)), TypeError, "cells"),
        (kruskal_maze, dict(cells=(0, 3)), ValueError, "cells"),
        (kruskal_maze, dict(cells=(3.5, 3)), TypeError, "cells"),
        (random_clutter, dict(max_box=0), ValueError, "max_box must be an integer >= 1"),
        (random_clutter, dict(max_box=2.5), TypeError, "max_box"),
        (random_clutter, dict(density=-0.1), ValueError, "density"),
        (random_clutter, dict(density="0.2"), TypeError, "density"),
        (random_clutter, dict(shape=(3, 10)), ValueError, "shape"),
        (random_clutter, dict(shape=(10.5, 10)), TypeError, "shape"),
        (random_clutter, dict(shape=None), TypeError, "shape"),
        (random_rooms, dict(door=0), ValueError, "door"),
        (random_rooms, dict(door=5), ValueError, r"door must be <= min_room \(4\)"),
        (random_rooms, dict(door=True), TypeError, "door"),
        (random_rooms, dict(min_room=0), ValueError, "min_room"),
        (random_rooms, dict(shape=(24,)), TypeError, "shape"),
        (random_rooms, dict(shape="24x24"), TypeError, "shape"),
        (random_rooms, dict(seed="a"), TypeError, "seed"),
        (random_rooms, dict(seed=1.5), TypeError, "seed"),
        (random_rooms, dict(seed=True), TypeError, "seed"),
        (kruskal_maze, dict(seed=-1), ValueError, "seed"),
        (random_clutter, dict(cell_size=0), ValueError, "cell_size"),
    ])
    def test_generator_arguments_are_validated(self, make, kwargs, error, match):
        kwargs = {"seed": 0, **kwargs}
        with pytest.raises(error, match=match):
            make(**kwargs)

    def test_generators_take_every_seed_numpy_takes(self):
        a = generate_map("rooms", seed=np.random.SeedSequence(3))
        b = generate_map("rooms", seed=np.random.default_rng(np.random.SeedSequence(3)))
        np.testing.assert_array_equal(a.grid, b.grid)
        assert generate_map("maze", seed=np.int64(4)).grid.shape == generate_map("maze", seed=4).grid.shape

    def test_generate_map_kind_must_be_a_string(self):
        with pytest.raises(TypeError, match="kind"):
            generate_map(["rooms"], seed=0)
