"""Exact twins: an upper bound, set by the map's own symmetry, on how often *any*
localizer can be localized along a trajectory.

A grid map is built from whole cells, so a rotation by a multiple of 90° about the grid's
origin followed by a translation by whole cells,

    g(u, v, θ) = (R^r (u, v) + (t_c, t_r), θ + r π/2)      (u, v: position in cell units),

maps cells onto cells. Call ``g`` a *twin* of a random-walk trajectory ``p_1 .. p_n`` when

* the noiseless scan from ``g(p_i)`` equals the one from ``p_i``, bit for bit, for every i
  (cast on the grid, as the env's default ray caster does; the rays from ``g(p_i)`` are
  the images of those from ``p_i``; with range noise or
  dropout and one ray per bin the noise then acts on the same ranges, to float32
  precision), and
* the map reads the same (occupied / free, outside = occupied as for the ray caster) on
  every cell within one step of the walk (:func:`beliefloc_gym.envs.passive.walk_reach`:
  the longest step plus the clearance a blocked step keeps) of some ``p_i`` and on its image:
  the collision-resolved motion and the feasibility of the pose only look there; and
* the first pose's cell has the same clear area as its image: the env's pose density (a
  uniformly drawn feasible cell, then a uniform collision-free point in it, so density
  1 / clear area) depends on every cell within a robot radius of the whole cell, and a
  diagonal neighbour's corner can lie beyond one step of the pose and the sensor's range.

Then the scans have the same distribution from ``g(p_1 .. p_n)`` as from ``p_1 .. p_n``,
and so does the odometry (motion in the robot frame) under every rule of the walk that looks
no farther than that neighbourhood. A localizer whose sensor and motion models look no
farther (every filter in this package: a *local* localizer) cannot tell the twins apart: it
returns the same belief for all of them. Its most
probable cell is within one cell (the tolerance of
:func:`beliefloc_gym.evaluation.studies.localization_steps`) of at most ``m`` of the twins' cells,
where ``m`` is the largest number of twins in any 3 x 3 block, and the probability of
being localized at step ``n`` is at most ``E[m / |twins|]`` (averaged over episodes, as
twins are equally likely). :func:`twin_ratio` computes ``m / |twins|`` per step.

Only exact grid symmetries are counted; near-twins and continuous ambiguity (a robot that
sees one straight wall, or nothing) only lower the true limit, so the bound stays an
upper bound. With ``angle_jitter`` the rays are random, and with noise on several rays per
bin equal bin means do not make equal rays; then every cell within max range must match
instead of the scans (a stricter test, so still a bound). Range noise acts on the true
range before the sensor's range limits, so with it "within max range" and the noiseless
scans compared reach as far as the noisy sensor casts
(:attr:`~beliefloc_gym.lidar.LidarSpec.cast_range`, 8 sigma beyond max range), from 0.

One rule of the env looks beyond the sensor: a blocked random walk turns to the longest
of 16 rays cast *without* a range limit (:func:`beliefloc_gym.envs.passive.walk_escape`),
so the odometry does tell twins apart where the far walls differ, to a localizer that
models that rule (in one episode of paper-50x50, 58 twins at scan 10 were 1 with the
steering check: one escape turn made the recorded odometry e^-42 to e^-52 as likely from
the others as from the true path; review of stop 19). So without ``steering`` the bound
holds for local localizers only. With ``steering=True`` a twin must also make the same
escape choice at every pose of the trajectory, for every drawn heading on a 0.5° grid that
could be blocked (:func:`steering_signature`); that bound holds for any localizer.

Both bound the *expected* share of episodes localized (the mean over episodes estimates
it, standard error 0.031 at most at 200 episodes), not the share in one sample of episodes.
"""

from __future__ import annotations

import dataclasses
import math

import numba as nb
import numpy as np

from ..checks import real_vector
from ..envs.passive import ESCAPE_DIRECTIONS, walk_escape, walk_max_step, walk_reach
from ..lidar import GridRaycaster, LidarSensor, LidarSpec
from ..maps import OccupancyMap
from ..world import wrap_angles

