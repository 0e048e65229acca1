"""`GridLidarLoc-v0`: passive global localization of a kidnapped robot from 360° LiDAR.

## Description
A circular robot sits at a continuous pose somewhere in the free space of a known
occupancy grid (default: the paper's ``paper-10x10`` map, 10 m cells). Each step the
agent receives a LiDAR scan and must answer with a *belief*: a probability for every
cell of the map that the robot is in it. The agent does not move the robot: the
environment does, either by teleporting it to an independent random pose each step
(``motion="teleport"``, the paper's one-shot setting) or along a collision-free random
walk with noisy odometry (``motion="random_walk"``, tracking).

## Observation space
``Dict`` with

| key        | shape    | dtype   | meaning                                                       |
|------------|----------|---------|---------------------------------------------------------------|
| `scan`     | (bins,)  | float32 | mean range (m) per angular bin, -1 = no return (DESIGN §3)    |
| `map`      | (H, W)   | uint8   | the occupancy grid, 1 = occupied, row 0 = lowest y            |
| `odometry` | (3,)     | float32 | (dx, dy, dθ) since the last step in the previous robot frame; zeros after reset, in teleport mode and after a kidnapping; clipped to ±2 map diagonals and ±π (only absurd odometry noise reaches that) |

## Action space
``Box(0, 1, (H, W), float32)``: the belief for the *current* observation. Any finite,
non-negative array with positive mass is accepted and normalized by its sum; mass put on
occupied cells is kept (and so counts as mass away from the true cell). Wrong shapes,
NaN/inf, negative entries or an all-zero array raise ``ValueError``.

## Reward
``log(max(Bel(true cell), reward_floor))`` with ``reward_floor = 1e-6`` by default, so a
step's reward lies in ``[log(1e-6) ≈ -13.82, 0]``. A uniform belief over the free cells of
``paper-10x10`` earns ``log(1/83) ≈ -4.42``.

## Episode end
Never terminates (localization has no terminal state); truncated after
``max_episode_steps = 100`` steps by the registered ``TimeLimit``.

## Info
``pose`` (x, y, θ) and ``cell`` (row, col) of the robot for the returned observation; after
a step also ``cell_error`` (paper eq. 5, in cells), ``top1`` (1 if the most probable cell is
the true one; cells within a relative ``metrics.TIE_RTOL`` = 1e-6 tie and share it),
``log_likelihood`` of the true cell, ``scored_pose`` / ``scored_cell`` (the pose that belief
was scored against) and ``kidnapped``.

## Arguments
``gym.make("GridLidarLoc-v0", **kwargs)`` where ``kwargs`` are fields of
:class:`GridLidarLocConfig`: ``map`` (OccupancyMap, built-in name or file path),
``map_cell_size`` (resample the map on load), ``lidar`` (LidarSpec or dict), ``motion``,
``raycaster`` (``"grid"``: fast exact grid traversal; ``"pymunk"``: segment queries in
the physics space), ``robot_radius`` (m, default 0.2 cell), ``odometry_noise``,
``step_length`` (m, default 0.5 cell) / ``turn_std`` (rad) of the random walk,
``reward_floor``, ``pose_density`` (``"cell"``: each feasible cell equally likely, the
default; ``"area"``: uniform over the clear area, as the paper drew its data); and ``render_mode`` (``None``, ``"rgb_array"``, ``"human"``). Values of
the wrong type or range raise ``TypeError`` / ``ValueError`` from ``gym.make``.
"""

from __future__ import annotations

import dataclasses
import math
import os
from dataclasses import dataclass
from typing import Any, Literal, Mapping

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.error import ResetNeeded

from ..checks import check_real
from ..lidar import GridRaycaster, LidarSensor, LidarSpec, PymunkRaycaster
from ..maps import OccupancyMap, load_map
from ..metrics import scored_belief
from ..world import OdometryNoise, World, as_pose, check_pose_density, default_robot_radius, wrap_angle

