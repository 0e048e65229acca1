"""The pymunk world: merged wall rectangles, kidnapping, collisions, odometry."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from beliefloc_gym import OccupancyMap, OdometryNoise, World, builtin_map, generate_map
from beliefloc_gym.world import _clear_box, merge_rectangles, relative_motion, wrap_angle, wrap_angles


def clearance(m: OccupancyMap, x: float, y: float) -> float:
    """Distance from (x, y) to the nearest occupied cell or the outside of the grid,
    computed independently of the World (brute force over all occupied cells)."""
    x0, y0 = m.origin
    s = m.cell_size
    h, w = m.shape
    rows, cols = np.nonzero(m.grid)
    xa, ya = x0 + cols * s, y0 + rows * s
    dx = np.maximum.reduce([xa - x, np.zeros_like(xa), x - (xa + s)])
    dy = np.maximum.reduce([ya - y, np.zeros_like(ya), y - (ya + s)])
    d_cells = np.sqrt(dx**2 + dy**2).min() if rows.size else math.inf
    d_out = min(x - x0, x0 + w * s - x, y - y0, y0 + h * s - y)
    return float(min(d_cells, d_out))


# ---------------------------------------------------------------------- rectangles
def _check_cover(grid: np.ndarray) -> list[tuple[int, int, int, int]]:
    rects = merge_rectangles(grid)
    count = np.zeros(grid.shape, dtype=np.int64)
    h, w = grid.shape
    for r0, r1, c0, c1 in rects:
        assert 0 <= r0 < r1 <= h and 0 <= c0 < c1 <= w, (r0, r1, c0, c1)
        count[r0:r1, c0:c1] += 1
    # every occupied cell covered exactly once, no free cell covered
    np.testing.assert_array_equal(count, grid.astype(np.int64))
    return rects


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), h=st.integers(1, 25), w=st.integers(1, 25),
       density=st.floats(0.0, 1.0))
def test_merge_rectangles_covers_occupied_cells_exactly(seed, h, w, density):
    grid = (np.random.default_rng(seed).random((h, w)) < density).astype(np.uint8)
    _check_cover(grid)


@pytest.mark.parametrize("kind, kwargs", [("rooms", {}), ("clutter", {}), ("maze", {})])
def test_merge_rectangles_on_generated_maps(kind, kwargs):
    for seed in range(5):
        m = generate_map(kind, seed=seed, **kwargs)
        rects = _check_cover(m.grid)
        assert len(rects) < int(m.grid.sum())  # merging actually merges


def test_merge_rectangles_known_shapes():
    room = np.ones((7, 9), dtype=np.uint8)
    room[1:-1, 1:-1] = 0
    assert len(_check_cover(room)) == 4
    block = np.ones((5, 6), dtype=np.uint8)
    assert merge_rectangles(block) == [(0, 5, 0, 6)]
    assert merge_rectangles(np.zeros((3, 3))) == []


def test_world_adds_one_shape_per_rectangle_not_per_cell():
    m = builtin_map("paper-50x50")
    w = World(m, robot_radius=0.3)
    assert w.n_wall_shapes == len(merge_rectangles(m.grid)) + 4  # + 4 outer walls
    assert w.n_wall_shapes < int(m.grid.sum()) // 2


# ---------------------------------------------------------------------- kidnapping
@pytest.mark.parametrize("name, radius", [
    ("paper-10x10", 2.0), ("maze", 0.3), ("clutter", 0.45), ("lse-arena", 0.02),
])
def test_sample_pose_is_collision_free_in_a_free_cell(name, radius):
    if name == "maze":
        m = generate_map("maze", seed=1, cells=(6, 6))
    elif name == "clutter":
        m = generate_map("clutter", seed=2, shape=(14, 14), density=0.3)
    else:
        m = builtin_map(name)
    w = World(m, robot_radius=radius)
    rng = np.random.default_rng(0)
    poses = np.array([w.sample_pose(rng) for _ in range(1500)])
    for x, y, th in poses:
        assert m.is_free_point(x, y)
        assert w.feasible[m.cell_of(x, y)]
        assert clearance(m, x, y) >= radius - 1e-9
        assert -math.pi < th <= math.pi
    assert poses[:, 2].min() < -3.0 and poses[:, 2].max() > 3.0


def test_kidnap_covers_every_feasible_cell_and_is_seeded():
    m = builtin_map("paper-10x10")
    w = World(m, robot_radius=2.0)
    assert w.feasible.sum() == m.n_free  # 2 m robot fits in every 10 m free cell
    rng = np.random.default_rng(1)
    cells = {m.cell_of(*w.kidnap(rng)[:2]) for _ in range(3000)}
    assert cells == {tuple(rc) for rc in np.argwhere(m.free_mask)}
    a = [World(m, 2.0).sample_pose(np.random.default_rng(9)) for _ in range(2)]
    assert a[0] == a[1]
    p = w.kidnap(np.random.default_rng(4))
    assert w.pose == pytest.approx(p)


def test_feasible_cells_exclude_cells_too_tight_for_the_robot():
    # a 1-cell corridor next to walls: a robot wider than the corridor fits nowhere
    g = np.ones((5, 7), dtype=np.uint8)
    g[2, 1:6] = 0
    m = OccupancyMap(g, cell_size=1.0)
    assert World(m, robot_radius=0.45).feasible.sum() == 5
    with pytest.raises(ValueError, match="fits in no free cell"):
        World(m, robot_radius=0.55)
    # exactly as wide as the corridor: it only touches both walls on the centre line, a
    # set random poses never hit (reset hung forever)
    with pytest.raises(ValueError, match="fits in no free cell"):
        World(m, robot_radius=0.5)
    # a hair narrower: poses exist but are a sliver 2e-7 m wide. "cell" finds them, each cell
    # equally often; "area" draws over whole cells and gives up with a clear error
    w = World(m, robot_radius=0.5 - 1e-7)
    rng = np.random.default_rng(0)
    poses = np.array([w.sample_pose(rng) for _ in range(2000)])
    assert not any(w.collides(x, y) for x, y, _ in poses)
    assert np.abs(poses[:, 1] - 2.5).max() <= 1e-7
    per_cell = np.bincount(np.floor(poses[:, 0]).astype(int), minlength=6)[1:]
    assert np.abs(per_cell - 400).max() < 80                     # 4 sigma
    end = poses[poses[:, 0] < 2.0, 0]                             # the end cell's sliver: x in [1.5, 2]
    assert end.min() > 1.5 - 1e-9 and abs(np.mean(end) - 1.75) < 0.02
    with pytest.raises(ValueError, match="barely fits"):
        World(m, robot_radius=0.5 - 1e-7, pose_density="area").sample_pose(np.random.default_rng(0))
    assert World(m, robot_radius=0.4999).sample_pose(np.random.default_rng(0)) is not None


def test_cell_density_draws_cells_with_little_room_as_often_as_the_others():
    # A one-cell pocket off a 4 x 4 room: a robot of radius 0.49 cell fits in a 0.51 x 0.02
    # strip of it, so 64 uniform tries in the cell all miss about half the time. Giving up on
    # the cell then drew the pocket about half as often as the room's cells.
    g = np.ones((7, 8), np.uint8)
    g[1:5, 1:5] = 0
    g[2, 5] = 0
    m = OccupancyMap(g, 1.0)
    w = World(m, 0.49)
    assert w.feasible.sum() == 17
    rng = np.random.default_rng(1)
    poses = np.array([w.sample_pose(rng) for _ in range(34_000)])      # 2,000 per cell
    assert not any(w.collides(x, y) for x, y, _ in poses)
    cells = m.cells_of(poses[:, :2])
    counts = np.zeros(m.shape)
    np.add.at(counts, (cells[:, 0], cells[:, 1]), 1)
    assert np.abs(counts[w.feasible] - 2000).max() < 4 * np.sqrt(2000)
    # and uniform over the pocket's clear strip, x in [5, 5.51], y in [2.49, 2.51]
    pocket = poses[(cells[:, 0] == 2) & (cells[:, 1] == 5)]
    assert pocket[:, 0].max() <= 5.51 + 1e-12 and np.abs(pocket[:, 1] - 2.5).max() <= 0.01 + 1e-12
    assert abs(np.mean(pocket[:, 0]) - 5.255) < 0.015 and abs(np.mean(pocket[:, 1]) - 2.5) < 0.0006


def test_cell_density_finds_the_room_that_corners_leave_beside_a_roomy_map():
    # A 4 x 4 pocket with its corner cells occupied holds a robot of radius sqrt(2) - 1e-3
    # cells only within ~1e-3 of its centre, the corner its four middle cells share: corner
    # cells bound the disc diagonally, so _clear_box narrows each middle cell only to
    # 0.59 x 0.59 cell, of which ~1e-6 is clear (a hit or none in 128,000 draws). Beside a
    # room where the robot fits widely, "cell" raised "barely fits" for most draws of the
    # pocket (the code before b67addd gave up on the cell: 0 of these 2,720 poses in it).
    g = np.ones((12, 18), np.uint8)
    g[1:11, 1:11] = 0
    g[2:6, 12:16] = 0
    g[2, 12] = g[2, 15] = g[5, 12] = g[5, 15] = 1
    m = OccupancyMap(g, 1.0)
    w = World(m, np.sqrt(2) - 1e-3)
    pocket = w.feasible.copy()
    pocket[:, :12] = False
    assert np.argwhere(pocket).tolist() == [[3, 13], [3, 14], [4, 13], [4, 14]]
    n_cells = int(w.feasible.sum())
    rng = np.random.default_rng(0)
    poses = np.array([w.sample_pose(rng) for _ in range(40 * n_cells)])     # 40 per cell
    assert not any(w.collides(x, y) for x, y, _ in poses)
    in_pocket = poses[poses[:, 0] > 12.0]
    assert abs(len(in_pocket) - 160) < 4 * np.sqrt(160)
    assert np.abs(in_pocket[:, :2] - (14.0, 4.0)).max() < 1.5e-3
    # uniform over the pocket's clear speck, which is symmetric about (14, 4)
    assert np.abs(in_pocket[:, :2].mean(axis=0) - (14.0, 4.0)).max() < 3e-4
    # the narrowed boxes hold every clear point of the cell, at each size
    rng = np.random.default_rng(1)
    for r, c, corner in [(3, 13, (14.0, 4.0)), (4, 14, (14.0, 4.0))]:
        (u0, u1), (v0, v1) = _clear_box(m.grid, r, c, w.robot_radius)
        boxes, du, dv = [(u0, v0)], u1 - u0, v1 - v0
        # clear points of the speck, by rejection in the square of side 1.5e-3 at the corner
        pts = np.array(corner) + (rng.random((200_000, 2)) - 0.5) * 3e-3
        pts = pts[(np.floor(pts[:, 0]) == c) & (np.floor(pts[:, 1]) == r)]
        pts = pts[[not w.collides(x, y) for x, y in pts]]
        assert len(pts) > 20
        for _ in range(12):
            boxes, du, dv = w._narrowed(r, c, boxes, du, dv)
            b = np.array(boxes)
            fu, fv = pts[:, 0] - c, pts[:, 1] - r
            inside = ((fu[:, None] >= b[:, 0]) & (fu[:, None] <= b[:, 0] + du)
                      & (fv[:, None] >= b[:, 1]) & (fv[:, None] <= b[:, 1] + dv)).any(axis=1)
            assert inside.all(), (r, c, du)
        assert du < 1e-3 and len(boxes) < 100     # and they narrow to the speck


@pytest.mark.parametrize("radius", [0.2, 0.45, 0.7, 1.4])
def test_clear_box_holds_every_clear_point_of_its_cell(radius):
    m = generate_map("clutter", seed=3, shape=(12, 12), density=0.3)
    w = World(m, radius)
    t = (np.arange(60) + 0.5) / 60
    for r, c in zip(*np.nonzero(w.feasible)):
        (u0, u1), (v0, v1) = _clear_box(m.grid, r, c, radius / m.cell_size)
        u, v = np.meshgrid(t, t)
        clear = np.array([not w.collides(m.origin[0] + (c + a) * m.cell_size, m.origin[1] + (r + b) * m.cell_size)
                          for a, b in zip(u.ravel(), v.ravel())])
        inside = (u.ravel() >= u0) & (u.ravel() <= u1) & (v.ravel() >= v0) & (v.ravel() <= v1)
        assert not (clear & ~inside).any(), (r, c)
        if radius < 0.5:            # narrower than a cell: the cell less a strip per occupied side
            g = np.pad(m.grid != 0, 1, constant_values=True)
            rho = radius / m.cell_size
            want = (rho * g[r + 1, c], 1 - rho * g[r + 1, c + 2]), (rho * g[r, c + 1], 1 - rho * g[r + 2, c + 1])
            np.testing.assert_allclose([[u0, u1], [v0, v1]], want, atol=1e-12, err_msg=str((r, c)))


def test_a_robot_as_wide_as_a_room_fits_at_its_centre():
    g = np.ones((4, 4), np.uint8)
    g[1:3, 1:3] = 0                                  # 2 x 2 m room: its centre is a cell corner
    w = World(OccupancyMap(g, 1.0), robot_radius=0.95)
    assert w.feasible[1:3, 1:3].all()
    x, y, _ = w.sample_pose(np.random.default_rng(0))
    assert abs(x - 2.0) < 0.05 and abs(y - 2.0) < 0.05 and not w.collides(x, y)


@pytest.mark.parametrize("pose", [(1e20, 1e20, 0.0), (-1e300, 5.0, 0.0), (5.0, 1e300, 0.0), (120.5, 15.0, 0.0)])
def test_poses_far_outside_the_map_are_refused(pose):
    w = World(builtin_map("paper-10x10"), robot_radius=2.0)
    assert w.collides(pose[0], pose[1]) and not w.placeable(pose[0], pose[1])
    with pytest.raises(ValueError, match="not collision-free"):
        w.set_pose(pose)          # a wrapped integer cell index let it through before


def test_world_argument_errors():
    m = builtin_map("paper-10x10")
    for bad in (0.0, -1.0, math.nan):
        with pytest.raises(ValueError, match="robot_radius"):
            World(m, robot_radius=bad)
    with pytest.raises(ValueError, match="OdometryNoise"):
        OdometryNoise(trans_per_m=-0.1)
    w = World(m, robot_radius=2.0)
    with pytest.raises(ValueError, match="collision-free"):
        w.set_pose((5.0, 5.0, 0.0))  # cell (0, 0) is a border wall
    with pytest.raises(ValueError, match="finite"):
        w.set_pose((math.nan, 15.0, 0.0))
    with pytest.raises(TypeError, match="robot_radius must be a number"):
        World(m, robot_radius=True)
    rng = np.random.default_rng(0)
    w.kidnap(rng)
    before = w.pose
    for call, match in ((lambda: w.move(math.nan, 1.0, rng), "turn must be a finite number"),
                        (lambda: w.move(0.0, math.inf, rng), "distance must be a finite number"),
                        (lambda: w.drive(1.0, math.nan, 1.0, rng), "omega must be a finite number"),
                        (lambda: w.drive(1.0, 0.0, -1.0, rng), "duration must be a finite number of seconds >= 0"),
                        (lambda: w.move("1", 1.0, rng), "turn must be a number"),
                        # substeps=0 divided the duration by zero (after turning the robot)
                        (lambda: w.move(1.0, 1.0, rng, substeps=0), "substeps must be an integer >= 1"),
                        (lambda: w.drive(0.0, 1.0, 1.0, rng, substeps=-3), "substeps must be an integer >= 1"),
                        (lambda: w.drive(1.0, 0.0, 1.0, rng, substeps=2.5), "substeps must be an integer"),
                        # 5e9 physics substeps: an hours-long hang (after turning the robot)
                        (lambda: w.move(1.0, 1e9, rng), r"needs 5e\+09 physics substeps .* move in shorter steps"),
                        (lambda: w.drive(1e6, 0.0, 1e3, rng), r"a motion of 1e\+09 m needs"),
                        # the cap held only for the substeps a distance needs, not for ones asked for
                        (lambda: w.move(0.0, 1.0, rng, substeps=10**9), "substeps must be at most 1,000,000")):
        with pytest.raises((ValueError, TypeError), match=match):
            call()
    assert w.pose == before                          # a refused command moves nothing


@pytest.mark.parametrize("radius", [60.01, 1e6, 1e9, 1e300])
def test_a_robot_wider_than_the_map_is_refused_at_once(radius):
    # _collides visits (2 radius / cell size)^2 cells: 1e9 m ran for minutes before
    with pytest.raises(ValueError, match=r"fits in no free cell of 'paper-10x10': it is wider than "
                                         r"the map \(120 x 120 m\)"):
        World(builtin_map("paper-10x10"), robot_radius=radius)
    corridor = OccupancyMap(np.zeros((3, 50), np.uint8), 1.0, name="corridor")     # 50 x 3 m
    with pytest.raises(ValueError, match=r"wider than the map \(50 x 3 m\)"):
        World(corridor, robot_radius=1.6)
    assert World(corridor, robot_radius=1.4).feasible[1, 2:-2].all()
    with pytest.raises(ValueError, match=r"fits in no free cell of 'corridor' \(cell size"):
        World(corridor, robot_radius=1.5)           # as wide as the map: the per-cell check decides


@pytest.mark.parametrize("pose", ["220", b"220", ("22", "22", "0"), {22.0, 23.0, 0.0},
                                  {22.0: 1.0, 23.0: 2.0, 0.0: 3.0}, (22.0, 23.0), [[22.0, 23.0, 0.0]],
                                  (22.0, 23.0, 0.0, 1.0), None, (22.0, 23.0, 1j)])
def test_set_pose_refuses_anything_but_three_numbers(pose):
    w = World(builtin_map("paper-10x10"), robot_radius=2.0)
    w.set_pose((15.0, 15.0, 0.0))
    with pytest.raises(ValueError, match=r"pose must be \(x, y, theta\), three real numbers"):
        w.set_pose(pose)             # "220" was taken as the pose (2, 2, 0)
    assert w.pose == (15.0, 15.0, 0.0)
    w.set_pose(np.array([16.0, 17.0, 0.5], np.float32))
    assert w.pose == pytest.approx((16.0, 17.0, 0.5))
    w.set_pose([np.int64(15), 16, np.float64(-1.0)])
    assert w.pose == pytest.approx((15.0, 16.0, -1.0))


def test_wrap_angle():
    assert wrap_angle(math.pi) == pytest.approx(math.pi)
    assert wrap_angle(-math.pi) == pytest.approx(math.pi)
    assert wrap_angle(3 * math.pi) == pytest.approx(math.pi)
    assert wrap_angle(0.0) == 0.0
    for a in np.random.default_rng(0).uniform(-50, 50, 1000):
        b = wrap_angle(a)
        assert -math.pi < b <= math.pi
        assert math.isclose(math.cos(a), math.cos(b), abs_tol=1e-9)
        assert math.isclose(math.sin(a), math.sin(b), abs_tol=1e-9)


def test_wrap_angles_is_wrap_angle_elementwise_to_the_bit():
    rng = np.random.default_rng(3)
    edges = [0.0, -0.0, math.pi, -math.pi, 2 * math.pi, -2 * math.pi, 3 * math.pi, math.pi / 2, 1e-300, -1e-300,
             np.nextafter(math.pi, 0), np.nextafter(-math.pi, 0), 1e6, -1e6]
    a = np.concatenate([edges, rng.normal(0.0, 10.0, 2000), 0.2 + np.arange(4) * math.pi / 2])
    got = wrap_angles(a)
    want = np.array([wrap_angle(float(v)) for v in a])
    assert got.tobytes() == want.tobytes()
    assert wrap_angles(a.reshape(2, -1)).shape == (2, a.size // 2)


# ---------------------------------------------------------------------- motion
TOL_PEN = 0.01  # the physics may leave contacts overlapping by at most 1% of the radius


def test_driving_into_walls_never_passes_through_them():
    m = builtin_map("paper-10x10")
    r = 2.0
    w = World(m, robot_radius=r, odometry_noise=OdometryNoise(0, 0, 0))
    rng = np.random.default_rng(3)
    w.kidnap(rng)
    for _ in range(400):  # aggressive: long straight drives, mostly into walls
        w.move(rng.uniform(-math.pi, math.pi), rng.uniform(5.0, 40.0), rng)
        x, y, _ = w.pose
        assert m.is_free_point(x, y)
        assert clearance(m, x, y) >= r * (1 - TOL_PEN)


def test_thin_wall_stops_the_robot():
    g = np.ones((6, 11), dtype=np.uint8)
    g[1:-1, 1:-1] = 0
    g[1:-1, 5] = 1  # a one-cell wall splitting the room in two
    m = OccupancyMap(g, cell_size=1.0)
    w = World(m, robot_radius=0.3, odometry_noise=OdometryNoise(0, 0, 0))
    rng = np.random.default_rng(0)
    for speed in (5.0, 20.0, 200.0):
        w.set_pose((2.0, 3.0, 0.0))
        odom = w.move(0.0, speed, rng)
        x, y, th = w.pose
        assert x == pytest.approx(5.0 - 0.3, abs=0.3 * TOL_PEN), speed  # resting on the wall face
        assert y == pytest.approx(3.0, abs=1e-6) and th == pytest.approx(0.0, abs=1e-12)
        assert odom[0] == pytest.approx(x - 2.0, abs=1e-5)


def test_move_in_free_space_is_exact():
    g = np.ones((12, 12), dtype=np.uint8)
    g[1:-1, 1:-1] = 0
    m = OccupancyMap(g, cell_size=1.0)
    w = World(m, robot_radius=0.2, odometry_noise=OdometryNoise(0, 0, 0))
    rng = np.random.default_rng(0)
    w.set_pose((3.0, 3.0, 0.3))
    odom = w.move(0.5, 2.0, rng)
    x, y, th = w.pose
    assert th == pytest.approx(0.8, abs=1e-12)
    assert (x, y) == pytest.approx((3.0 + 2.0 * math.cos(0.8), 3.0 + 2.0 * math.sin(0.8)), abs=1e-6)
    # in the previous robot frame (heading 0.3) the motion is 2 m at +0.5 rad
    np.testing.assert_allclose(odom, [2.0 * math.cos(0.5), 2.0 * math.sin(0.5), 0.5], atol=1e-5)
    odom = w.move(-math.pi / 2, 0.0, rng)  # turn in place
    np.testing.assert_allclose(odom, [0.0, 0.0, -math.pi / 2], atol=1e-6)
    assert w.pose[:2] == pytest.approx((x, y), abs=1e-9)


def test_a_teleported_robot_forgets_its_last_contact():
    """After driving into a wall, set_pose + move must equal the same move of a fresh
    world (it kept Chipmunk's bias velocity and went up to 4.6 cm farther)."""
    m = OccupancyMap(np.zeros((2, 7), np.uint8), cell_size=0.3)
    noise = OdometryNoise(0, 0, 0)
    fresh, used = World(m, 0.06, odometry_noise=noise), World(m, 0.06, odometry_noise=noise)
    used.set_pose((0.5, 0.45, math.pi / 2))
    used.move(0.0, 0.5, np.random.default_rng(0))               # into the top wall
    for w in (fresh, used):
        w.set_pose((1.2, 0.3, 0.1))
    rng_a, rng_b = np.random.default_rng(1), np.random.default_rng(1)
    for turn, dist in ((0.0, 0.4), (1.0, 0.7), (-2.0, 0.5)):
        np.testing.assert_array_equal(fresh.move(turn, dist, rng_a), used.move(turn, dist, rng_b))
        assert fresh.pose == used.pose


def _hand_relative(p0, p1):
    """World displacement rotated by -theta0 (written out, not the package's helper)."""
    wx, wy = p1[0] - p0[0], p1[1] - p0[1]
    c, s = math.cos(p0[2]), math.sin(p0[2])
    d = (p1[2] - p0[2] + math.pi) % (2 * math.pi) - math.pi
    return np.array([c * wx + s * wy, -s * wx + c * wy, d])


def test_relative_motion():
    rng = np.random.default_rng(2)
    for _ in range(200):
        p0 = (*rng.uniform(-10, 10, 2), rng.uniform(-math.pi, math.pi))
        p1 = (*rng.uniform(-10, 10, 2), rng.uniform(-math.pi, math.pi))
        got = np.array(relative_motion(p0, p1))
        ref = _hand_relative(p0, p1)
        np.testing.assert_allclose(got[:2], ref[:2], atol=1e-12)
        assert math.isclose(math.cos(got[2]), math.cos(ref[2]), abs_tol=1e-12)
        # composing p0 with the relative motion gives p1 back
        c, s = math.cos(p0[2]), math.sin(p0[2])
        assert p0[0] + c * got[0] - s * got[1] == pytest.approx(p1[0], abs=1e-9)
        assert p0[1] + s * got[0] + c * got[1] == pytest.approx(p1[1], abs=1e-9)


@pytest.mark.parametrize("mapname", ["paper-10x10", "maze"])
def test_random_walk_stays_out_of_walls_and_odometry_is_exact_without_noise(mapname):
    m = builtin_map(mapname) if mapname != "maze" else generate_map("maze", seed=5, cells=(5, 5))
    env = gym.make("GridLidarLoc-v0", map=m, motion="random_walk",
                   odometry_noise=OdometryNoise(0.0, 0.0, 0.0)).unwrapped
    obs, info = env.reset(seed=4)
    r = env.world.robot_radius
    prev = info["pose"]
    belief = np.ones(m.shape)
    travelled = 0.0
    for _ in range(400):
        obs, _, _, _, info = env.step(belief)
        x, y, th = info["pose"]
        assert m.is_free_point(x, y)
        assert clearance(m, x, y) >= r * (1 - TOL_PEN)
        expected = _hand_relative(prev, info["pose"])
        np.testing.assert_allclose(obs["odometry"][:2], expected[:2], atol=2e-5)
        assert abs(wrap_angle(float(obs["odometry"][2]) - expected[2])) < 2e-5
        travelled += math.hypot(*expected[:2])
        prev = info["pose"]
    assert travelled > 400 * 0.2 * env.step_length  # it really moves


def test_odometry_noise_is_seeded_and_scales_with_motion():
    m = builtin_map("paper-10x10")
    w = World(m, robot_radius=2.0, odometry_noise=OdometryNoise(0.1, 0.1, 0.05))
    p0, p1 = (15.0, 15.0, 0.2), (18.0, 16.0, 0.7)
    a = w.noisy_odometry(p0, p1, np.random.default_rng(1))
    b = w.noisy_odometry(p0, p1, np.random.default_rng(1))
    c = w.noisy_odometry(p0, p1, np.random.default_rng(2))
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)
    true = np.array(relative_motion(p0, p1))
    samples = np.array([w.noisy_odometry(p0, p1, np.random.default_rng(s)) for s in range(400)])
    dist = math.hypot(3.0, 1.0)
    np.testing.assert_allclose(samples.mean(axis=0), true, atol=4 * 0.1 * dist / math.sqrt(400) + 1e-3)
    assert samples[:, 0].std() == pytest.approx(0.1 * dist, rel=0.15)
    assert samples[:, 2].std() == pytest.approx(0.1 * 0.5 + 0.05 * dist, rel=0.15)
    # no motion -> no noise
    np.testing.assert_array_equal(w.noisy_odometry(p0, p0, np.random.default_rng(0)), np.zeros(3))


