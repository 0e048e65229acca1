"""Exact twins (beliefloc_gym.evaluation.twins) against brute force and the ray caster."""

import math

import numpy as np
import pytest

from beliefloc_gym import LidarSpec, OccupancyMap
from beliefloc_gym.envs.passive import walk_escape
from beliefloc_gym.evaluation import trajectory_episode
from beliefloc_gym.evaluation.twins import (apply_twin, find_twins, patch_cells, steering_signature, twin_ratio,
                                            _max_block, _rotate_cells)
from beliefloc_gym.lidar import GridRaycaster, LidarSensor


def pillar_map() -> OccupancyMap:
    """A walled 14 x 14 box with a pillar every 4 cells: many exact twins at short range."""
    g = np.zeros((14, 14), dtype=np.uint8)
    g[0, :] = g[-1, :] = g[:, 0] = g[:, -1] = 1
    g[3::4, 3::4] = 1
    return OccupancyMap(g, cell_size=1.0, origin=(-2.0, 5.0))


POSES = np.array([[2.5, 10.4, 0.3], [3.1, 10.9, 0.7], [3.6, 11.2, 1.1]])   # world (x, y, θ)


SPEC = LidarSpec(bins=360, max_range=2.5)
WALK = (0.5, 0.2)                       # step_length, robot_radius (m): cells within 1.05 m must match


def brute_twins(m: OccupancyMap, poses: np.ndarray, spec: LidarSpec, walk) -> set:
    """All (r, row shift, col shift) under which every cell within one walk step keeps its
    occupancy and every scan stays the same, by loops over transforms, cells and poses."""
    h, w = m.shape
    s, (x0, y0) = m.cell_size, m.origin
    local = 1.5 * (walk[0] + walk[1])
    sensor = LidarSensor(spec, GridRaycaster(m))
    scans = [sensor.scan(tuple(p)) for p in poses]

    def occ(i, j):
        return 1 if not (0 <= i < h and 0 <= j < w) else int(m.grid[i, j])

    near = []
    for i in range(-h, 2 * h):
        for j in range(-w, 2 * w):
            for x, y, _ in poses:
                u, v = (x - x0) / s, (y - y0) / s
                if math.hypot(max(j - u, 0.0, u - (j + 1)), max(i - v, 0.0, v - (i + 1))) <= local / s + 1e-9:
                    near.append((i, j))
                    break
    start = m.cell_of(poses[0, 0], poses[0, 1])
    out = set()
    for r in range(4):
        def rot(i, j):
            for _ in range(r):
                i, j = j, -i - 1
            return i, j
        for tr in range(-3 * h, 3 * h):
            for tc in range(-3 * w, 3 * w):
                si, sj = rot(*start)
                if occ(si + tr, sj + tc) != 0:
                    continue
                if not all(occ(i, j) == occ(rot(i, j)[0] + tr, rot(i, j)[1] + tc) for i, j in near):
                    continue
                moved = apply_twin(m, poses, (r, tr, tc))
                if all(np.array_equal(sensor.scan(tuple(p)), sc) for p, sc in zip(moved, scans)):
                    out.add((r, tr, tc))
    return out


def test_patch_cells_match_the_distance_definition():
    m = pillar_map()
    cells = {tuple(c) for c in patch_cells(m, POSES[:, :2], 2.5)}
    s, (x0, y0) = m.cell_size, m.origin
    want = set()
    for i in range(-5, 20):
        for j in range(-5, 20):
            for x, y, _ in POSES:
                u, v = (x - x0) / s, (y - y0) / s
                if math.hypot(max(j - u, 0, u - j - 1), max(i - v, 0, v - i - 1)) <= 2.5:
                    want.add((i, j))
    assert cells == want


def test_find_twins_matches_brute_force():
    m = pillar_map()
    for n in (1, 3):
        got = {tuple(int(v) for v in t) for t in find_twins(m, POSES[:n], SPEC, WALK)}
        assert got == brute_twins(m, POSES[:n], SPEC, WALK)
        assert (0, 0, 0) in got and len(got) > 1


def test_cells_behind_walls_do_not_matter_but_jitter_makes_every_cell_count():
    # A wall 1.5 m north of the robot with a cell behind it (2.5 m away, within range) only on
    # the left: the rays cannot reach it, so 6 cells to the right is still a twin; with random
    # ray angles every cell in range must match, and it no longer is.
    g = np.zeros((9, 16), dtype=np.uint8)
    g[0, :] = g[-1, :] = g[:, 0] = g[:, -1] = 1
    g[4, :] = 1
    g[5, 4] = 1
    m = OccupancyMap(g, cell_size=1.0)
    poses = np.array([[4.5, 2.5, 0.1]])
    exact = {tuple(int(v) for v in t) for t in find_twins(m, poses, LidarSpec(bins=360, max_range=3.0), WALK)}
    assert (0, 0, 6) in exact
    jitter = {tuple(int(v) for v in t)
              for t in find_twins(m, poses, LidarSpec(bins=360, max_range=3.0, angle_jitter=0.01), WALK)}
    assert jitter <= exact and (0, 0, 6) not in jitter and (0, 0, 0) in jitter

    def twins(**spec):
        spec = LidarSpec(**{"bins": 360, "max_range": 3.0, **spec})
        return {tuple(int(v) for v in t) for t in find_twins(m, poses, spec, WALK)}

    assert (0, 0, 6) in twins(noise_std=0.02, dropout=0.1)            # one ray per bin: noise on equal ranges
    assert (0, 0, 6) not in twins(rays=720, noise_std=0.02)           # equal bin means, unequal rays
    # The left wall, 3.5 m away, lies beyond max range 3.45 m but within the noise's reach
    # (8 sigma): noise brings it into range from this pose, never from the one 6 cells right.
    assert (0, 0, 6) in twins(max_range=3.45)
    assert (0, 0, 6) not in twins(max_range=3.45, noise_std=0.02)


