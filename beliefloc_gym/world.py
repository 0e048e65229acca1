"""The 2-D world: static walls from the grid in a pymunk space, and a circular robot.

* Static geometry: occupied cells merged into maximal row-runs stacked into rectangles
  (one pymunk box per rectangle, not per cell), plus four walls around the grid because
  outside the grid counts as occupied.
* Robot: a dynamic circle driven by velocity commands; pymunk resolves collisions, so the
  robot slides along walls instead of passing through them.
* Odometry: the true displacement in the previous robot frame plus Gaussian noise whose
  standard deviation grows with the distance travelled and the angle turned.
* Kidnapping: a continuous collision-free pose drawn by ``pose_density`` (``"cell"``, the
  default: in a uniformly chosen feasible free cell; ``"area"``: uniform over the clear
  area), heading uniform in (-pi, pi].
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numba as nb
import numpy as np
import pymunk

from .checks import check_int, check_real, real_vector
from .maps.occupancy import OccupancyMap

__all__ = ["World", "POSE_DENSITIES", "check_pose_density", "OdometryNoise", "default_robot_radius", "merge_rectangles", "wrap_angle", "wrap_angles", "relative_motion", "clear_points", "as_pose"]

Pose = tuple[float, float, float]

_ROBOT_GROUP = 1  # shapes in this group are invisible to the robot's own LiDAR


def wrap_angle(a: float) -> float:
    """Wrap an angle (rad) into (-pi, pi]."""
    a = math.fmod(a + math.pi, 2.0 * math.pi)
    if a <= 0.0:
        a += 2.0 * math.pi
    return a - math.pi


def wrap_angles(a: np.ndarray) -> np.ndarray:
    """:func:`wrap_angle` of every element of ``a`` (rad), bit for bit the same."""
    a = np.fmod(np.asarray(a, dtype=np.float64) + math.pi, 2.0 * math.pi)
    return np.where(a <= 0.0, a + 2.0 * math.pi, a) - math.pi


def as_pose(pose: object) -> Pose:
    """``pose`` as finite floats ``(x, y, theta)`` (:func:`~beliefloc_gym.checks.real_vector`:
    "220" is no (2, 2, 0)); ``ValueError`` otherwise."""
    return real_vector(pose, 3, "pose must be (x, y, theta), three real numbers")  # type: ignore[return-value]


def relative_motion(p0: Pose, p1: Pose) -> tuple[float, float, float]:
    """Displacement from pose p0 to p1 expressed in p0's robot frame: (dx, dy, dtheta)."""
    c, s = math.cos(p0[2]), math.sin(p0[2])
    wx, wy = p1[0] - p0[0], p1[1] - p0[1]
    return (c * wx + s * wy, -s * wx + c * wy, wrap_angle(p1[2] - p0[2]))


def merge_rectangles(grid: np.ndarray) -> list[tuple[int, int, int, int]]:
    """Cover the occupied cells with disjoint rectangles ``(row0, row1, col0, col1)``
    (half-open): runs of each row, merged with identical runs in the rows above."""
    grid = np.asarray(grid, dtype=np.int8)
    h, _ = grid.shape
    rects: list[tuple[int, int, int, int]] = []
    open_runs: dict[tuple[int, int], int] = {}  # (col0, col1) -> first row
    for r in range(h + 1):
        runs: set[tuple[int, int]] = set()
        if r < h:
            d = np.diff(np.concatenate(([0], grid[r], [0])))
            runs = set(zip(np.flatnonzero(d == 1).tolist(), np.flatnonzero(d == -1).tolist()))
        for run in list(open_runs):
            if run not in runs:
                rects.append((open_runs.pop(run), r, run[0], run[1]))
        for run in runs:
            open_runs.setdefault(run, r)
    return rects


@dataclass(frozen=True)
class OdometryNoise:
    """Odometry noise: Gaussian, standard deviations per unit of motion.

    ``trans_per_m``: std (m) of each of dx, dy per metre travelled;
    ``rot_per_rad``: std (rad) of dtheta per radian turned;
    ``rot_per_m``: std (rad) of dtheta per metre travelled.
    """

    trans_per_m: float = 0.05
    rot_per_rad: float = 0.05
    rot_per_m: float = 0.01

    def __post_init__(self) -> None:
        for f in fields(self):
            check_real(f"OdometryNoise.{f.name}", getattr(self, f.name), 0.0)


