"""LiDAR: analytic scans, grid vs pymunk agreement, binning, spec validation, noise."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pymunk
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from beliefloc_gym import LidarSpec, OccupancyMap, World, builtin_map, generate_map, scan_from_points
from beliefloc_gym.lidar import GridRaycaster, LidarSensor, PymunkRaycaster, bin_scan

TOL = 1e-6  # metres

# ---------------------------------------------------------------------- analytic scenes
# A rectangular room: 10 x 14 cells of 0.5 m with a one-cell wall on the border, origin
# (-2, 1). The free interior is x in [XMIN, XMAX], y in [YMIN, YMAX].
S, ORIGIN, H, W = 0.5, (-2.0, 1.0), 10, 14
XMIN, XMAX = ORIGIN[0] + S, ORIGIN[0] + (W - 1) * S      # -1.5, 4.5
YMIN, YMAX = ORIGIN[1] + S, ORIGIN[1] + (H - 1) * S      # 1.5, 5.5
# A box of cells rows 5-6, cols 8-9 -> x in [2, 3], y in [3.5, 4.5]
BOX = (ORIGIN[0] + 8 * S, ORIGIN[0] + 10 * S, ORIGIN[1] + 5 * S, ORIGIN[1] + 7 * S)


def room_map(box: bool = False) -> OccupancyMap:
    g = np.zeros((H, W), dtype=np.uint8)
    g[0, :] = g[-1, :] = g[:, 0] = g[:, -1] = 1
    if box:
        g[5:7, 8:10] = 1
    return OccupancyMap(g, cell_size=S, origin=ORIGIN, name="room")


def room_range(x: float, y: float, phi: float) -> float:
    """Distance from (x, y) inside the room along world angle phi to the walls:
    to the vertical wall x = a it is (a - x) / cos(phi), to y = b it is (b - y) / sin(phi)."""
    c, s = math.cos(phi), math.sin(phi)
    tx = (XMAX - x) / c if c > 0 else (XMIN - x) / c if c < 0 else math.inf
    ty = (YMAX - y) / s if s > 0 else (YMIN - y) / s if s < 0 else math.inf
    return min(tx, ty)


def box_range(x: float, y: float, phi: float, box=BOX) -> float:
    """Entry distance of the ray into an axis-aligned box (slab method), inf if it misses."""
    c, s = math.cos(phi), math.sin(phi)
    bx0, bx1, by0, by1 = box
    tmin, tmax = -math.inf, math.inf
    for p, d, lo, hi in ((x, c, bx0, bx1), (y, s, by0, by1)):
        if d == 0.0:
            if not lo <= p <= hi:
                return math.inf
            continue
        t1, t2 = (lo - p) / d, (hi - p) / d
        tmin, tmax = max(tmin, min(t1, t2)), min(tmax, max(t1, t2))
    return tmin if (tmax >= tmin and tmin >= 0.0) else math.inf


def analytic(x: float, y: float, angles: np.ndarray, box: bool = False) -> np.ndarray:
    out = np.array([room_range(x, y, a) for a in angles])
    if box:
        out = np.minimum(out, [box_range(x, y, a) for a in angles])
    return out


def casters(m: OccupancyMap):
    world = World(m, robot_radius=0.1)
    return {
        "grid": GridRaycaster(m),
        "pymunk": PymunkRaycaster(world.space, world.lidar_filter),
    }, world


POSES = [(0.3, 2.2, 0.4), (-1.2, 5.1, -2.9), (4.1, 1.7, math.pi), (1.0, 3.0, -math.pi / 2 + 0.1)]


# ---------------------------------------------------------------------- analytic tests
class TestAnalyticRoom:
    @pytest.mark.parametrize("backend", ["grid", "pymunk"])
    @pytest.mark.parametrize("box", [False, True], ids=["room", "room+box"])
    def test_cast_matches_trigonometry(self, backend, box, rng):
        m = room_map(box)
        cs, world = casters(m)
        for x, y, _ in POSES:
            if box and BOX[0] <= x <= BOX[1] and BOX[2] <= y <= BOX[3]:
                continue
            angles = rng.uniform(-math.pi, math.pi, 400)
            got = cs[backend].cast(x, y, angles, 100.0)
            np.testing.assert_allclose(got, analytic(x, y, angles, box), atol=TOL, rtol=0)

    @pytest.mark.parametrize("backend", ["grid", "pymunk"])
    def test_axis_aligned_rays(self, backend):
        cs, _ = casters(room_map(box=True))
        x, y = 0.3, 4.0  # level with the box (y in [3.5, 4.5]), left of it
        got = cs[backend].cast(x, y, np.array([0.0, math.pi / 2, math.pi, -math.pi / 2]), 100.0)
        np.testing.assert_allclose(got, [BOX[0] - x, YMAX - y, x - XMIN, y - YMIN], atol=TOL, rtol=0)

    @pytest.mark.parametrize("raycaster", ["grid", "pymunk"])
    @pytest.mark.parametrize("box", [False, True], ids=["room", "room+box"])
    def test_binned_scan(self, raycaster, box):
        m = room_map(box)
        cs, _ = casters(m)
        spec = LidarSpec(max_range=20.0)
        sensor = LidarSensor(spec, cs[raycaster])
        delta = 2 * math.pi / 720
        for x, y, th in POSES[:2]:
            scan = sensor.scan((x, y, th))
            assert scan.shape == (720,) and scan.dtype == np.float32
            centres = -math.pi + (np.arange(720) + 0.5) * delta  # relative to the heading
            expected = analytic(x, y, th + centres, box)
            np.testing.assert_allclose(scan, expected.astype(np.float32), atol=TOL, rtol=0)

    @pytest.mark.parametrize("raycaster", ["grid", "pymunk"])
    def test_bin_directions_by_hand(self, raycaster):
        """Bin 360 starts straight ahead, bins run counter-clockwise, bin 0 looks back."""
        cs, _ = casters(room_map())
        sensor = LidarSensor(LidarSpec(max_range=20.0), cs[raycaster])
        half = math.pi / 720  # half a bin: the centre of bin 360 is at +half
        x, y = 0.5, 2.5
        scan = sensor.scan((x, y, 0.0))
        assert scan[360] == pytest.approx((XMAX - x) / math.cos(half), abs=TOL)   # ahead (+x)
        assert scan[359] == pytest.approx((XMAX - x) / math.cos(half), abs=TOL)
        assert scan[540] == pytest.approx((YMAX - y) / math.cos(half), abs=TOL)   # left (+y)
        assert scan[180] == pytest.approx((y - YMIN) / math.cos(half), abs=TOL)   # right (-y)
        assert scan[0] == pytest.approx((x - XMIN) / math.cos(half), abs=TOL)     # behind
        assert scan[719] == pytest.approx((x - XMIN) / math.cos(half), abs=TOL)
        # turning the robot by +90 degrees turns what bin 360 sees to +y
        scan = sensor.scan((x, y, math.pi / 2))
        assert scan[360] == pytest.approx((YMAX - y) / math.cos(half), abs=TOL)
        assert scan[540] == pytest.approx((x - XMIN) / math.cos(half), abs=TOL)

    @pytest.mark.parametrize("raycaster", ["grid", "pymunk"])
    def test_max_range_gives_minus_one(self, raycaster):
        cs, _ = casters(room_map(box=True))
        spec = LidarSpec(max_range=2.5)
        sensor = LidarSensor(spec, cs[raycaster])
        x, y, th = POSES[0]
        exact = analytic(x, y, th + spec.bin_centers(), box=True)
        expected = np.where(exact <= 2.5, exact, -1.0).astype(np.float32)
        assert (expected == -1).any() and (expected > 0).any()
        np.testing.assert_allclose(sensor.scan((x, y, th)), expected, atol=TOL, rtol=0)

    @pytest.mark.parametrize("raycaster", ["grid", "pymunk"])
    def test_min_range_gives_minus_one(self, raycaster):
        cs, _ = casters(room_map(box=True))
        spec = LidarSpec(max_range=20.0, min_range=2.0)
        sensor = LidarSensor(spec, cs[raycaster])
        x, y, th = POSES[0]
        exact = analytic(x, y, th + spec.bin_centers(), box=True)
        expected = np.where(exact >= 2.0, exact, -1.0).astype(np.float32)
        assert (expected == -1).any() and (expected > 0).any()
        np.testing.assert_allclose(sensor.scan((x, y, th)), expected, atol=TOL, rtol=0)

    @pytest.mark.parametrize("raycaster", ["grid", "pymunk"])
    def test_env_observation_is_the_analytic_scan(self, raycaster):
        env = gym.make("GridLidarLoc-v0", map=room_map(box=True), raycaster=raycaster,
                       lidar={"max_range": 6.0}, robot_radius=0.1)
        x, y, th = POSES[0]
        obs, info = env.reset(seed=0, options={"pose": (x, y, th)})
        spec = env.unwrapped.lidar
        exact = analytic(x, y, th + spec.bin_centers(), box=True)
        expected = np.where(exact <= 6.0, exact, -1.0).astype(np.float32)
        np.testing.assert_allclose(obs["scan"], expected, atol=TOL, rtol=0)
        env.close()

    def test_grid_caster_start_inside_wall_or_outside(self):
        g = GridRaycaster(room_map())
        assert g.cast(ORIGIN[0] + 0.1, ORIGIN[1] + 0.1, np.array([0.3]), 10.0)[0] == 0.0
        assert g.cast(-50.0, -50.0, np.array([0.3]), 10.0)[0] == 0.0

    def test_outside_of_grid_counts_as_occupied(self):
        # no border walls: both casters must stop at the grid's edge
        m = OccupancyMap(np.zeros((4, 6)), cell_size=1.0, origin=(0.0, 0.0))
        cs, _ = casters(m)
        x, y = 1.5, 1.25
        angles = np.linspace(-math.pi, math.pi, 37)
        c, s = np.cos(angles), np.sin(angles)
        with np.errstate(divide="ignore"):
            tx = np.where(c > 0, (6 - x) / c, np.where(c < 0, -x / c, np.inf))
            ty = np.where(s > 0, (4 - y) / s, np.where(s < 0, -y / s, np.inf))
        for name in ("grid", "pymunk"):
            np.testing.assert_allclose(cs[name].cast(x, y, angles, 50.0), np.minimum(tx, ty),
                                       atol=TOL, rtol=0, err_msg=name)

    def test_pymunk_ignores_the_robot_but_sees_other_shapes(self):
        m = room_map()
        cs, world = casters(m)
        x, y = 0.5, 2.5
        world.set_pose((x, y, 0.0))  # the robot's own disc must be invisible
        got = cs["pymunk"].cast(x, y, np.array([0.0, 2.0]), 20.0)
        np.testing.assert_allclose(got, analytic(x, y, np.array([0.0, 2.0])), atol=TOL)
        obstacle = pymunk.Circle(world.space.static_body, 0.25, offset=(x + 1.5, y))
        world.space.add(obstacle)
        assert cs["pymunk"].cast(x, y, np.array([0.0]), 20.0)[0] == pytest.approx(1.25, abs=TOL)
        assert cs["grid"].cast(x, y, np.array([0.0]), 20.0)[0] == pytest.approx(XMAX - x, abs=TOL)


# ---------------------------------------------------------------------- backend agreement
def _assert_backends_agree(m: OccupancyMap, rng: np.random.Generator, n_poses: int,
                           max_range: float, expect_hits: bool = True) -> None:
    world = World(m, robot_radius=0.1 * m.cell_size)
    grid, pym = GridRaycaster(m), PymunkRaycaster(world.space, world.lidar_filter)
    rel = LidarSpec().ray_angles()
    poses = np.array([world.sample_pose(rng) for _ in range(n_poses)])
    a = grid.cast_poses(poses, rel, max_range)
    b = pym.cast_poses(poses, rel, max_range)
    np.testing.assert_array_equal(np.isfinite(a), np.isfinite(b))
    fin = np.isfinite(a)
    assert fin.any() or not expect_hits
    np.testing.assert_allclose(a[fin], b[fin], atol=TOL, rtol=0)


@pytest.mark.parametrize("kind, kwargs", [
    ("rooms", dict(shape=(20, 24))),
    ("clutter", dict(shape=(18, 18), density=0.25)),
    ("maze", dict(cells=(6, 6))),
])
@pytest.mark.parametrize("seed", range(4))
def test_backends_agree_on_generated_maps(kind, kwargs, seed):
    rng = np.random.default_rng(seed)
    cell = float(rng.uniform(0.05, 2.0))
    m = generate_map(kind, seed=seed, cell_size=cell, **kwargs)
    m = OccupancyMap(m.grid, cell, origin=tuple(rng.uniform(-10, 10, 2)))
    _assert_backends_agree(m, rng, n_poses=4, max_range=50.0 * cell)
    _assert_backends_agree(m, rng, n_poses=2, max_range=3.0 * cell)  # many "no hit" rays


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    seed=st.integers(0, 2**32 - 1),
    shape=st.tuples(st.integers(2, 14), st.integers(2, 14)),
    density=st.floats(0.0, 0.5),
    cell=st.floats(0.01, 5.0),
    origin=st.tuples(st.floats(-100, 100), st.floats(-100, 100)),
)
def test_backends_agree_on_random_grids(seed, shape, density, cell, origin):
    """Arbitrary grids, no border walls (outside = occupied), any cell size and origin."""
    rng = np.random.default_rng(seed)
    grid = (rng.random(shape) < density).astype(np.uint8)
    grid.flat[rng.integers(grid.size)] = 0
    m = OccupancyMap(grid, cell_size=cell, origin=origin)
    _assert_backends_agree(m, rng, n_poses=2, max_range=float(rng.uniform(0.5, 20.0)) * cell,
                           expect_hits=False)


# ---------------------------------------------------------------------- rays that touch walls
def _closed_squares_range(grid, s, px, py, dx, dy, max_range):
    """Reference for the grid caster: the first touch of the ray with any occupied cell
    as a *closed* square (slab method) or with the grid's boundary, one cell at a time."""
    h, w = grid.shape

    def entry(x0, x1, y0, y1):
        lo, hi = -math.inf, math.inf
        for p, d, a, b in ((px, dx, x0, x1), (py, dy, y0, y1)):
            if d == 0.0:
                if not a <= p <= b:
                    return math.inf
            else:
                t0, t1 = sorted(((a - p) / d, (b - p) / d))
                lo, hi = max(lo, t0), min(hi, t1)
        return max(lo, 0.0) if lo <= hi and hi >= 0.0 else math.inf

    best = math.inf
    for r in range(h):
        for c in range(w):
            if grid[r, c]:
                best = min(best, entry(c * s, (c + 1) * s, r * s, (r + 1) * s))
    exits = [((w * s if d > 0 else 0.0) - p) / d for p, d, size in ((px, dx, w), (py, dy, h)) if d != 0.0]
    best = min(best, min(exits))
    return best if best <= max_range else math.inf