__all__ = ["GridLidarLocEnv", "GridLidarLocConfig", "walk_escape", "walk_max_step", "walk_reach",
           "ESCAPE_DIRECTIONS", "WALK_STEP_SPREAD", "ESCAPE_CLEARANCE"]

#: Headings, evenly spaced from the blocked one, that the random walk tries when blocked.
ESCAPE_DIRECTIONS = 16
#: A random-walk step drives ``step_length * U(WALK_STEP_SPREAD)`` metres.
WALK_STEP_SPREAD = (0.5, 1.5)
#: A blocked step stops this many robot radii short of the wall ahead of its new heading.
ESCAPE_CLEARANCE = 1.5


def walk_max_step(step_length: float) -> float:
    """The longest random-walk step (m)."""
    return WALK_STEP_SPREAD[1] * step_length


def walk_reach(step_length: float, robot_radius: float) -> float:
    """How far (m) from the robot one random-walk step looks at the map, apart from the
    escape rule's unlimited rays: the longest step plus the clearance a blocked step keeps
    (at least the robot's radius, which its swept disc needs)."""
    return walk_max_step(step_length) + max(1.0, ESCAPE_CLEARANCE) * robot_radius


def walk_escape(caster: GridRaycaster, x: float, y: float, heading: float,
                jitter: np.ndarray | None = None) -> tuple[float, float]:
    """The random walk's way out when ``heading`` (world, rad) is blocked at ``(x, y)``:
    the longest free ray, cast without a range limit, of :data:`ESCAPE_DIRECTIONS`
    headings spaced evenly from ``heading``; ``jitter`` ``(ESCAPE_DIRECTIONS,)`` m breaks
    ties. Returns ``(heading, free distance)``. The rule looks beyond the sensor's range,
    which :mod:`beliefloc_gym.evaluation.twins` has to account for."""
    cand = heading + np.linspace(-math.pi, math.pi, ESCAPE_DIRECTIONS, endpoint=False)
    ranges = caster.cast(x, y, cand, math.inf)
    if jitter is not None:
        ranges = ranges + jitter
    k = int(np.argmax(ranges))
    return float(cand[k]), float(ranges[k])