@nb.njit(cache=True)
def _collides(grid, x0, y0, s, px, py, radius):
    """True when the disc (px, py, radius) overlaps an occupied or outside cell."""
    h, w = grid.shape
    # A centre outside the grid (or NaN) is in occupied space; far away, the cell index
    # below would overflow the integer conversion and wrap to an arbitrary cell.
    if not (x0 <= px <= x0 + w * s and y0 <= py <= y0 + h * s):
        return True
    c = int(math.floor((px - x0) / s))
    r = int(math.floor((py - y0) / s))
    k = int(math.ceil(radius / s))
    r2 = radius * radius
    for rr in range(r - k, r + k + 1):
        for cc in range(c - k, c + k + 1):
            if 0 <= rr < h and 0 <= cc < w and grid[rr, cc] == 0:
                continue
            xa = x0 + cc * s
            ya = y0 + rr * s
            dx = max(xa - px, 0.0, px - (xa + s))
            dy = max(ya - py, 0.0, py - (ya + s))
            if dx * dx + dy * dy < r2:
                return True
    return False


@nb.njit(cache=True)
def clear_points(grid, x0, y0, s, xs, ys, radius, out):
    """``out[i]`` = True when the disc (xs[i], ys[i], radius) overlaps no occupied or
    outside cell (the vectorized form of :meth:`World.collides`)."""
    for i in range(xs.shape[0]):
        out[i] = not _collides(grid, x0, y0, s, xs[i], ys[i], radius)
    return out


@nb.njit(cache=True)
def _feasible_cells(grid, x0, y0, s, radius, fractions):
    """Mask of free cells holding a collision-free point ``(c + fx, r + fy) * s`` for some
    ``fx, fy`` in ``fractions`` (positions within the cell, 0..1)."""
    h, w = grid.shape
    out = np.zeros((h, w), dtype=np.bool_)
    for r in range(h):
        for c in range(w):
            if grid[r, c] != 0:
                continue
            for fy in fractions:
                for fx in fractions:
                    if not _collides(grid, x0, y0, s, x0 + (c + fx) * s, y0 + (r + fy) * s, radius):
                        out[r, c] = True
                        break
                if out[r, c]:
                    break
    return out


def _clear_box(grid: np.ndarray, r: int, c: int, radius_cells: float) -> tuple[tuple[float, float], tuple[float, float]]:
    """``((u0, u1), (v0, v1))``: a box within cell (r, c), in fractions of the cell along x
    and y, that holds every clear position of a robot of radius ``radius_cells`` (cell
    units). A clear disc's horizontal diameter lies in row r and its vertical one in column
    c, so each must stay within the free run of cells around (r, c) in its row / column
    (the grid's edge counts as occupied)."""
    def free_run(line: np.ndarray, i: int) -> tuple[int, int]:
        occupied = np.flatnonzero(line != 0)
        lo = occupied[occupied < i]
        hi = occupied[occupied > i]
        return (int(lo[-1]) + 1 if lo.size else 0), (int(hi[0]) if hi.size else line.shape[0])

    def side(line: np.ndarray, i: int) -> tuple[float, float]:
        a, b = free_run(line, i)
        lo, hi = max(a + radius_cells - i, 0.0), min(b - radius_cells - i, 1.0)
        return (lo, hi) if lo <= hi else (0.0, 1.0)   # empty: the caller runs out of draws
    return side(grid[r, :], c), side(grid[:, c], r)


# sample_pose gives up after _MAX_POSE_ROUNDS x _TRIES_PER_CELL positions (128,000 draws,
# 0.3 s measured): the robot then fits only in slivers of its cells. The "cell" density tries
# _TRIES_PER_CELL positions in the whole cell before it narrows them to the cell's _clear_box,
# and after each further _TRIES_PER_CELL misses to the quarters of its boxes that can hold a
# clear point (World._narrowed), while they are at most _MAX_POSE_BOXES.
_MAX_POSE_ROUNDS = 2_000
_TRIES_PER_CELL = 64
_MAX_POSE_BOXES = 4096

#: Most physics substeps one drive or move may take (each a tenth of the robot radius):
#: 100,000 radii of travel, a few seconds of physics.
MAX_SUBSTEPS = 1_000_000


def default_robot_radius(cell_size: float) -> float:
    """The default robot radius (m): 0.2 cell (2 m on paper-10x10, DESIGN §6)."""
    return 0.2 * float(cell_size)