def test_noisy_random_walk_is_reproducible():
    def run(seed):
        env = gym.make("GridLidarLoc-v0", motion="random_walk",
                       odometry_noise={"trans_per_m": 0.1, "rot_per_rad": 0.1, "rot_per_m": 0.02})
        env.reset(seed=seed)
        out = [env.step(np.ones((12, 12)))[0]["odometry"] for _ in range(15)]
        env.close()
        return np.array(out)

    a, b, c = run(3), run(3), run(4)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)


@pytest.mark.slow
def test_long_random_drives_on_many_maps_stay_out_of_walls():
    """Stress version of the collision checks (about 20 s): 24,000 drives of up to 20
    radii in random directions on maps with narrow corridors and big open rooms."""
    cases = [(builtin_map("paper-10x10"), 2.0), (builtin_map("paper-10x10"), 4.5),
             (generate_map("maze", seed=1, cells=(6, 6)), 0.45),
             (generate_map("clutter", seed=2, shape=(20, 20), density=0.3), 0.3),
             (builtin_map("paper-50x50"), 0.4), (builtin_map("lse-arena"), 0.02)]
    for m, r in cases:
        for seed in range(4):
            w = World(m, robot_radius=r, odometry_noise=OdometryNoise(0, 0, 0))
            rng = np.random.default_rng(seed)
            w.kidnap(rng)
            for _ in range(1000):
                w.move(rng.uniform(-math.pi, math.pi), rng.uniform(0.0, 20.0 * r), rng)
                x, y, _ = w.pose
                assert m.is_free_point(x, y)
                assert clearance(m, x, y) >= r * (1 - TOL_PEN)