@pytest.mark.parametrize("seed", range(40))
def test_grid_caster_treats_walls_as_closed_squares(seed):
    """Starts on grid lines, corners and cell centres, rays along the axes (exactly) and in
    generic directions: the caster's hit is the first touch of a closed occupied square."""
    rng = np.random.default_rng(seed)
    grid = (rng.random((6, 6)) < 0.3).astype(np.uint8)
    m = OccupancyMap(grid, cell_size=1.0)
    g = GridRaycaster(m)
    phis = rng.uniform(-math.pi, math.pi, 6)
    ca = np.concatenate([[1.0, 0.0, -1.0, 0.0], np.cos(phis)])
    sa = np.concatenate([[0.0, 1.0, 0.0, -1.0], np.sin(phis)])
    for _ in range(20):
        px, py = (rng.integers(1, 12, 2) / 2.0).tolist()
        got = g.cast_fan(px, py, 0.0, ca, sa, 4.0)
        want = [_closed_squares_range(grid, 1.0, px, py, c, s_, 4.0) for c, s_ in zip(ca, sa)]
        np.testing.assert_allclose(got, want, atol=1e-9, rtol=0, err_msg=f"start ({px}, {py})")


def test_grid_caster_never_returns_a_negative_range():
    """Starts within an ulp of a wall's face: (px - x0) / s can round to the free cell beside
    a boundary x0 + c*s that lies past px, and the first step's distance came out negative
    (-8.9e-16 m here; a scan then read -1 where the robot touches the wall)."""
    s, x0 = 0.9376232079212775, -28.329282336421898
    px = 4.487529940822816                       # x0 + 35*s lies 8.9e-16 m to its right
    grid = np.zeros((3, 40), np.uint8)
    grid[1, 34] = 1
    g = GridRaycaster(OccupancyMap(grid, s, origin=(x0, 0.0)))
    assert g.cast_fan(px, 1.5 * s, 0.0, np.array([-1.0]), np.array([0.0]), 50.0)[0] == 0.0
    rng = np.random.default_rng(7)
    for _ in range(200):
        s, x0, y0 = float(rng.uniform(0.01, 3.0)), *rng.uniform(-1e3, 1e3, 2).tolist()
        grid = (rng.random((6, 6)) < 0.4).astype(np.uint8)
        g = GridRaycaster(OccupancyMap(grid, s, origin=(x0, y0)))
        c, r = rng.integers(1, 6, 2).tolist()
        bx, by = x0 + c * s, y0 + r * s             # the boundaries as the caster computes them
        xs = (np.nextafter(bx, -math.inf), bx, np.nextafter(bx, math.inf))
        ys = (np.nextafter(by, -math.inf), by, np.nextafter(by, math.inf))
        phis = np.concatenate([np.arange(8) * math.pi / 4, rng.uniform(-math.pi, math.pi, 8)])
        for px in (*xs, x0 + (c + 0.5) * s):
            for py in (*ys, y0 + (r + 0.5) * s):
                got = g.cast(float(px), float(py), phis, 10.0 * s)
                assert (got >= 0.0).all(), (s, x0, y0, px, py, got.min())