def test_twins_see_exactly_the_same_scans():
    m = pillar_map()
    sensor = LidarSensor(SPEC, GridRaycaster(m))
    want = np.stack([sensor.scan(tuple(p)) for p in POSES])
    twins = find_twins(m, POSES, SPEC, WALK)
    assert len(twins) > 4
    for t in twins:
        moved = apply_twin(m, POSES, t)
        got = np.stack([sensor.scan(tuple(p)) for p in moved])
        np.testing.assert_allclose(got, want, atol=1e-9)
        cells = np.array([m.cell_of(x, y) for x, y, _ in moved])
        expect = _rotate_cells(np.array([m.cell_of(x, y) for x, y, _ in POSES]), int(t[0])) + t[1:]
        np.testing.assert_array_equal(cells, expect)


def test_twins_on_a_real_episode_see_the_same_scans():
    ep = trajectory_episode("paper-50x50", n=10, seed=10_001)
    twins = find_twins(ep.map, ep.poses, ep.spec, (ep.meta["step_length"], ep.meta["robot_radius"]))
    assert len(twins) > 1                                  # this walk has twins (77 at 10 scans)
    sensor = LidarSensor(ep.spec, GridRaycaster(ep.map))
    for t in twins[:: max(1, len(twins) // 8)]:
        got = np.stack([sensor.scan(tuple(p)) for p in apply_twin(ep.map, ep.poses, t)])
        np.testing.assert_array_equal(got, ep.scans)


def test_rotation_of_cells_is_a_quarter_turn_of_positions():
    m = OccupancyMap(np.zeros((4, 4), np.uint8), cell_size=0.5, origin=(1.0, -2.0))
    p = np.array([[1.3, -1.1, 0.2]])
    q = apply_twin(m, p, (1, 0, 0))[0]
    u, v = (1.3 - 1.0) / 0.5, (-1.1 + 2.0) / 0.5
    assert q[:2] == pytest.approx([1.0 - v * 0.5, -2.0 + u * 0.5])
    assert q[2] == pytest.approx(0.2 + math.pi / 2)
    assert np.array_equal(_rotate_cells(np.array([[1, 2]]), 4), [[1, 2]])
    assert np.array_equal(_rotate_cells(np.array([[1, 2]]), 1), [[2, -2]])
    # Per-row turns agree with turning one quarter at a time, and with the positions.
    rc = np.array([[1, 2], [-3, 5], [0, 0], [7, -1]])
    r = np.array([0, 1, 2, 3])
    step = rc.copy()
    for k in range(4):
        assert np.array_equal(_rotate_cells(rc[k:k + 1], r[k])[0], step[k])
        step = np.stack([step[:, 1], -step[:, 0] - 1], axis=1)
    centres = np.column_stack([1.0 + (rc[:, 1] + 0.5) * 0.5, -2.0 + (rc[:, 0] + 0.5) * 0.5, np.zeros(4)])
    moved = np.vstack([apply_twin(m, centres[k:k + 1], (r[k], 0, 0)) for k in range(4)])
    np.testing.assert_array_equal([m.cell_of(x, y) for x, y, _ in moved], _rotate_cells(rc, r))
    assert np.array_equal(apply_twin(m, p, (0, 0, 0)), p)            # the identity is bit-exact


def test_max_block_counts_a_three_by_three_window():
    assert _max_block(np.array([[0, 0], [1, 1], [2, 2], [9, 9]])) == 3   # the window centred on (1, 1)
    assert _max_block(np.array([[0, 0], [2, 2], [4, 4]])) == 2
    assert _max_block(np.array([[5, 5], [5, 5], [6, 4]])) == 3           # repeats count
    assert _max_block(np.array([[0, 0], [3, 0]])) == 1


def test_twin_ratio_is_a_share_and_grows_with_evidence():
    m = pillar_map()
    r = twin_ratio(m, POSES, SPEC, WALK)
    n1 = len(find_twins(m, POSES[:1], SPEC, WALK))
    assert r.shape == (3,) and np.all((r > 0) & (r <= 1))
    first = find_twins(m, POSES[:1], SPEC, WALK)
    cells = np.array([m.cell_of(*apply_twin(m, POSES[:1], t)[0, :2]) for t in first])
    assert r[0] == pytest.approx(_max_block(cells) / n1) and n1 == len(first)
    big = twin_ratio(m, POSES, LidarSpec(bins=360, max_range=100.0), WALK)   # sees the whole box
    assert big[-1] >= r[-1]
    with pytest.raises(ValueError, match="shape"):
        twin_ratio(m, POSES[:, :2], SPEC, WALK)
    with pytest.raises(ValueError, match="NaN"):
        twin_ratio(m, np.array([[np.nan, 0.0, 0.0]]), SPEC, WALK)
    with pytest.raises(TypeError, match="LidarSpec"):
        twin_ratio(m, POSES, 2.5, WALK)
    with pytest.raises(ValueError, match="walk"):
        twin_ratio(m, POSES, SPEC, (-1.0, 0.2))


def test_steering_signature_is_the_escape_rule():
    m = pillar_map()
    caster = GridRaycaster(m)
    pose = np.array([-0.4, 6.5, 0.0])                       # half a metre from the west wall
    sig = steering_signature(caster, pose, step_length=0.5, robot_radius=0.2, n=72)
    assert np.any(sig >= 0) and np.any(sig < 0)
    for j in np.flatnonzero(sig >= 0):
        h = 2 * math.pi * j / 72
        chosen, _ = walk_escape(caster, pose[0], pose[1], h)
        assert math.isclose(math.remainder(chosen - h - (sig[j] - 8) * math.pi / 8, 2 * math.pi), 0.0, abs_tol=1e-9)


def test_steering_only_removes_twins():
    ep = trajectory_episode("paper-50x50", n=12, seed=10_001)
    w = (ep.meta["step_length"], ep.meta["robot_radius"])
    plain = {tuple(t) for t in find_twins(ep.map, ep.poses, ep.spec, w)}
    walk = {tuple(t) for t in find_twins(ep.map, ep.poses, ep.spec, w, steering=True)}
    assert (0, 0, 0) in walk and walk <= plain


def test_a_twin_starts_in_a_cell_of_the_same_clear_area():
    # The env's "cell" pose density draws a cell, then a clear point in it: density
    # 1 / (the cell's clear area). A pillar diagonal to the start cell cuts a quarter disc
    # (pi r^2 / 4) off that area though it lies beyond the sensor's range and one walk step
    # from the pose (1.10 m > 1.05 m), so a start cell without one is no exact twin
    # (review H: it was counted, and on paper-10x10 such twins lowered the bound).
    from beliefloc_gym.world import clear_points

    g = np.zeros((14, 14), dtype=np.uint8)
    g[0, :] = g[-1, :] = g[:, 0] = g[:, -1] = 1
    g[6, 6] = g[3, 9] = 1                    # north-east diagonals of cells (5, 5) and (2, 8)
    m = OccupancyMap(g, cell_size=1.0)
    pose = np.array([[5.22, 5.22, 0.4]])    # in cell (5, 5), 1.10 m from the pillar's corner
    spec = LidarSpec(bins=360, max_range=0.3)
    got = {tuple(int(v) for v in t) for t in find_twins(m, pose, spec, WALK)}
    assert (0, -3, 3) in got                  # cell (2, 8): a pillar at the same corner
    assert (0, -2, -2) not in got             # cell (3, 3): nothing at its corner
    walk = {tuple(int(v) for v in t) for t in find_twins(m, pose, spec, WALK, steering=True)}
    assert (0, 0, 0) in walk and walk <= got and (0, -2, -2) not in walk

    def clear_share(i, j, k=200):
        f = (np.arange(k) + 0.5) / k
        x, y = np.meshgrid(j + f, i + f)
        out = np.empty(x.size, dtype=bool)
        return clear_points(np.ascontiguousarray(g), 0.0, 0.0, 1.0, x.ravel(), y.ravel(), WALK[1], out).mean()

    assert clear_share(5, 5) == pytest.approx(1 - math.pi * 0.2 ** 2 / 4, abs=1e-4)
    assert clear_share(3, 3) == 1.0 and clear_share(2, 8) == pytest.approx(clear_share(5, 5), abs=1e-9)


def test_a_trajectory_must_start_in_a_free_cell():
    # From an occupied or outside cell no twin was left, not even the identity: twin_ratio
    # raised ZeroDivisionError and find_twins returned an empty (0, 3) array.
    m = pillar_map()
    for start, where in (([-1.5, 5.5], "occupied"), ([1.5, 8.5], "occupied"), ([-5.0, 5.5], "outside the 14x14")):
        poses = np.array([[*start, 0.0], *POSES[1:]])
        for fn in (twin_ratio, find_twins):
            with pytest.raises(ValueError, match=f"first pose.*{where}.*free cell"):
                fn(m, poses, SPEC, WALK)
    # Later poses are not the twins' anchor: the identity always remains.
    assert find_twins(m, POSES, SPEC, WALK).shape[0] >= 1


@pytest.mark.parametrize("walk", [(0.5,), "ab", None, (0.5, np.nan), (0.5, -0.1)])
def test_walk_must_be_two_non_negative_lengths(walk):
    with pytest.raises(ValueError, match=r"walk must be \(step_length, robot_radius\) in metres, >= 0"):
        twin_ratio(pillar_map(), POSES, SPEC, walk)