@pytest.mark.parametrize("v, omega, duration", [(1.0, 0.5, 2.0), (1.0, 1.5, 2.0), (2.0, -1.0, 3.0), (0.5, 3.0, 1.0)])
def test_drive_follows_the_unicycle_arc(v, omega, duration):
    # The heading at the start of each substep drove the chord's first-order error: 1-3 % off
    # the arc (v=1, omega=1.5, 2 s: x 0.124 against 0.094 m).
    from beliefloc_gym.world import OdometryNoise, relative_motion

    w = World(OccupancyMap(np.zeros((40, 40), np.uint8), 1.0), 0.3, OdometryNoise(0, 0, 0))
    w.set_pose((20.0, 20.0, 0.3))
    start = w.pose
    end, odo = w.drive(v, omega, duration, np.random.default_rng(0))
    th = omega * duration
    exact = (v / omega * math.sin(th), v / omega * (1 - math.cos(th)), th)
    np.testing.assert_allclose(relative_motion(start, end), exact, atol=2e-3 * v * duration)
    np.testing.assert_allclose(odo, relative_motion(start, end), atol=1e-9)


def test_pose_density_area_is_uniform_over_the_clear_area_and_cell_over_the_cells():
    # The paper's data were uniform over the clear area (DESIGN §6); the env's default draws
    # each feasible cell equally often. They differ (TV 0.074 on paper-10x10, radius 2 m).
    m = builtin_map("paper-10x10")
    probe = World(m, 2.0)
    # each feasible cell's clear area, from a 40 x 40 lattice of points in it
    t = (np.arange(40) + 0.5) / 40
    area = np.zeros(m.shape)
    for r, c in zip(*np.nonzero(probe.feasible)):
        clear = [not probe.collides(m.origin[0] + (c + u) * m.cell_size, m.origin[1] + (r + v) * m.cell_size)
                 for u in t for v in t]
        area[r, c] = np.mean(clear)
    want = {"area": area / area.sum(), "cell": probe.feasible / probe.feasible.sum()}
    assert 0.06 < 0.5 * np.abs(want["area"] - want["cell"]).sum() < 0.1
    for density in ("area", "cell"):
        w = World(m, 2.0, pose_density=density)
        rng = np.random.default_rng(11)
        poses = np.array([w.sample_pose(rng) for _ in range(120_000)])   # sampling TV about 0.01
        assert not any(w.collides(x, y) for x, y, _ in poses[:2000])
        cells = m.cells_of(poses[:, :2])
        got = np.zeros(m.shape)
        np.add.at(got, (cells[:, 0], cells[:, 1]), 1.0 / len(poses))
        assert 0.5 * np.abs(got - want[density]).sum() < 0.025, density
        other = want["cell" if density == "area" else "area"]
        assert 0.5 * np.abs(got - other).sum() > 0.05, density
    with pytest.raises(ValueError, match="pose_density must be one of"):
        World(m, 2.0, pose_density="volume")