def test_a_start_on_a_far_grid_line_touches_the_cells_on_both_sides():
    """floor((px - x0) / s) put a start on the boundary x0 + 3*s (origin 1000.1, 0.1 m cells)
    in cell 2, so the walk missed the walls the start touches in cell 3: a ray away from it
    did not hit it at 0, and one along the line missed a wall whose face is that line."""
    s, x0, y0 = 0.1, 1000.1, -28.33
    grid = np.zeros((10, 8), np.uint8)
    grid[5, 3] = 1                               # its left face lies on the line x = x0 + 3*s
    grid[1, 3] = 1
    g = GridRaycaster(OccupancyMap(grid, s, origin=(x0, y0)))
    px = x0 + 3 * s
    assert math.floor((px - x0) / s) == 2        # the rounding this is about
    zero, one = np.array([0.0]), np.array([1.0])
    # exactly along the line (cos = 0; angle pi/2 has cos 6e-17 and drifts into column 3)
    assert g.cast_fan(px, y0 + 2.5 * s, 0.0, zero, one, 5.0)[0] == pytest.approx(0.25, abs=1e-9)   # was 0.75
    assert g.cast(px, y0 + 1.5 * s, np.array([math.pi]), 5.0)[0] == 0.0          # touches (1, 3): was 0.3