#: The position distributions :meth:`World.sample_pose` can draw from.
POSE_DENSITIES = ("cell", "area")


def check_pose_density(value: object) -> str:
    """``value`` if it is one of :data:`POSE_DENSITIES`, else a ValueError (the one check the
    world, the env config and the collection config share)."""
    if value not in POSE_DENSITIES:
        raise ValueError(f"pose_density must be one of {POSE_DENSITIES}, got {value!r}")
    return value  # type: ignore[return-value]


class World:
    """A pymunk space holding the map's walls and one circular robot.

    Parameters
    ----------
    occupancy_map: the static world.
    robot_radius: robot radius in metres (must leave room in at least one free cell).
    odometry_noise: noise of the odometry reported by :meth:`drive`.
    pose_density: how :meth:`sample_pose` draws a position: ``"cell"`` (default) a
        uniformly drawn feasible cell, then a uniform collision-free point in it, so every
        feasible cell is equally likely and a uniform prior over cells is exact; ``"area"``
        uniform over the clear area (a cell near walls, with less room, is less likely), as
        the paper's data generation drew its poses (DESIGN §6).
    """

    def __init__(self, occupancy_map: OccupancyMap, robot_radius: float,
                 odometry_noise: OdometryNoise | None = None, pose_density: str = "cell") -> None:
        self.pose_density = check_pose_density(pose_density)
        radius = check_real("robot_radius", robot_radius, 0.0, low_open=True, unit="metres")
        # Walls all around: a robot wider than the map fits nowhere, and checking each cell
        # for it would take ~(radius / cell size)^2 steps (hours for 1e9 m).
        h, w = occupancy_map.shape
        if 2.0 * radius > min(h, w) * occupancy_map.cell_size:
            raise ValueError(
                f"robot of radius {robot_radius} m fits in no free cell of {occupancy_map.name!r}: "
                f"it is wider than the map ({w * occupancy_map.cell_size:g} x "
                f"{h * occupancy_map.cell_size:g} m); use a smaller robot"
            )
        self.map = occupancy_map
        self.robot_radius = float(robot_radius)
        self.odometry_noise = odometry_noise or OdometryNoise()
        self._grid = np.ascontiguousarray(occupancy_map.grid)
        self._x0, self._y0 = occupancy_map.origin
        self._s = occupancy_map.cell_size

        # Without a single feasible cell there is nowhere to put the robot.
        # A robot narrower than a cell fits at the centre of every free cell. A wider one is
        # tried at 7 x 7 points per cell and on its edges and corners (a robot as wide as a
        # room fits only at the room's centre, which can be a cell corner).
        fractions = (np.array([0.5]) if robot_radius < 0.5 * self._s else
                     np.concatenate([(np.arange(7) + 0.5) / 7, np.arange(7) / 6]))
        # Checked with a hair more than the radius: a cell whose only clear points are ones
        # where the disc touches the walls (a robot exactly as wide as a corridor) has no
        # area to draw random poses from, and sample_pose would never return.
        self.feasible = _feasible_cells(self._grid, self._x0, self._y0, self._s,
                                        self.robot_radius + 1e-9 * self._s, fractions)
        if not self.feasible.any():
            raise ValueError(
                f"robot of radius {robot_radius} m fits in no free cell of {occupancy_map.name!r} "
                f"(cell size {self._s} m); use a smaller robot"
            )
        self._feasible_flat = np.flatnonzero(self.feasible.ravel())

        self.space = pymunk.Space()
        self.space.gravity = (0.0, 0.0)
        self.space.collision_slop = 1e-3 * self.robot_radius
        # Chipmunk leaves contacts overlapping by up to its slop (a settled robot by up to
        # twice that): the disc of this radius is what must be clear of walls.
        self.contact_radius = self.robot_radius - 2.0 * self.space.collision_slop
        self._add_walls()
        self.n_wall_shapes = len(self.space.shapes)
        self.body: pymunk.Body | None = None
        self._new_robot()
        self.lidar_filter = pymunk.ShapeFilter(group=_ROBOT_GROUP)

    def _new_robot(self) -> None:
        """(Re)create the robot's body and disc at the current pose. After a teleport the
        old body would keep the solver's state of its last contact (Chipmunk's bias
        velocity and the cached contact impulses), and the next move would depend on what
        the robot hit before it was placed: a seeded reset would not replay."""
        pose = None
        if self.body is not None:
            pose = (self.body.position, self.body.angle)
            self.space.remove(self.body, self.robot_shape)
        self.body = pymunk.Body(1.0, math.inf)
        self.robot_shape = pymunk.Circle(self.body, self.robot_radius)
        self.robot_shape.filter = pymunk.ShapeFilter(group=_ROBOT_GROUP)
        self.robot_shape.friction = 0.0
        if pose is not None:
            self.body.position, self.body.angle = pose
        self.space.add(self.body, self.robot_shape)
        self._teleported = False

    # ------------------------------------------------------------------ geometry
    def _add_walls(self) -> None:
        s, x0, y0 = self._s, self._x0, self._y0
        h, w = self._grid.shape
        boxes = [(x0 + c0 * s, y0 + r0 * s, x0 + c1 * s, y0 + r1 * s)
                 for r0, r1, c0, c1 in merge_rectangles(self._grid)]
        t = max(w, h) * s  # thick outer walls: outside the grid is occupied
        xa, xb, ya, yb = x0, x0 + w * s, y0, y0 + h * s
        boxes += [(xa - t, ya - t, xb + t, ya), (xa - t, yb, xb + t, yb + t),
                  (xa - t, ya, xa, yb), (xb, ya, xb + t, yb)]
        body = self.space.static_body
        for bx0, by0, bx1, by1 in boxes:
            shape = pymunk.Poly(body, [(bx0, by0), (bx1, by0), (bx1, by1), (bx0, by1)], radius=0.0)
            shape.friction = 0.0
            self.space.add(shape)

    def collides(self, x: float, y: float) -> bool:
        """True when the robot disc centred at (x, y) would overlap a wall."""
        return bool(_collides(self._grid, self._x0, self._y0, self._s, float(x), float(y),
                              self.robot_radius))

    def placeable(self, x: float, y: float) -> bool:
        """True when the robot may be placed at (x, y): it overlaps no wall by more than
        the physics' contact tolerance (``robot_radius - contact_radius``, 0.2 % of the
        radius), so every pose a drive ends in can be set again."""
        return not _collides(self._grid, self._x0, self._y0, self._s, float(x), float(y),
                             self.contact_radius)

    # ------------------------------------------------------------------ pose
    @property
    def pose(self) -> Pose:
        p = self.body.position
        return (float(p.x), float(p.y), wrap_angle(float(self.body.angle)))

    def set_pose(self, pose: Pose) -> None:
        """Place the robot (teleport); raises ValueError if the pose is not three finite
        numbers (:func:`as_pose`) or not :meth:`placeable`."""
        self._place(*as_pose(pose))

    def _place(self, x: float, y: float, th: float) -> None:
        """:meth:`set_pose` of a pose known to be three finite floats (a drawn one)."""
        if not self.placeable(x, y):
            raise ValueError(
                f"pose ({x:.3f}, {y:.3f}) is not collision-free for a robot of radius "
                f"{self.robot_radius} m in map {self.map.name!r}"
            )
        self.body.position = (x, y)
        self.body.angle = wrap_angle(th)
        self.body.velocity = (0.0, 0.0)
        self.body.angular_velocity = 0.0
        self.space.reindex_shapes_for_body(self.body)
        self._teleported = True       # a fresh body before the next physics step

    def sample_pose(self, rng: np.random.Generator) -> Pose:
        """A collision-free pose drawn by :attr:`pose_density` (not applied): in a uniformly
        drawn feasible free cell, or uniform over the clear area."""
        s, x0, y0 = self._s, self._x0, self._y0
        w = self._grid.shape[1]
        if self.pose_density == "area":
            # A point uniform over the feasible cells, drawn again, cell and all, until it
            # is clear, is uniform over the clear area.
            for _ in range(_MAX_POSE_ROUNDS * _TRIES_PER_CELL):
                r, c = divmod(int(self._feasible_flat[rng.integers(self._feasible_flat.shape[0])]), w)
                x, y = x0 + (c + rng.random()) * s, y0 + (r + rng.random()) * s
                if not self.collides(x, y):
                    return (x, y, math.pi - 2.0 * math.pi * rng.random())   # (-pi, pi]
            raise self._barely_fits(f"{_TRIES_PER_CELL * _MAX_POSE_ROUNDS} random draws")
        # "cell": the cell is kept until a clear point in it is found, so each feasible cell
        # is equally likely. Points uniform in the cell, then (in a cell with little room)
        # uniform in a box holding all of its clear points, then in ever smaller boxes of
        # one size that together hold them all: each way, the first clear one is uniform
        # over the cell's clear area. (The box alone: a disc that corner cells bound
        # diagonally can have ~1e-6 of its box clear, and the cell gave up.)
        r, c = divmod(int(self._feasible_flat[rng.integers(self._feasible_flat.shape[0])]), w)
        # a box's lower corner (u, v) and sides (du, dv), fractions of the cell; past the
        # first _TRIES_PER_CELL, the corners of all the boxes
        u, v, du, dv = 0.0, 0.0, 1.0, 1.0
        boxes: list[tuple[float, float]] = []
        for k in range(_MAX_POSE_ROUNDS * _TRIES_PER_CELL):
            if k >= _TRIES_PER_CELL and k % _TRIES_PER_CELL == 0:
                if k == _TRIES_PER_CELL:
                    (u0, u1), (v0, v1) = _clear_box(self._grid, r, c, self.robot_radius / s)
                    boxes, du, dv = [(u0, v0)], u1 - u0, v1 - v0
                else:
                    boxes, du, dv = self._narrowed(r, c, boxes, du, dv)
                u, v = boxes[0]
            if len(boxes) > 1:
                u, v = boxes[int(rng.integers(len(boxes)))]
            x = x0 + (c + u + du * rng.random()) * s
            y = y0 + (r + v + dv * rng.random()) * s
            if not self.collides(x, y):
                return (x, y, math.pi - 2.0 * math.pi * rng.random())
        raise self._barely_fits(f"{_TRIES_PER_CELL * _MAX_POSE_ROUNDS} random draws in its "
                                f"feasible cell (row {r}, column {c})")

    def _narrowed(self, r: int, c: int, boxes: list[tuple[float, float]], du: float,
                  dv: float) -> tuple[list[tuple[float, float]], float, float]:
        """``boxes`` of cell (r, c) (lower corners, fractions of the cell, sides ``du`` x
        ``dv``) that hold all its clear points, split in four, less the quarters that hold
        none: a clear centre p is within a quarter's half-diagonal h of the quarter's centre
        q, so q is clear of walls by ``robot_radius - h``. The boxes as they were once
        quarters would be more than :data:`_MAX_POSE_BOXES` or below 1e-12 cell."""
        s, x0, y0 = self._s, self._x0, self._y0
        if 4 * len(boxes) > _MAX_POSE_BOXES or min(du, dv) < 1e-12:
            return boxes, du, dv
        du, dv = 0.5 * du, 0.5 * dv
        quarters = np.array([[0.0, 0.0], [du, 0.0], [0.0, dv], [du, dv]])
        corners = (np.asarray(boxes)[:, None, :] + quarters).reshape(-1, 2)
        # less a hair (1e-9 cell): the distances to the walls are rounded
        reach = self.robot_radius - (0.5 * math.hypot(du, dv) + 1e-9) * s
        if reach > 0.0:
            xs = x0 + (c + corners[:, 0] + 0.5 * du) * s
            ys = y0 + (r + corners[:, 1] + 0.5 * dv) * s
            keep = clear_points(self._grid, x0, y0, s, xs, ys, reach, np.empty(xs.shape[0], dtype=np.bool_))
            if keep.any():          # none only by rounding: keep them all rather than none
                corners = corners[keep]
        return [(float(u), float(v)) for u, v in corners.tolist()], du, dv

    def _barely_fits(self, where: str) -> ValueError:
        return ValueError(
            f"no collision-free pose for a robot of radius {self.robot_radius} m in {where} "
            f"on {self.map.name!r} (cell size {self._s} m): it barely fits its free cells; "
            "use a smaller robot"
        )

    def kidnap(self, rng: np.random.Generator) -> Pose:
        """Teleport the robot to a random collision-free pose and return it."""
        pose = self.sample_pose(rng)
        self._place(*pose)
        return pose

    # ------------------------------------------------------------------ motion
    def drive(self, v: float, omega: float, duration: float, rng: np.random.Generator,
              substeps: int = 10) -> tuple[Pose, np.ndarray]:
        """Drive with forward speed ``v`` (m/s) and turn rate ``omega`` (rad/s) for
        ``duration`` seconds, colliding with walls. Returns the new pose and the noisy
        odometry ``(dx, dy, dtheta)`` in the previous robot frame."""
        check_real("v", v)                      # NaN would end up in the robot's pose
        check_real("omega", omega)
        check_real("duration", duration, 0.0, unit="seconds")
        substeps = self._substeps(v, duration, check_int("substeps", substeps, low=1))   # 0 divided by zero
        start = self.pose
        self._integrate(v, omega, duration, substeps)
        end = self.pose
        return end, self.noisy_odometry(start, end, rng)

    def _substeps(self, v: float, duration: float, substeps: int) -> int:
        """Physics substeps of a motion at ``v`` m/s for ``duration`` s: at least ``substeps``,
        and enough that each moves at most a tenth of the radius (no tunnelling, shallow
        impacts); a ValueError beyond :data:`MAX_SUBSTEPS` (1e9 m asked for 5e9 substeps, an
        hours-long hang), raised before anything moves."""
        need = abs(v) * duration / (0.1 * self.robot_radius)
        if need > MAX_SUBSTEPS:
            raise ValueError(f"a motion of {abs(v) * duration:.6g} m needs {need:.3g} physics substeps of a tenth "
                             f"of the robot radius ({0.1 * self.robot_radius:.3g} m), more than {MAX_SUBSTEPS:,}; "
                             "move in shorter steps")
        if substeps > MAX_SUBSTEPS:     # asked for outright: the same hang
            raise ValueError(f"substeps must be at most {MAX_SUBSTEPS:,}, got {substeps:,}")
        return max(substeps, math.ceil(need))

    def _integrate(self, v: float, omega: float, duration: float, substeps: int) -> None:
        """Run the physics for ``duration`` s under a constant (v, omega) command
        (``substeps`` from :meth:`_substeps`)."""
        dt = duration / substeps
        if self._teleported:
            self._new_robot()
        body = self.body
        # Chipmunk integrates positions at the *start* of a step with the velocity solved
        # in the previous one. Setting body.velocity between steps would bypass the
        # contact solver (the robot then sinks deep into walls), so the command is
        # applied inside the step through velocity_func, before the solver runs, and a
        # final step with a zero command integrates the last solved velocity.
        cmd = [v, omega]

        def _velocity(b: pymunk.Body, gravity, damping, step_dt) -> None:
            a = b.angle + 0.5 * cmd[1] * step_dt   # mid-step heading: the arc, not its first-order chord
            b.velocity = (cmd[0] * math.cos(a), cmd[0] * math.sin(a))
            b.angular_velocity = cmd[1]

        body.velocity_func = _velocity
        try:
            for _ in range(substeps):
                self.space.step(dt)
            cmd[0] = cmd[1] = 0.0
            self.space.step(dt)
            # An impact in the last substeps leaves an overlap that the solver's bias
            # removes only gradually: let it settle to the contact slop (same dt: Chipmunk
            # scales its cached impulses by dt / previous dt, a larger dt would fling the
            # robot through the wall).
            for _ in range(substeps):
                x, y = body.position
                if self.placeable(x, y):
                    break
                self.space.step(dt)
        finally:
            body.velocity_func = pymunk.Body.update_velocity
        body.velocity = (0.0, 0.0)
        body.angular_velocity = 0.0

    def move(self, turn: float, distance: float, rng: np.random.Generator,
             substeps: int = 10) -> np.ndarray:
        """Turn in place by ``turn`` (rad), then drive ``distance`` (m) forward through the
        physics (stopping at or sliding along walls). Returns the noisy odometry."""
        check_real("turn", turn)                # NaN would end up in the robot's pose
        check_real("distance", distance)
        # before the turn: a refused move moves nothing
        substeps = self._substeps(distance, 1.0, check_int("substeps", substeps, low=1))
        start = self.pose
        self.body.angle = wrap_angle(start[2] + turn)  # a disc turning in place cannot collide
        self._integrate(distance, 0.0, 1.0, substeps)
        return self.noisy_odometry(start, self.pose, rng)

    def noisy_odometry(self, p0: Pose, p1: Pose, rng: np.random.Generator) -> np.ndarray:
        dx, dy, dth = relative_motion(p0, p1)
        n = self.odometry_noise
        dist = math.hypot(dx, dy)
        st = n.trans_per_m * dist
        sr = n.rot_per_rad * abs(dth) + n.rot_per_m * dist
        e = rng.normal(size=3)
        return np.array([dx + st * e[0], dy + st * e[1], wrap_angle(dth + sr * e[2])], dtype=np.float32)