@dataclass(frozen=True)
class GridLidarLocConfig:
    """Configuration of :class:`GridLidarLocEnv` (see the module docstring). Every field but
    ``map`` is checked when the config is made; the map when the env loads it.

    map: an OccupancyMap, a built-in name or a map file (:func:`beliefloc_gym.load_map`).
    map_cell_size: resample the map to this cell size (m) on load; None keeps it.
    lidar: a LidarSpec or a dict of its fields; None = the paper's sensor (held as a
        LidarSpec once the config is made).
    motion: ``"teleport"`` (an independent pose each step) or ``"random_walk"``.
    raycaster: ``"grid"`` (exact grid traversal, fast) or ``"pymunk"`` (segment queries
        in the physics space, sees dynamic shapes; 4-13x fewer steps per second in
        `benchmarks/bench_core.py`).
    robot_radius: m; None = 0.2 cell.
    odometry_noise: an OdometryNoise or a dict of its fields; None = its defaults (held as
        an OdometryNoise once the config is made).
    step_length: mean random-walk step (m; drawn in ``WALK_STEP_SPREAD`` times it); None =
        0.5 cell.
    turn_std: std of the random walk's heading change per step (rad).
    reward_floor: probability floor of the reward ``log(max(Bel(true cell), floor))``, in (0, 1).
    pose_density: how reset, teleport and kidnap draw positions (:class:`~beliefloc_gym.world.World`):
        ``"cell"`` each feasible free cell equally likely (a uniform prior over cells is
        exact), ``"area"`` uniform over the clear area, as the paper's data were drawn.
    """

    map: "OccupancyMap | str | os.PathLike[str]" = "paper-10x10"
    map_cell_size: float | None = None
    lidar: "LidarSpec | Mapping[str, Any] | None" = None
    motion: Literal["teleport", "random_walk"] = "teleport"
    raycaster: Literal["grid", "pymunk"] = "grid"
    robot_radius: float | None = None
    odometry_noise: "OdometryNoise | Mapping[str, float] | None" = None
    step_length: float | None = None
    turn_std: float = 0.5
    reward_floor: float = 1e-6
    pose_density: Literal["cell", "area"] = "cell"

    def __post_init__(self) -> None:
        if self.motion not in ("teleport", "random_walk"):
            raise ValueError(f"motion must be 'teleport' or 'random_walk', got {self.motion!r}")
        if self.raycaster not in ("grid", "pymunk"):
            raise ValueError(f"raycaster must be 'grid' or 'pymunk', got {self.raycaster!r}")
        check_pose_density(self.pose_density)
        for name in ("map_cell_size", "robot_radius", "step_length"):
            if getattr(self, name) is not None:
                check_real(name, getattr(self, name), 0.0, low_open=True, unit="metres")
        check_real("turn_std", self.turn_std, 0.0, unit="radians")
        check_real("reward_floor", self.reward_floor, 0.0, 1.0, low_open=True, high_open=True)
        # Held as the objects they describe from here on: checked once, used as they are.
        object.__setattr__(self, "lidar", LidarSpec.coerce(self.lidar))
        noise = self.odometry_noise
        if isinstance(noise, Mapping):
            try:
                noise = OdometryNoise(**noise)
            except TypeError as exc:
                raise TypeError(f"odometry_noise: {exc} (fields: "
                                f"{[f.name for f in dataclasses.fields(OdometryNoise)]})") from None
        elif not (noise is None or isinstance(noise, OdometryNoise)):
            raise TypeError(f"odometry_noise must be an OdometryNoise, a dict of its fields or None, "
                            f"got {type(noise).__name__}")
        object.__setattr__(self, "odometry_noise", noise or OdometryNoise())

    @classmethod
    def build(cls, config: "GridLidarLocConfig | Mapping[str, Any] | None" = None,
              **overrides: Any) -> "GridLidarLocConfig":
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(overrides) - names)
        if unknown:
            raise TypeError(f"unknown GridLidarLoc argument(s) {unknown}; valid: {sorted(names)}, and "
                            "render_mode for the env")
        if config is None:
            base = cls()
        elif isinstance(config, cls):
            base = config
        elif isinstance(config, Mapping):
            return cls.build(None, **{**dict(config), **overrides})
        else:
            raise TypeError(f"config must be a GridLidarLocConfig or dict, got {type(config).__name__}")
        return dataclasses.replace(base, **overrides)