@pytest.mark.parametrize("origin, cell", [((1000.1, -28.33), 0.1), ((0.0, 0.0), 0.05), ((3.3, -1e3), 1.7)])
def test_backends_agree_from_starts_on_grid_lines_and_corners(origin, cell):
    # In a sweep of such starts on 7 maps, 38,727 of the 283,396 rays from the starts the fix
    # changed disagreed with pymunk (whose boxes have the same float corners x0 + c*s) before
    # the start cell was made consistent with the walk's boundaries, 18 after (grazing)
    m = OccupancyMap(generate_map("clutter", seed=1, shape=(20, 24), density=0.3).grid, cell, origin=origin)
    world = World(m, robot_radius=0.2 * cell)
    grid, pm = GridRaycaster(m), PymunkRaycaster(world.space, world.lidar_filter)
    rng = np.random.default_rng(3)
    c, r = rng.integers(0, 25, 150), rng.integers(0, 21, 150)
    x, y = origin[0] + c * cell, origin[1] + r * cell
    starts = np.concatenate([np.column_stack([x, origin[1] + rng.random(150) * 20 * cell]),
                             np.column_stack([origin[0] + rng.random(150) * 24 * cell, y]),
                             np.column_stack([x, y])])
    poses = np.column_stack([starts, rng.uniform(-math.pi, math.pi, starts.shape[0])])
    rel = LidarSpec(bins=90).ray_angles()                     # no ray along a grid line
    a, b = grid.cast_poses(poses, rel, 50.0 * cell), pm.cast_poses(poses, rel, 50.0 * cell)
    with np.errstate(invalid="ignore"):
        same = (np.isinf(a) & np.isinf(b)) | (np.abs(a - b) <= 1e-6)
    assert same.all(), f"{(~same).sum()} rays differ, e.g. {a[~same][:3]} vs {b[~same][:3]}"


def test_ray_exactly_through_a_corner_touches_both_side_cells():
    d = math.sqrt(0.5)                                # (d, d): tx == ty to the last bit
    for occupied in ((0, 1), (1, 0), (1, 1)):
        grid = np.zeros((3, 3), np.uint8)
        grid[occupied] = 1
        got = GridRaycaster(OccupancyMap(grid, 1.0)).cast_fan(0.5, 0.5, 0.0, np.array([d]), np.array([d]), 5.0)
        assert got[0] == pytest.approx(0.5 / d, abs=1e-12), occupied


def test_backends_agree_on_a_face_at_exactly_max_range_and_along_faces():
    m = builtin_map("paper-10x10")                   # 10 m cells, 10 m range
    cs, _ = casters(m)
    a = np.array([-math.pi / 2])
    assert cs["grid"].cast(15.0, 20.0, a, 10.0)[0] == cs["pymunk"].cast(15.0, 20.0, a, 10.0)[0] == 10.0
    g = np.zeros((5, 5), np.uint8)
    g[2, 2] = 1
    cs, _ = casters(OccupancyMap(g, 1.0))
    one = (np.array([1.0]), np.array([0.0]))        # exactly along +x
    for start, want in (((0.5, 3.0), 1.5), ((0.5, 2.0), 1.5), ((3.0, 2.5), 0.0), ((2.5, 3.0), 0.0)):
        for name in ("grid", "pymunk"):
            assert cs[name].cast_fan(*start, 0.0, *one, 10.0)[0] == pytest.approx(want, abs=TOL), (name, start)


def test_a_ray_without_direction_returns_nothing_and_ends():
    # A zero or NaN direction stepped no cell: with max_range=inf the grid caster looped for
    # ever (nogil, no Ctrl-C), on a grid line it raised ZeroDivisionError; pymunk: no return.
    cs, _ = casters(builtin_map("paper-10x10"))
    # free; on a row line, on a column line; on a wall's face, on a wall's corner
    for start, touch in (((15.0, 15.0), False), ((15.0, 20.0), False), ((20.0, 15.0), False),
                         ((10.0, 15.0), True), ((20.0, 20.0), True)):
        for dx, dy in ((0.0, 0.0), (math.nan, math.nan), (math.nan, 0.0), (0.0, math.nan)):
            for max_range in (math.inf, 10.0):
                got = cs["grid"].cast_fan(*start, 0.0, np.array([dx]), np.array([dy]), max_range)[0]
                assert got == (0.0 if touch else math.inf), (start, dx, dy, max_range)
                if dx == dy == 0.0:     # pymunk's query along a NaN segment misses even a touch
                    assert cs["pymunk"].cast_fan(*start, 0.0, np.array([dx]), np.array([dy]), max_range)[0] == got


@pytest.mark.parametrize("backend", ["grid", "pymunk"])
def test_cast_poses_of_no_pose_is_an_empty_batch(backend):
    # pymunk's np.stack of no scan raised "need at least one array to stack"
    cs, _ = casters(room_map())
    for poses in (np.zeros((0, 3)), np.zeros((0, 3), np.float32)):
        got = cs[backend].cast_poses(poses, np.array([0.0, 1.0]), 5.0)
        assert got.shape == (0, 2) and got.dtype == np.float64