__all__ = ["twin_ratio", "twin_cells", "block_share", "tie_keeper_distance", "find_twins", "patch_cells",
           "apply_twin", "steering_signature"]

#: Drawn headings per turn at which :func:`steering_signature` checks the escape rule.
STEERING_GRID = 720


def patch_cells(occupancy_map: OccupancyMap, xy: np.ndarray, radius: float) -> np.ndarray:
    """``(M, 2)`` (row, col) of the cells, inside the map or not, whose nearest point lies
    within ``radius`` (m) of one of the positions ``xy`` ``(N, 2)`` (world, metres)."""
    s = occupancy_map.cell_size
    x0, y0 = occupancy_map.origin
    uv = (np.asarray(xy, dtype=np.float64).reshape(-1, 2) - (x0, y0)) / s
    reach = radius / s + 1e-9
    k = int(math.ceil(reach)) + 1
    offs = np.arange(-k, k + 1)
    cells = []
    for u, v in uv:
        cols = math.floor(u) + offs
        rows = math.floor(v) + offs
        du = np.maximum(np.maximum(cols - u, 0.0), u - (cols + 1))
        dv = np.maximum(np.maximum(rows - v, 0.0), v - (rows + 1))
        near = du[None, :] ** 2 + dv[:, None] ** 2 <= reach ** 2
        rr, cc = np.nonzero(near)
        cells.append(np.stack([rows[rr], cols[cc]], axis=1))
    if not cells:
        return np.zeros((0, 2), dtype=np.int64)
    return np.unique(np.concatenate(cells), axis=0).astype(np.int64)


def _cell_neighbourhood(occupancy_map: OccupancyMap, cell: "tuple[int, int]", robot_radius: float) -> np.ndarray:
    """``(M, 2)`` (row, col) of the cells, inside the map or not, that come within
    ``robot_radius`` (m) of some point of ``cell``: all that its clear area depends on."""
    reach = float(robot_radius) / occupancy_map.cell_size + 1e-9
    k = int(math.ceil(reach)) + 1
    d = np.arange(-k, k + 1)
    gap = np.maximum(np.abs(d) - 1, 0).astype(np.float64)
    rr, cc = np.nonzero(gap[:, None] ** 2 + gap[None, :] ** 2 <= reach ** 2)
    return np.stack([cell[0] + d[rr], cell[1] + d[cc]], axis=1).astype(np.int64)


def _clear_areas(grid: np.ndarray, robot_radius_cells: float) -> "np.ndarray | None":
    """``(H, W)`` float: per cell, the share of it where a robot of radius
    ``robot_radius_cells`` (cell units) clears every occupied or outside cell
    (:meth:`beliefloc_gym.world.World.collides`), exact for a radius below half a cell
    (strips along occupied sides, quarter discs at occupied diagonal corners between free
    sides); None for a wider robot."""
    rho = float(robot_radius_cells)
    if not rho < 0.5:
        return None
    g = np.pad(np.asarray(grid, dtype=np.int64) != 0, 1, constant_values=True).astype(np.int64)
    c = g[1:-1, 1:-1]
    n, so = g[2:, 1:-1], g[:-2, 1:-1]          # row + 1 is north (higher y)
    e, w = g[1:-1, 2:], g[1:-1, :-2]
    corners = ((g[2:, 2:] & (1 - n) & (1 - e)) + (g[2:, :-2] & (1 - n) & (1 - w))
               + (g[:-2, 2:] & (1 - so) & (1 - e)) + (g[:-2, :-2] & (1 - so) & (1 - w)))
    area = (1.0 - rho * (e + w)) * (1.0 - rho * (n + so)) - corners * (math.pi * rho * rho / 4.0)
    return np.where(c == 0, area, 0.0)


#: (cos, sin) of r quarter turns, r = 0..3: exact, so rotated coordinates stay exact.
_QUARTER = np.array([[1, 0], [0, 1], [-1, 0], [0, -1]], dtype=np.int64)