class GridLidarLocEnv(gym.Env):
    __doc__ = __doc__

    metadata = {"render_modes": ["rgb_array", "human"], "render_fps": 4}

    def __init__(self, render_mode: str | None = None,
                 config: GridLidarLocConfig | Mapping[str, Any] | None = None, **kwargs: Any) -> None:
        cfg = GridLidarLocConfig.build(config, **kwargs)
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be one of {self.metadata['render_modes']} or None, "
                             f"got {render_mode!r}")
        self.config = cfg
        self.render_mode = render_mode

        self.occupancy_map: OccupancyMap = load_map(cfg.map, cfg.map_cell_size)
        self.lidar: LidarSpec = cfg.lidar
        s = self.occupancy_map.cell_size
        self.world = World(self.occupancy_map,
                           default_robot_radius(s) if cfg.robot_radius is None else float(cfg.robot_radius),
                           cfg.odometry_noise, cfg.pose_density)
        self.step_length = 0.5 * s if cfg.step_length is None else float(cfg.step_length)
        self._grid_caster = GridRaycaster(self.occupancy_map)
        caster = (self._grid_caster if cfg.raycaster == "grid"
                  else PymunkRaycaster(self.world.space, self.world.lidar_filter))
        self.sensor = LidarSensor(self.lidar, caster)
        self._log_floor = math.log(cfg.reward_floor)

        h, w = self.occupancy_map.shape
        # No motion between steps can exceed the map's diagonal; twice that bounds the noise.
        self._odom_bound = np.float32(2.0 * math.hypot(h * s, w * s))
        self.observation_space = spaces.Dict({
            "scan": spaces.Box(-1.0, self.lidar.max_range, (self.lidar.bins,), np.float32),
            "map": spaces.Box(0, 1, (h, w), np.uint8),
            "odometry": spaces.Box(
                np.array([-self._odom_bound, -self._odom_bound, -math.pi], np.float32),
                np.array([self._odom_bound, self._odom_bound, math.pi], np.float32),
                (3,), np.float32),
        })
        self.action_space = spaces.Box(0.0, 1.0, (h, w), np.float32)

        self._zero_odom = np.zeros(3, dtype=np.float32)
        self._pose: tuple[float, float, float] = (0.0, 0.0, 0.0)
        self._cell: tuple[int, int] = (0, 0)
        self._scan = np.full(self.lidar.bins, -1.0, np.float32)
        self._belief: np.ndarray | None = None
        self._belief_pose: tuple[float, float, float] | None = None   # the pose it was scored against
        self._pending_kidnap: tuple[bool, Any] = (False, None)
        self._renderer = None
        self._has_reset = False

    # ------------------------------------------------------------------ gym API
    def reset(self, *, seed: int | None = None,
              options: dict[str, Any] | None = None) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        """Kidnap the robot to a random collision-free pose (or ``options["pose"]`` =
        (x, y, θ), world frame, m and rad) and return the first observation and info."""
        if options is not None and not isinstance(options, Mapping):
            # a string was read as its letters: "unknown reset option(s) ['e', 'o', 'p', 's']"
            raise TypeError(f"reset options must be a dict such as {{'pose': (x, y, theta)}} or None, "
                            f"got {type(options).__name__}")
        options = options or {}
        unknown = set(options) - {"pose"}
        if unknown:
            raise ValueError(f"unknown reset option(s) {sorted(unknown)}; supported: ['pose']")
        pose = None if options.get("pose") is None else self._check_pose(options["pose"])
        # seeded once the options are known to be good: a refused reset leaves the episode as it was
        super().reset(seed=seed)
        if pose is not None:
            self.world.set_pose(pose)
        else:
            self.world.kidnap(self.np_random)
        self._belief = self._belief_pose = None
        self._pending_kidnap = (False, None)
        obs = self._observe(self._zero_odom)
        self._has_reset = True
        if self.render_mode == "human":
            self.render()
        return obs, {"pose": self._pose, "cell": self._cell}

    def step(self, action: Any) -> tuple[dict[str, np.ndarray], float, bool, bool, dict[str, Any]]:
        """Score ``action``, the ``(H, W)`` belief for the current observation, against the
        true cell, then move the robot (teleport or one random-walk step) and observe."""
        if not self._has_reset:
            # Gymnasium's order wrapper says so for gym.make; the bare env scored the
            # belief against the pose (0, 0, 0) it starts with.
            raise ResetNeeded("GridLidarLocEnv.step() before reset(): call reset() first")
        scored_pose, scored_cell = self._pose, self._cell
        belief, scores = scored_belief(action, self.occupancy_map.shape, scored_cell, name="action (belief)")
        info: dict[str, Any] = {**scores, "scored_pose": scored_pose, "scored_cell": scored_cell}
        ll = info["log_likelihood"]
        reward = max(ll, self._log_floor)
        self._belief, self._belief_pose = belief, scored_pose

        kidnap, pose = self._pending_kidnap
        self._pending_kidnap = (False, None)
        if kidnap:
            self.world.set_pose(pose) if pose is not None else self.world.kidnap(self.np_random)
            odom = self._zero_odom
        elif self.config.motion == "teleport":
            self.world.kidnap(self.np_random)
            odom = self._zero_odom
        else:
            odom = self._random_walk_step()
        info["kidnapped"] = kidnap
        obs = self._observe(odom)
        info["pose"], info["cell"] = self._pose, self._cell
        if self.render_mode == "human":
            self.render()
        return obs, float(reward), False, False, info

    def render(self) -> np.ndarray | None:
        """``rgb_array``: the frame ``(H·k, W·k, 3)`` uint8 (k >= 2 pixels per map cell, see
        :class:`~beliefloc_gym.render.Renderer`) of map, robot and scan returns, and after a
        step the belief it scored with a ring at the pose that belief was about (the step has
        moved the robot since); ``human``: shows it and returns None."""
        if self.render_mode is None:
            gym.logger.warn("render() called without a render_mode; pass render_mode='rgb_array'")
            return None
        if not self._has_reset:
            # as for step(): the bare env drew the robot at the pose (0, 0, 0) it starts with
            raise ResetNeeded("GridLidarLocEnv.render() before reset(): call reset() first")
        from ..render import Renderer

        if self._renderer is None:
            self._renderer = Renderer(self.occupancy_map)
        frame = self._renderer.frame(self._pose, self.world.robot_radius, self._returns(), self._belief,
                                     belief_pose=self._belief_pose)
        if self.render_mode == "human":
            self._renderer.show(frame, 1.0 / self.metadata["render_fps"])
            return None
        return frame

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    # ------------------------------------------------------------------ extras
    def kidnap(self, pose: tuple[float, float, float] | None = None) -> None:
        """Make the *next* step teleport the robot (to ``pose`` or a random free pose)
        while odometry reports no motion: the localizer is not told (kidnapped robot)."""
        self._pending_kidnap = (True, None if pose is None else self._check_pose(pose))

    @property
    def pose(self) -> tuple[float, float, float]:
        """True robot pose (x, y, θ) of the last observation (world frame, metres, rad)."""
        return self._pose

    # ------------------------------------------------------------------ internals
    def _check_pose(self, pose: Any) -> tuple[float, float, float]:
        x, y, th = as_pose(pose)
        if not self.world.placeable(x, y):
            xmin, xmax, ymin, ymax = self.occupancy_map.extent
            if not (xmin <= x < xmax and ymin <= y < ymax):
                raise ValueError(f"pose {pose!r} is outside the map {self.occupancy_map.name!r}, which spans "
                                 f"x in [{xmin:g}, {xmax:g}) and y in [{ymin:g}, {ymax:g}) m")
            raise ValueError(f"pose {pose!r} puts the robot into a wall of {self.occupancy_map.name!r} "
                             f"(robot radius {self.world.robot_radius} m)")
        return (x, y, wrap_angle(th))

    def _observe(self, odometry: np.ndarray) -> dict[str, np.ndarray]:
        self._pose = self.world.pose
        self._cell = self.occupancy_map.cell_of(self._pose[0], self._pose[1])
        self._scan = self.sensor.scan(self._pose, self.np_random)
        odom = np.clip(odometry, self.observation_space["odometry"].low,
                       self.observation_space["odometry"].high)
        # Fresh arrays every call: callers keep observations (Gymnasium's rule).
        return {"scan": self._scan.copy(), "map": self.occupancy_map.grid.copy(), "odometry": odom}

    def _random_walk_step(self) -> np.ndarray:
        """Turn by a random angle, then drive forward ``~step_length``; steer towards open
        space when the way ahead is blocked. Collisions are resolved by pymunk."""
        rng = self.np_random
        x, y, th = self._pose
        r = self.world.robot_radius
        lo, hi = WALK_STEP_SPREAD
        dist = self.step_length * (lo + (hi - lo) * rng.random())
        heading = th + rng.normal(0.0, self.config.turn_std)
        free = float(self._grid_caster.cast(x, y, np.array([heading]), math.inf)[0])
        if free - r < dist:
            heading, free = walk_escape(self._grid_caster, x, y, heading, 1e-6 * rng.random(ESCAPE_DIRECTIONS))
            dist = max(0.0, min(dist, free - ESCAPE_CLEARANCE * r))
        return self.world.move(wrap_angle(heading - th), dist, rng)

    def _returns(self) -> np.ndarray:
        """World (x, y) of this scan's returns (bin centres at their mean range)."""
        valid = self._scan >= 0
        ang = self._pose[2] + self.lidar.bin_centers()[valid]
        rng = self._scan[valid].astype(np.float64)
        return np.stack([self._pose[0] + rng * np.cos(ang), self._pose[1] + rng * np.sin(ang)], -1)