def test_backends_agree_on_float32_ray_directions():
    # pymunk rotated float32 cosines/sines in float32 (NumPy 2 keeps a Python float's product
    # with a float32 array float32), the grid caster in float64: 5e-5 m apart on paper-10x10
    m = builtin_map("paper-10x10")
    cs, world = casters(m)
    rel = LidarSpec().ray_angles()
    c32, s32 = np.cos(rel).astype(np.float32), np.sin(rel).astype(np.float32)
    rng = np.random.default_rng(0)
    for _ in range(5):
        x, y, th = world.sample_pose(rng)
        a = cs["grid"].cast_fan(x, y, th, c32, s32, 200.0)
        b = cs["pymunk"].cast_fan(x, y, th, c32, s32, 200.0)
        np.testing.assert_array_equal(np.isfinite(a), np.isfinite(b))
        np.testing.assert_allclose(a[np.isfinite(a)], b[np.isfinite(a)], atol=TOL, rtol=0)


def test_pymunk_caster_with_unlimited_range():
    m = builtin_map("paper-10x10")
    cs, _ = casters(m)
    angles = np.array([0.0, 0.3, math.pi / 2, 2.0])
    want = cs["grid"].cast(15.0, 15.0, angles, math.inf)
    assert np.isfinite(want).all()
    np.testing.assert_allclose(cs["pymunk"].cast(15.0, 15.0, angles, math.inf), want, atol=TOL, rtol=0)
    with pytest.raises(ValueError, match="max_range"):
        cs["pymunk"].cast(15.0, 15.0, angles, math.nan)


@pytest.mark.parametrize("backend", ["grid", "pymunk"])
def test_both_casters_refuse_a_nan_or_negative_range_and_a_non_finite_pose(backend):
    # The grid caster took max_range=NaN as unlimited (65 m on paper-10x10) and -1 as "nothing
    # in range", and a NaN position as one inside a wall (0 m) where pymunk saw nothing (inf).
    cs, _ = casters(builtin_map("paper-10x10"))
    c = cs[backend]
    one = (np.array([1.0]), np.array([0.0]))
    for bad in (math.nan, -1.0):
        with pytest.raises(ValueError, match="max_range must be a number of metres >= 0"):
            c.cast(15.0, 15.0, np.array([0.0]), bad)
        with pytest.raises(ValueError, match="max_range must be a number of metres >= 0"):
            c.cast_fan(15.0, 15.0, 0.0, *one, bad)
        with pytest.raises(ValueError, match="max_range must be a number of metres >= 0"):
            c.cast_poses(np.array([[15.0, 15.0, 0.0]]), np.array([0.0]), bad)
    for x, y, th in ((math.nan, 15.0, 0.0), (15.0, math.inf, 0.0), (15.0, 15.0, math.nan)):
        with pytest.raises(ValueError, match="finite"):
            c.cast_fan(x, y, th, *one, 10.0)
        with pytest.raises(ValueError, match="finite"):
            c.cast_poses(np.array([[x, y, th]]), np.array([0.0]), 10.0)
    with pytest.raises(ValueError, match="finite"):
        c.cast(math.nan, 15.0, np.array([0.0]), 10.0)
    assert c.cast(15.0, 20.0, np.array([-math.pi / 2]), 10.0)[0] == 10.0             # still casts


@pytest.mark.parametrize("backend", ["grid", "pymunk"])
def test_both_casters_take_the_same_angles(backend):
    # A scalar angle cast one ray on the grid and raised IndexError in pymunk; 2-D angles gave
    # a numba TypingError / a TypeError about sequences; NaN and inf angles a silent "no
    # return" (on the grid, at max_range=inf, a walk that never ended).
    c = casters(room_map())[0][backend]
    pose = np.array([[0.3, 2.2, 0.4]])
    np.testing.assert_array_equal(c.cast(0.3, 2.2, 0.5, 5.0), c.cast(0.3, 2.2, np.array([0.5]), 5.0))
    np.testing.assert_array_equal(c.cast(0.3, 2.2, [0.5, 1], 5.0), c.cast(0.3, 2.2, np.array([0.5, 1.0]), 5.0))
    np.testing.assert_array_equal(c.cast_poses(pose, 0.1, 5.0), c.cast_poses(pose, np.array([0.1]), 5.0))
    for bad in (np.zeros((2, 2)), np.array([0.1, math.nan]), np.array([math.inf]), np.array([-math.inf, 0.0])):
        for call in (lambda a: c.cast(0.3, 2.2, a, 5.0), lambda a: c.cast_poses(pose, a, math.inf)):
            with pytest.raises(ValueError, match="angles must be (a 1-D array of|finite) radians"):
                call(bad)
    with pytest.raises(TypeError, match="angles must be a numeric"):
        c.cast(0.3, 2.2, ["0.5"], 5.0)