def _rotate_cells(rc: np.ndarray, r: "int | np.ndarray") -> np.ndarray:
    """Cells (row, col) rotated by ``r`` (scalar or per row) quarter turns about the grid
    origin: the centre (u, v) = (col + 1/2, row + 1/2) goes to (c u - s v, s u + c v)."""
    rc = np.asarray(rc, dtype=np.int64).reshape(-1, 2)
    c, s = _QUARTER[np.asarray(r) % 4].T
    i, j = rc[:, 0], rc[:, 1]
    return np.stack([s * j + c * i + (s + c - 1) // 2, c * j - s * i + (c - s - 1) // 2], axis=1)


def _move(occupancy_map: OccupancyMap, poses: np.ndarray, r: np.ndarray, t_r: np.ndarray,
          t_c: np.ndarray) -> np.ndarray:
    """Poses ``(N, 3)`` (world x, y, θ) moved by the twins (r, t_r, t_c) (broadcast): turned
    by ``r`` quarter turns about the grid origin, then shifted by whole cells. The position
    changes by an exact offset, so the identity leaves a pose bit for bit unchanged."""
    s = occupancy_map.cell_size
    x0, y0 = occupancy_map.origin
    p = np.asarray(poses, dtype=np.float64).reshape(-1, 3)
    r = np.asarray(r) % 4
    c, sn = (v.astype(np.float64) for v in _QUARTER[r].T)
    u, v = (p[:, 0] - x0) / s, (p[:, 1] - y0) / s
    x = p[:, 0] + (c * u - sn * v - u + t_c) * s
    y = p[:, 1] + (sn * u + c * v - v + t_r) * s
    th = np.where(r == 0, p[:, 2], wrap_angles(p[:, 2] + r * (math.pi / 2)))
    return np.stack(np.broadcast_arrays(x, y, th), axis=1)


def apply_twin(occupancy_map: OccupancyMap, poses: np.ndarray,
               twin: "np.ndarray | tuple[int, int, int]") -> np.ndarray:
    """Poses ``(N, 3)`` (world x, y, θ) moved by ``twin`` = (r, row shift, col shift)."""
    r, t_r, t_c = (int(v) for v in twin)
    return _move(occupancy_map, poses, np.array([r]), np.array([t_r]), np.array([t_c]))


def steering_signature(caster: GridRaycaster, pose: np.ndarray, step_length: float,
                       robot_radius: float, n: int = STEERING_GRID) -> np.ndarray:
    """``(n,)`` int: for drawn headings ``θ + 2πj/n`` from ``pose`` (x, y, θ), ``-1`` where
    no step of the walk (:func:`walk_max_step`) can be blocked, else the index of the
    escape direction :func:`walk_escape` picks (relative to the drawn heading)."""
    x, y, th = (float(v) for v in pose)
    rel = 2.0 * math.pi * np.arange(n) / n
    free = caster.cast(x, y, th + rel, math.inf)
    out = np.full(n, -1, dtype=np.int64)
    step = 2.0 * math.pi / ESCAPE_DIRECTIONS
    for j in np.flatnonzero(free - robot_radius < walk_max_step(step_length)):
        h = th + rel[j]
        chosen, _ = walk_escape(caster, x, y, h)
        out[j] = int(round((chosen - h) / step + ESCAPE_DIRECTIONS / 2)) % ESCAPE_DIRECTIONS
    return out


@nb.njit(cache=True)
def _filter(grid, src, dst_r, rots, t_r, t_c, keep):
    """keep[k] &= map(src cells) == map(R^rots[k] src + t[k]) (outside = occupied)."""
    h, w = grid.shape
    n = src.shape[0]
    for k in range(rots.shape[0]):
        if not keep[k]:
            continue
        d = dst_r[rots[k]]
        for m in range(n):
            i, j = src[m, 0], src[m, 1]
            a = 1 if (i < 0 or i >= h or j < 0 or j >= w) else grid[i, j]
            ti, tj = d[m, 0] + t_r[k], d[m, 1] + t_c[k]
            b = 1 if (ti < 0 or ti >= h or tj < 0 or tj >= w) else grid[ti, tj]
            if a != b:
                keep[k] = False
                break
    return keep


class _Twins:
    """The surviving twins of a growing trajectory (add poses one by one)."""

    def __init__(self, occupancy_map: OccupancyMap, first_cell: tuple[int, int], spec: LidarSpec,
                 walk: tuple[float, float], steering: bool = False) -> None:
        self.map = occupancy_map
        self.step_length, self.robot_radius = (float(v) for v in walk)
        self.steering = bool(steering)
        self.caster = GridRaycaster(occupancy_map)
        self.spec = spec
        # The noiseless sensor: equal noiseless ranges give equally distributed noisy scans.
        # Range noise acts before the range limits, so with it the noiseless ranges count
        # from 0 out to the range the noisy sensor casts (LidarSpec.cast_range).
        noisy = spec.noise_std > 0.0 or spec.dropout > 0.0
        self.by_scan = spec.angle_jitter == 0.0 and not (noisy and spec.n_rays != spec.bins)
        limits = {} if spec.noise_std == 0.0 else {"min_range": 0.0, "max_range": spec.cast_range}
        self.sensor = LidarSensor(dataclasses.replace(spec, noise_std=0.0, dropout=0.0, **limits), self.caster)
        self.local = walk_reach(self.step_length, self.robot_radius)
        self.grid = np.ascontiguousarray(occupancy_map.grid, dtype=np.uint8)
        # Every quarter turn, shifted so that the first cell lands on a free cell.
        free = np.argwhere(self.grid == 0)
        self.rots = np.repeat(np.arange(4, dtype=np.int64), len(free))
        start = _rotate_cells(np.repeat(np.array([first_cell]), self.rots.size, axis=0), self.rots)
        self.t_r, self.t_c = (np.tile(free, (4, 1)) - start).T.copy()
        self.keep = np.ones(self.rots.size, dtype=np.bool_)
        self._seen: set[tuple[int, int]] = set()
        self._last: np.ndarray | None = None
        # The pose density of the first pose depends on its whole cell, not only on the
        # cells near the pose: "cell" draws a uniform collision-free point of the cell, so
        # its density is 1 / (the cell's clear area), which an occupied diagonal neighbour
        # far from the pose sets too (a quarter disc pi r^2 / 4 at the corner): a twin must
        # start in a cell of the same clear area (review H: on paper-10x10, whose 10 m
        # LiDAR need not see a diagonal neighbour's corner 10-14 m away, 9 of the 80 phases
        # of the first 40 tracking episodes had such twins). A robot of half a cell or
        # more: every cell within a radius of the cell must match.
        areas = _clear_areas(self.grid, self.robot_radius / occupancy_map.cell_size)
        if areas is None:
            self._match(_cell_neighbourhood(occupancy_map, first_cell, self.robot_radius))
        else:
            self.keep &= areas[tuple(np.tile(free, (4, 1)).T)] == areas[first_cell]

    def _match_cells(self, pose: np.ndarray, radius: float) -> None:
        self._match(patch_cells(self.map, pose[None, :2], radius))

    def _match(self, cells: np.ndarray) -> None:
        """Keep the twins under which the map reads the same on ``cells`` (row, col) and on
        their images (cells matched before are skipped)."""
        new = np.array([c for c in map(tuple, cells) if c not in self._seen], dtype=np.int64).reshape(-1, 2)
        self._seen.update(map(tuple, new))
        if new.size:
            dst = np.stack([_rotate_cells(new, r) for r in range(4)])     # (4, M, 2): per quarter turn
            _filter(self.grid, new, dst, self.rots, self.t_r, self.t_c, self.keep)

    def add(self, pose: np.ndarray) -> None:
        """The next pose (x, y, θ) of the trajectory."""
        pose = np.asarray(pose, dtype=np.float64)
        self._match_cells(pose, self.local if self.by_scan else max(self.local, self.spec.cast_range))
        if self.by_scan:
            self._match_scans(pose)
        if self.steering and self._last is not None:
            self._check_steering(self._last)
        self._last = pose

    def _moved(self, idx: np.ndarray, pose: np.ndarray) -> np.ndarray:
        """(len(idx), 3) ``pose`` under the twins ``idx``."""
        return _move(self.map, pose[None], self.rots[idx], self.t_r[idx], self.t_c[idx])

    def _match_scans(self, pose: np.ndarray) -> None:
        """Keep the twins whose noiseless scan equals the one from ``pose`` bit for bit; a
        few rays cast for all twins at once (equal scans need equal ranges there) spare
        most of them the full scan."""
        idx = np.flatnonzero(self.keep)
        if idx.size == 0:
            return
        moved = self._moved(idx, pose)
        probe = self.spec.ray_angles()[:: max(1, self.spec.n_rays // 16)]
        reach = self.sensor.spec.max_range
        own = self.caster.cast_poses(pose[None], probe, reach)
        got = self.caster.cast_poses(moved, probe, reach)
        with np.errstate(invalid="ignore"):
            near = np.all((got == own) | (np.abs(got - own) <= 1e-4), axis=1)
        self.keep[idx[~near]] = False
        scan = self.sensor.scan(tuple(pose))
        for k, p in zip(idx[near], moved[near]):
            if not np.array_equal(self.sensor.scan(tuple(p)), scan):
                self.keep[k] = False

    def _check_steering(self, prev: np.ndarray) -> None:
        """Drop twins that would have steered differently from ``prev`` (the step that led
        to the pose just added)."""
        own = steering_signature(self.caster, prev, self.step_length, self.robot_radius)
        if np.all(own < 0):
            return          # nothing within a step: the rule never looked beyond the local cells
        idx = np.flatnonzero(self.keep)
        for k, p in zip(idx, self._moved(idx, prev)):
            if not np.array_equal(steering_signature(self.caster, p, self.step_length, self.robot_radius), own):
                self.keep[k] = False

    def cells_of(self, x: float, y: float) -> np.ndarray:
        """(T, 2) cells of ``(x, y)`` under every surviving twin."""
        idx = np.flatnonzero(self.keep)
        cell = np.repeat(np.array([self.map.cell_of(x, y)], dtype=np.int64), idx.size, axis=0)
        return _rotate_cells(cell, self.rots[idx]) + np.stack([self.t_r[idx], self.t_c[idx]], axis=1)

    def transforms(self) -> np.ndarray:
        """(T, 3) surviving twins as (quarter turns, row shift, col shift)."""
        return np.stack([self.rots, self.t_r, self.t_c], axis=1)[self.keep]


def _max_block(cells: np.ndarray) -> int:
    """The largest number of ``cells`` (with repeats) in any 3 x 3 block."""
    if cells.size == 0:
        return 0
    lo = cells.min(axis=0) - 1
    hist = np.zeros(tuple(cells.max(axis=0) - lo + 2), dtype=np.int64)
    np.add.at(hist, (cells[:, 0] - lo[0], cells[:, 1] - lo[1]), 1)
    pad = np.pad(hist, 1)
    box = sum(pad[1 + a:pad.shape[0] - 1 + a, 1 + b:pad.shape[1] - 1 + b]
              for a in (-1, 0, 1) for b in (-1, 0, 1))
    return int(box.max())


def _start(occupancy_map: OccupancyMap, poses: np.ndarray, spec: LidarSpec, walk: tuple[float, float],
           steering: bool) -> tuple[np.ndarray, _Twins]:
    poses = np.asarray(poses, dtype=np.float64)
    if poses.ndim != 2 or poses.shape[1] != 3 or poses.shape[0] < 1:
        raise ValueError(f"poses must have shape (N, 3) with N >= 1, got {poses.shape}")
    if not np.all(np.isfinite(poses)):
        raise ValueError("poses contain NaN or inf")
    if not isinstance(spec, LidarSpec):
        raise TypeError(f"spec must be a LidarSpec, got {type(spec).__name__}")
    expected = "walk must be (step_length, robot_radius) in metres, >= 0"
    step, radius = real_vector(walk, 2, expected)      # (0.5,) was "not enough values to unpack"
    if step < 0 or radius < 0:
        raise ValueError(f"{expected}, got {walk!r}")
    cell = occupancy_map.cell_of(poses[0, 0], poses[0, 1])
    # The twins move the first cell onto free cells: from an occupied or outside one none was
    # left, not even the identity (twin_ratio divided by 0, find_twins returned no twin).
    if not occupancy_map.is_free(*cell):
        h, w = occupancy_map.shape
        where = "an occupied cell" if occupancy_map.in_bounds(*cell) else f"outside the {h}x{w} map"
        raise ValueError(f"the first pose ({poses[0, 0]:g}, {poses[0, 1]:g}) lies in cell {cell}, {where}: "
                         "a trajectory must start in a free cell")
    return poses, _Twins(occupancy_map, cell, spec, (step, radius), steering)


def twin_cells(occupancy_map: OccupancyMap, poses: np.ndarray, spec: LidarSpec, walk: tuple[float, float],
               steering: bool = False) -> list[np.ndarray]:
    """Per step ``n`` of the trajectory ``poses`` ``(N, 3)`` (world x, y, θ; the first is
    the start of a phase), the ``(T_n, 2)`` cells (row, col) of pose ``n`` under every exact
    twin of the trajectory so far, the true cell among them (the identity). ``spec``: the
    LiDAR; ``walk``: (step_length, robot_radius) m of the random walk; ``steering``: twins
    must make the walk's escape choices too."""
    poses, tw = _start(occupancy_map, poses, spec, walk, steering)
    out = []
    for pose in poses:
        tw.add(pose)
        out.append(tw.cells_of(pose[0], pose[1]))
    return out


def block_share(cells: np.ndarray) -> float:
    """``m / |twins|``: the largest share of the twins' ``cells`` ``(T, 2)`` that one cell's
    3 x 3 block holds."""
    return _max_block(cells) / cells.shape[0]


def tie_keeper_distance(cells: np.ndarray, true_cell: "tuple[int, int] | np.ndarray") -> int:
    """Chebyshev distance (cells) from ``true_cell`` to the farthest of the cells that hold
    the most of the twins' ``cells`` ``(T, 2)``: the argmax distance, ties counted at the
    farthest tied cell as :func:`beliefloc_gym.evaluation.studies.argmax_distance` does, of a
    localizer whose belief is uniform over the exact twins (it keeps every exact tie and
    is otherwise perfect)."""
    uniq, counts = np.unique(np.asarray(cells).reshape(-1, 2), axis=0, return_counts=True)
    top = uniq[counts == counts.max()]
    return int(np.abs(top - np.asarray(true_cell)).max())


def twin_ratio(occupancy_map: OccupancyMap, poses: np.ndarray, spec: LidarSpec, walk: tuple[float, float],
               steering: bool = False) -> np.ndarray:
    """Per step ``n`` of the trajectory ``poses`` (see :func:`twin_cells`), the
    :func:`block_share` of its exact twins. No localizer is within one cell of the true
    cell at step ``n`` with probability above the mean of this over episodes."""
    return np.array([block_share(c) for c in twin_cells(occupancy_map, poses, spec, walk, steering)])


def find_twins(occupancy_map: OccupancyMap, poses: np.ndarray, spec: LidarSpec, walk: tuple[float, float],
               steering: bool = False) -> np.ndarray:
    """``(T, 3)`` exact twins of the whole trajectory ``poses`` as (quarter turns r, row
    shift, col shift), the identity among them; see :func:`apply_twin`."""
    poses, tw = _start(occupancy_map, poses, spec, walk, steering)
    for pose in poses:
        tw.add(pose)
    return tw.transforms()