# ---------------------------------------------------------------------- scan_from_points
class TestScanFromPoints:
    def test_angle_plus_minus_pi_goes_to_bin_zero(self):
        for pt in ([-2.0, 0.0], [-2.0, -0.0]):  # atan2 gives +pi and -pi
            scan = scan_from_points(np.array([pt]))
            assert scan[0] == pytest.approx(2.0)
            assert (scan[1:] == -1).all()

    def test_cardinal_directions(self):
        spec = LidarSpec(max_range=10.0)
        pts = np.array([[3.0, 0.0],          # straight ahead: bin 360 (starts at 0 rad)
                        [3.0, -1e-9],        # a hair to the right: bin 359
                        [0.0, 2.0],          # left (+y): bin 540
                        [0.0, -2.5]])        # right: bin 180
        scan = scan_from_points(pts, spec)
        assert scan[360] == pytest.approx(3.0) and scan[359] == pytest.approx(3.0)
        assert scan[540] == pytest.approx(2.0) and scan[180] == pytest.approx(2.5)
        assert np.count_nonzero(scan != -1) == 4

    def test_bin_edges(self):
        spec = LidarSpec(bins=8, max_range=10.0)  # 45 degree bins, bin 4 = [0, 45)
        d = 2 * math.pi / 8
        for k in range(8):
            a = -math.pi + (k + 0.5) * d
            scan = scan_from_points([[math.cos(a), math.sin(a)]], spec)
            assert np.flatnonzero(scan != -1).tolist() == [k]
        scan = scan_from_points([[math.cos(0.999 * d), math.sin(0.999 * d)]], spec)
        assert np.flatnonzero(scan != -1).tolist() == [4]
        scan = scan_from_points([[math.cos(1.001 * d), math.sin(1.001 * d)]], spec)
        assert np.flatnonzero(scan != -1).tolist() == [5]

    def test_mean_of_points_in_a_bin(self):
        spec = LidarSpec(bins=720, max_range=10.0)
        centre = spec.bin_centers()[100]
        q = spec.bin_width / 4
        angles = [centre - q, centre, centre + q]
        ranges = [1.0, 2.0, 4.5]
        pts = [[r * math.cos(a), r * math.sin(a)] for r, a in zip(ranges, angles)]
        pts.append([7.0 * math.cos(centre + spec.bin_width), 7.0 * math.sin(centre + spec.bin_width)])
        scan = scan_from_points(np.array(pts), spec)
        assert scan[100] == pytest.approx(7.5 / 3, abs=1e-6)
        assert scan[101] == pytest.approx(7.0, abs=1e-6)
        assert np.count_nonzero(scan != -1) == 2

    @pytest.mark.parametrize("empty", [np.zeros((0, 2)), [], np.zeros(0)])
    def test_empty_cloud_is_all_minus_one(self, empty):
        scan = scan_from_points(empty, LidarSpec(bins=90))
        assert scan.shape == (90,) and scan.dtype == np.float32 and (scan == -1).all()

    def test_range_limits(self):
        spec = LidarSpec(bins=4, max_range=10.0, min_range=0.5)
        scan = scan_from_points([[10.5, 0.0],    # beyond max range: dropped
                                 [0.0, 10.0],    # exactly max range: kept
                                 [-0.2, 0.0],    # below min range: dropped
                                 [0.0, -3.0]], spec)
        # bins: 0 = [-pi, -pi/2), 1 = [-pi/2, 0), 2 = [0, pi/2), 3 = [pi/2, pi)
        np.testing.assert_array_equal(scan, np.array([-1, 3.0, -1, 10.0], np.float32))
        # out-of-range points do not enter the mean of the in-range ones
        scan = scan_from_points([[20.0, 0.0], [2.0, 0.0], [4.0, 0.0], [0.1, 0.0]], spec)
        np.testing.assert_array_equal(scan, np.array([-1, -1, 3.0, -1], np.float32))

    def test_spec_as_dict_and_default(self):
        assert scan_from_points([[1.0, 0.0]]).shape == (720,)
        assert scan_from_points([[1.0, 0.0]], {"bins": 36}).shape == (36,)

    @pytest.mark.parametrize("bad", [np.zeros((5, 3)), np.zeros(4), np.zeros((2, 2, 2)),
                                     np.zeros((0, 3)), [[1.0, 2.0, 3.0]]])
    def test_bad_shape(self, bad):
        with pytest.raises(ValueError, match="shape"):
            scan_from_points(bad)

    @pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
    def test_non_finite(self, bad):
        with pytest.raises(ValueError, match="NaN or inf"):
            scan_from_points(np.array([[1.0, 0.0], [bad, 1.0]]))

    @pytest.mark.parametrize("bad", [np.array([[1 + 1j, 1.0]]), [["1", "1"]], [[1.0, 1.0], [1.0]],
                                     {1: 2}, None, [[b"1", b"1"]]])
    def test_non_numeric_points_are_type_errors(self, bad):
        # complex lost its imaginary part, text was parsed, ragged/dict gave numpy's messages
        with pytest.raises(TypeError, match=r"points_xy must be a numeric \(n, 2\) array"):
            scan_from_points(bad)

    def test_bin_scan_refuses_unequal_lengths_and_non_finite_angles(self):
        # The compiled binning trusted its indices: unequal lengths read past the index array
        # (a segfault for more ranges than angles, stray bins for fewer), and bin_of gave a
        # NaN or infinite angle the index -2**63, which the kernel wrote out of bounds.
        spec = LidarSpec(bins=8)
        with pytest.raises(ValueError, match="same length"):
            bin_scan(np.ones(1), np.array([0.1, 0.2, 2.0]), spec)
        with pytest.raises(ValueError, match="same length"):
            bin_scan(np.ones(3), 0.5, spec)
        with pytest.raises(ValueError, match="same length"):
            bin_scan(np.ones((2, 2)), np.zeros((2, 2)), spec)
        for bad in (math.nan, math.inf, -math.inf):
            with pytest.raises(ValueError, match="finite"):
                spec.bin_of(np.array([0.1, bad]))
            with pytest.raises(ValueError, match="finite"):
                bin_scan(np.ones(2), np.array([0.1, bad]), spec)
        np.testing.assert_array_equal(bin_scan([1.0, 2.0, np.nan], [0.1, 0.2, 3.0], spec),
                                      np.array([-1, -1, -1, -1, 1.5, -1, -1, -1], np.float32))

    def test_points_as_a_tensor_that_requires_grad(self):
        torch = pytest.importorskip("torch")
        pts = [[3.0, 0.0], [0.0, 2.0]]
        want = scan_from_points(np.array(pts))
        np.testing.assert_array_equal(scan_from_points(torch.tensor(pts, requires_grad=True)), want)
        np.testing.assert_array_equal(scan_from_points(torch.tensor(pts)), want)

    @pytest.mark.parametrize("rays", [100, 2000, 721])
    @pytest.mark.parametrize("raycaster", ["grid", "pymunk"])
    def test_sensor_with_other_ray_count_equals_binned_points(self, rays, raycaster):
        m = room_map(box=True)
        cs, _ = casters(m)
        spec = LidarSpec(bins=720, rays=rays, max_range=4.0)
        sensor = LidarSensor(spec, cs[raycaster])
        pose = POSES[0]
        ranges, rel = sensor.ranges(pose)
        ok = np.isfinite(ranges)
        pts = np.column_stack([ranges[ok] * np.cos(rel[ok]), ranges[ok] * np.sin(rel[ok])])
        from_points = scan_from_points(pts, spec)
        scan = sensor.scan(pose)
        np.testing.assert_array_equal(scan == -1, from_points == -1)
        np.testing.assert_allclose(scan, from_points, atol=1e-6, rtol=0)
        assert (scan == -1).any() and (scan > 0).any()
        if rays < 720:
            assert np.count_nonzero(scan != -1) <= rays

    def test_noisy_sensor_equals_binned_points(self):
        m = room_map(box=True)
        sensor = LidarSensor(LidarSpec(rays=1500, max_range=5.0, noise_std=0.02, dropout=0.1,
                                       angle_jitter=0.003), GridRaycaster(m))
        ranges, rel = sensor.ranges(POSES[1], np.random.default_rng(3))
        ok = np.isfinite(ranges)
        pts = np.column_stack([ranges[ok] * np.cos(rel[ok]), ranges[ok] * np.sin(rel[ok])])
        # negative noisy ranges flip the point through the origin: keep only positive ones
        pts = pts[ranges[ok] >= 0]
        scan = sensor.scan(POSES[1], np.random.default_rng(3))
        np.testing.assert_allclose(scan, scan_from_points(pts, sensor.spec), atol=1e-6, rtol=0)


# ---------------------------------------------------------------------- LidarSpec
class TestLidarSpec:
    def test_defaults_are_the_paper(self):
        spec = LidarSpec()
        assert (spec.bins, spec.rays, spec.max_range, spec.min_range) == (720, None, 10.0, 0.0)
        assert (spec.noise_std, spec.dropout, spec.angle_jitter) == (0.0, 0.0, 0.0)
        assert spec.is_exact and spec.n_rays == 720
        assert spec.bin_width == pytest.approx(math.pi / 360)
        assert not LidarSpec(noise_std=0.1).is_exact and not LidarSpec(rays=10).is_exact
        # one ray per bin, given explicitly: the same angles as the bin centres
        assert LidarSpec(rays=720).is_exact
        np.testing.assert_array_equal(LidarSpec(rays=720).ray_angles(), spec.bin_centers())

    def test_bin_helpers(self):
        spec = LidarSpec(bins=720)
        np.testing.assert_array_equal(spec.bin_of(spec.bin_centers()), np.arange(720))
        assert spec.bin_of(np.array([-math.pi, math.pi, 0.0, -1e-12]))[:4].tolist() == [0, 0, 360, 359]
        assert spec.bin_of(np.array([3 * math.pi + 1e-9]))[0] == 0  # wraps
        np.testing.assert_allclose(spec.bin_centers()[[0, 360]],
                                   [-math.pi + math.pi / 720, math.pi / 720])
        np.testing.assert_allclose(LidarSpec(rays=4).ray_angles(),
                                   [-3 * math.pi / 4, -math.pi / 4, math.pi / 4, 3 * math.pi / 4])

    @pytest.mark.parametrize("kwargs, match", [
        (dict(bins=0), "bins"), (dict(bins=-3), "bins"), (dict(bins=1.5), "bins"),
        (dict(bins=True), "bins"), (dict(bins="720"), "bins"),
        (dict(rays=0), "rays"), (dict(rays=2.5), "rays"),
        (dict(max_range=0.0), "max_range"), (dict(max_range=-1.0), "max_range"),
        (dict(max_range=math.nan), "max_range"), (dict(max_range=math.inf), "max_range"),
        (dict(max_range=1e100), "max_range.*float32"),    # finite, but no float32 scan holds it
        (dict(min_range=-0.1), "min_range"), (dict(min_range=10.0), "min_range"),
        (dict(min_range=12.0, max_range=10.0), "min_range"),
        (dict(noise_std=-0.01), "noise_std"), (dict(noise_std=math.nan), "noise_std"),
        (dict(dropout=-0.1), "dropout"), (dict(dropout=1.01), "dropout"),
        (dict(angle_jitter=-1.0), "angle_jitter"), (dict(angle_jitter=math.inf), "angle_jitter"),
    ])
    def test_invalid_values(self, kwargs, match):
        with pytest.raises(ValueError, match=match):
            LidarSpec(**kwargs)

    @pytest.mark.parametrize("field", ["max_range", "noise_std", "dropout"])
    def test_non_numeric(self, field):
        with pytest.raises(TypeError, match=field):
            LidarSpec(**{field: "lots"})

    @pytest.mark.parametrize("kwargs, field", [
        (dict(max_range=True), "max_range"), (dict(max_range="10"), "max_range"),
        (dict(max_range=" 5 "), "max_range"), (dict(angle_jitter=b"1"), "angle_jitter"),
        (dict(noise_std=False), "noise_std"), (dict(dropout=True), "dropout"),
        (dict(min_range="0"), "min_range"), (dict(max_range=None), "max_range"),
        (dict(max_range=[10.0]), "max_range"), (dict(max_range=10 + 0j), "max_range"),
    ])
    def test_bools_and_text_are_not_numbers(self, kwargs, field):
        # max_range=True was a 1 m LiDAR; "10", " 5 " and b"1" were parsed
        with pytest.raises(TypeError, match=f"LidarSpec.{field} must be a number, got"):
            LidarSpec(**kwargs)

    def test_numpy_numbers_are_numbers(self):
        spec = LidarSpec(max_range=np.float32(5.0), min_range=np.array(0.5), noise_std=np.float64(0.1),
                         dropout=np.int64(0), angle_jitter=np.array(0))
        assert (spec.max_range, spec.min_range, spec.noise_std, spec.dropout, spec.angle_jitter) == \
            (5.0, 0.5, 0.1, 0.0, 0.0)
        assert all(type(getattr(spec, f)) is float
                   for f in ("max_range", "min_range", "noise_std", "dropout", "angle_jitter"))

    def test_dict_round_trip_and_coerce(self):
        spec = LidarSpec(bins=90, rays=200, max_range=4.0, noise_std=0.1)
        assert LidarSpec.from_dict(spec.to_dict()) == spec
        assert LidarSpec.coerce(spec) is spec
        assert LidarSpec.coerce(None) == LidarSpec()
        assert LidarSpec.coerce({"bins": 90}).bins == 90
        with pytest.raises(ValueError, match="unknown LidarSpec field"):
            LidarSpec.from_dict({"bins": 90, "beams": 3})
        with pytest.raises(TypeError, match="LidarSpec"):
            LidarSpec.coerce(720)


# ---------------------------------------------------------------------- noise
class TestNoise:
    @pytest.mark.parametrize("kwargs", [dict(noise_std=0.01), dict(dropout=0.2),
                                        dict(angle_jitter=0.01)])
    def test_noisy_spec_needs_a_seeded_rng_and_is_reproducible(self, kwargs):
        sensor = LidarSensor(LidarSpec(max_range=20.0, **kwargs), GridRaycaster(room_map(True)))
        pose = POSES[0]
        with pytest.raises(ValueError, match="rng"):
            sensor.scan(pose)
        a = sensor.scan(pose, np.random.default_rng(11))
        b = sensor.scan(pose, np.random.default_rng(11))
        c = sensor.scan(pose, np.random.default_rng(12))
        np.testing.assert_array_equal(a, b)
        assert not np.array_equal(a, c)
        exact = LidarSensor(LidarSpec(max_range=20.0), GridRaycaster(room_map(True))).scan(pose)
        assert not np.array_equal(a, exact)

    def test_range_noise_statistics(self):
        sensor = LidarSensor(LidarSpec(max_range=20.0, noise_std=0.01), GridRaycaster(room_map()))
        x, y, th = POSES[0]
        exact = analytic(x, y, th + sensor.spec.bin_centers())
        resid = sensor.scan((x, y, th), np.random.default_rng(5)).astype(np.float64) - exact
        assert abs(resid.mean()) < 4 * 0.01 / math.sqrt(720)
        assert 0.85 * 0.01 < resid.std() < 1.15 * 0.01

    def test_dropout_statistics(self):
        m = room_map()
        sensor = LidarSensor(LidarSpec(max_range=20.0, dropout=0.25), GridRaycaster(m))
        scan = sensor.scan(POSES[0], np.random.default_rng(6))
        frac = np.mean(scan == -1)
        assert 0.25 - 0.07 < frac < 0.25 + 0.07
        x, y, th = POSES[0]
        exact = analytic(x, y, th + sensor.spec.bin_centers())
        kept = scan != -1
        np.testing.assert_allclose(scan[kept], exact[kept], atol=TOL)  # survivors are exact
        all_gone = LidarSensor(LidarSpec(max_range=20.0, dropout=1.0), GridRaycaster(m))
        assert (all_gone.scan(POSES[0], np.random.default_rng(0)) == -1).all()

    def test_angle_jitter_moves_rays(self):
        sensor = LidarSensor(LidarSpec(max_range=20.0, angle_jitter=0.02), GridRaycaster(room_map()))
        ranges, rel = sensor.ranges(POSES[0], np.random.default_rng(8))
        nominal = sensor.spec.ray_angles()
        assert 0.015 < np.std(rel - nominal) < 0.025
        x, y, th = POSES[0]
        np.testing.assert_allclose(ranges, analytic(x, y, th + rel), atol=TOL)  # exact at jittered angle


def test_range_noise_acts_before_the_range_limit():
    """A wall at d returns with probability Phi((max_range - d) / noise_std), the censored
    Gaussian the beam model assumes: also when d is just beyond max_range (the sensor cast
    only to max_range, so a wall 0.1 sigma past it never returned)."""
    m = room_map()
    x, y, th = POSES[0]
    R, sig, n = 3.5, 0.2, 400
    spec = LidarSpec(max_range=R, noise_std=sig)
    true = GridRaycaster(m).cast(x, y, th + spec.bin_centers(), math.inf)
    beyond = (true > R) & (true < R + 2 * sig)
    within = (true <= R) & (true > R - 2 * sig)
    assert beyond.sum() > 20 and within.sum() > 20
    sensor = LidarSensor(spec, GridRaycaster(m))
    rng = np.random.default_rng(21)
    got = np.stack([sensor.scan((x, y, th), rng) != -1 for _ in range(n)])
    p = np.array([0.5 * math.erfc((d - R) / (sig * math.sqrt(2.0))) for d in true])
    for sel in (beyond, within):
        want, se = n * p[sel].sum(), math.sqrt(n * (p[sel] * (1 - p[sel])).sum())
        assert abs(got[:, sel].sum() - want) < 4 * se, (got[:, sel].sum(), want, se)
    np.testing.assert_array_equal(got[:, true > R + 8 * sig], False)
    assert spec.cast_range == R + 8 * sig and LidarSpec(max_range=R).cast_range == R


def test_ray_bins_are_exact_and_edge_rays_go_to_the_upper_bin():
    from fractions import Fraction

    for rays, bins in ((None, 720), (360, 720), (1000, 1000), (7, 3), (720, 100), (3, 8), (100, 1000)):
        spec = LidarSpec(rays=rays, bins=bins)
        n = spec.n_rays
        want = [int(Fraction(2 * k + 1, 2 * n) * bins) for k in range(n)]    # floor of the exact position
        np.testing.assert_array_equal(spec.ray_bins(), want)
    spec = LidarSpec()
    np.testing.assert_array_equal(spec.ray_bins(), spec.bin_of(spec.ray_angles()))   # no ray on an edge


def test_half_as_many_rays_as_bins_fill_every_other_bin():
    # The float binning put 36 of 360 edge rays in the lower bin: gaps of 1, 2 or 3 bins.
    m = builtin_map("paper-10x10")
    sensor = LidarSensor(LidarSpec(rays=360, bins=720, max_range=200.0), GridRaycaster(m))
    scan = sensor.scan((55.0, 45.0, 0.3))
    filled = np.flatnonzero(scan >= 0)
    np.testing.assert_array_equal(filled, np.arange(1, 720, 2))


def test_a_sensor_takes_a_dict_spec_and_refuses_a_seed_for_its_generator():
    from beliefloc_gym.lidar import GridRaycaster
    from beliefloc_gym.lidar.sensor import LidarSensor

    m = builtin_map("paper-10x10")
    sensor = LidarSensor({"bins": 90, "noise_std": 0.1}, GridRaycaster(m))      # was an AttributeError
    assert sensor.spec == LidarSpec(bins=90, noise_std=0.1)
    pose = (55.0, 55.0, 0.3)
    with pytest.raises(TypeError, match="rng must be a numpy Generator.*got int"):
        sensor.scan(pose, 0)
    a = sensor.scan(pose, np.random.default_rng(0))
    np.testing.assert_array_equal(a, sensor.scan(pose, np.random.default_rng(0)))
    assert sensor.scan(pose, np.random.RandomState(0)).shape == (90,)      # RandomState still works
