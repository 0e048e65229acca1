"""External data: episodes from files, including raw point clouds from other simulators
or real robots.

**Point-cloud file** (``.npz``, no pickles), one entry per scan i = 0..N-1:

| key      | shape / dtype    | meaning                                                          |
|----------|------------------|------------------------------------------------------------------|
| `points` | (P, 2) float64   | all returns, concatenated, in the **robot frame** (x forward, y left, m) |
| `counts` | (N,) int64       | number of returns of each scan (0 = the scan saw nothing)        |
| `poses`  | (N, 3) float64   | true pose (x, y, θ) in the map's world frame (m, rad, CCW from +x) |
| `odometry` | (N, 3), optional | motion since the previous scan in its robot frame            |

Scans are binned with :func:`beliefloc_gym.scan_from_points`, exactly like the simulator's.
:func:`convert_airsim` writes this format from the paper's original AirSim layout.
Datasets written by ``beliefloc collect`` are read too (their map must be the one given).
"""

from __future__ import annotations

import io
import math
import warnings
from pathlib import Path
from typing import Sequence

import numpy as np

from ..atomic import atomic_write
from ..checks import real_array
from ..lidar import LidarSpec, scan_from_points
from ..maps import OccupancyMap
from .episodes import Episode

__all__ = ["save_point_clouds", "load_point_clouds", "convert_airsim", "load_episode", "WALL_TOLERANCE"]

WALL_TOLERANCE = 0.05
"""Largest share of an external episode's poses that may lie in occupied cells (see
:func:`load_episode`)."""


def _finite(arr: np.ndarray, name: str) -> np.ndarray:
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} contain NaN or inf; expected finite values")
    return arr


def _cloud(c: object, i: int) -> np.ndarray:
    """Cloud ``i`` as a finite float64 ``(n, 2)`` array (x, y; m), shape checked before
    anything is reshaped: an (n, 3) x, y, z cloud or a transposed (2, n) one is an error,
    not a scrambled cloud."""
    arr = real_array(c, f"cloud {i} must be a numeric (n, 2) array of (x, y) points")
    if arr.size == 0:
        return np.zeros((0, 2))
    if arr.ndim != 2 or arr.shape[1] != 2:
        raise ValueError(f"cloud {i} must have shape (n, 2) = (x, y) per point, got {arr.shape}")
    return _finite(arr, f"cloud {i}")


def save_point_clouds(path: "str | Path", clouds: Sequence[np.ndarray], poses: np.ndarray,
                      odometry: np.ndarray | None = None) -> Path:
    """Write ``clouds`` (a list of ``(n_i, 2)`` robot-frame arrays) and ``poses`` ``(N, 3)``."""
    # The checks of load_point_clouds, so that a file written is a file that loads.
    poses = _finite(real_array(poses, "poses must be a numeric (N, 3) array"), "poses")
    if poses.ndim != 2 or poses.shape[1] != 3 or poses.shape[0] != len(clouds):
        raise ValueError(f"poses must have shape ({len(clouds)}, 3), got {poses.shape}")
    arrays = [_cloud(c, i) for i, c in enumerate(clouds)]
    data = {"points": np.concatenate(arrays) if arrays else np.zeros((0, 2)),
            "counts": np.array([len(a) for a in arrays], np.int64), "poses": poses}
    if odometry is not None:
        odom = _finite(real_array(odometry, "odometry must be a numeric (N, 3) array"), "odometry")
        if odom.shape != poses.shape:
            raise ValueError(f"odometry must have shape {poses.shape} (dx, dy, dtheta per scan), got {odom.shape}")
        data["odometry"] = odom

    def write(f) -> None:
        buf = io.BytesIO()
        np.savez_compressed(buf, **data)
        f.write(buf.getvalue())

    return atomic_write(path, write)


def load_point_clouds(path: "str | Path") -> tuple[list[np.ndarray], np.ndarray, np.ndarray | None]:
    """Read a point-cloud file: (clouds, poses, odometry or None), validated."""
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as z:
            files = set(z.files)
            missing = {"points", "counts", "poses"} - files
            if missing:
                raise ValueError(f"{path}: not a point-cloud file, missing {sorted(missing)} "
                                 "(expected points (P, 2), counts (N,), poses (N, 3))")
            points, counts, poses = z["points"], z["counts"], z["poses"]
            odom = z["odometry"] if "odometry" in files else None
    except (OSError, EOFError) as exc:
        raise ValueError(f"cannot read {path} as .npz: {exc}") from exc
    if not np.issubdtype(counts.dtype, np.integer):
        raise ValueError(f"{path}: counts must be integers (returns per scan, int64), got dtype {counts.dtype}")
    n = counts.shape[0] if counts.ndim == 1 else -1
    if points.ndim != 2 or points.shape[1] != 2:
        raise ValueError(f"{path}: points must have shape (P, 2), got {points.shape}")
    # Each count at most P before summing: int64 counts near 2**63 would wrap to the sum.
    if n < 0 or np.any(counts < 0) or np.any(counts > points.shape[0]) or counts.sum() != points.shape[0]:
        raise ValueError(f"{path}: counts must be (N,) non-negative and sum to {points.shape[0]} points")
    if poses.shape != (n, 3):
        raise ValueError(f"{path}: poses must have shape ({n}, 3), got {poses.shape}")
    if odom is not None and odom.shape != (n, 3):
        raise ValueError(f"{path}: odometry must have shape ({n}, 3), got {odom.shape}")
    for name, arr in (("points", points), ("poses", poses), ("odometry", odom)):
        if arr is None:
            continue
        if not (np.issubdtype(arr.dtype, np.floating) or np.issubdtype(arr.dtype, np.integer)):
            raise ValueError(f"{path}: {name} must be real numbers (float64), got dtype {arr.dtype}")
        _finite(arr, f"{path}: {name}")
    clouds = np.split(points, np.cumsum(counts)[:-1]) if n else []
    return clouds, poses, odom


def convert_airsim(clouds: Sequence[np.ndarray], poses_ned: np.ndarray, path: "str | Path",
                   origin: tuple[float, float] = (0.0, 0.0)) -> Path:
    """Convert the paper's AirSim recordings to a point-cloud file.

    AirSim gives each scan as an ``(n_i, 2)`` array in the vehicle frame with x forward and
    **y right**, and poses ``(x, y, yaw)`` in an NED world frame (x north, y east, yaw
    clockwise from north). This package uses x forward / y left in the robot frame and an
    ENU-like world frame (x east, y north, θ counter-clockwise from +x), so
    ``y_left = -y_right``, ``x_world = y_ned - origin_x``, ``y_world = x_ned - origin_y`` and
    ``θ = π/2 - yaw``. ``origin`` is the NED->map offset in metres (the map's lower-left
    corner, expressed as (east, north)).
    """
    poses_ned = np.asarray(poses_ned, dtype=np.float64)
    if poses_ned.ndim != 2 or poses_ned.shape[1] != 3:
        raise ValueError(f"poses_ned must have shape (N, 3) = (x, y, yaw), got {poses_ned.shape}")
    if len(clouds) != poses_ned.shape[0]:
        raise ValueError(f"{len(clouds)} clouds but {poses_ned.shape[0]} poses")
    ours = [np.column_stack([c[:, 0], -c[:, 1]]) for c in (_cloud(c, i) for i, c in enumerate(clouds))]
    theta = np.angle(np.exp(1j * (math.pi / 2 - poses_ned[:, 2])))  # wrap to (-pi, pi]
    poses = np.column_stack([poses_ned[:, 1] - origin[0], poses_ned[:, 0] - origin[1], theta])
    return save_point_clouds(path, ours, poses)


def load_episode(path: "str | Path", occupancy_map: OccupancyMap, spec: LidarSpec | None = None) -> Episode:
    """An :class:`Episode` from a point-cloud file or a ``beliefloc collect`` dataset, on
    ``occupancy_map``.

    A pose outside the map is an error. Up to :data:`WALL_TOLERANCE` (5 %) of the poses may
    lie in occupied cells, with a warning giving their number: a real robot's poses near a
    wall fall in occupied cells once its map is coarsened (by default a cell is occupied
    when any of its pixels is, :meth:`OccupancyMap.resample`), and refusing the whole
    recording for them would leave it unusable. They are kept, with their wall cell as the
    truth, so a localizer that puts no mass on walls scores top-1 0 and the floor
    log-likelihood on them. More poses in walls are an error: the data does not match the
    map (wrong map, origin or frame). Counts must be integers and points, poses and
    odometry finite."""
    spec = LidarSpec.coerce(spec)
    path = Path(path)
    if not path.exists():
        raise ValueError(f"dataset {path} does not exist")
    # By content, not by name: save_point_clouds writes under any name (a "clouds.pc" was
    # read as a dataset shard and refused).
    if path.is_file() and _is_point_cloud_file(path):
        clouds, poses, odom = load_point_clouds(path)
        scans = (np.stack([scan_from_points(c, spec) for c in clouds]) if clouds
                 else np.zeros((0, spec.bins), np.float32))
        protocol = "dataset:pointclouds"
    else:
        scans, poses, spec, odom = _load_collected(path, occupancy_map, spec)
        protocol = "dataset"
    if len(poses) == 0:
        raise ValueError(f"{path} holds no samples")
    cells = occupancy_map.cells_of(poses[:, :2])
    h, w = occupancy_map.shape
    inside = (cells[:, 0] >= 0) & (cells[:, 0] < h) & (cells[:, 1] >= 0) & (cells[:, 1] < w)
    if not inside.all():
        raise ValueError(f"{path}: {int((~inside).sum())} of {len(poses)} poses lie outside map "
                         f"{occupancy_map.name!r} {occupancy_map.shape}: the data does not match the map")
    in_wall = occupancy_map.grid[cells[:, 0], cells[:, 1]] == 1
    n_wall = int(in_wall.sum())
    if n_wall > WALL_TOLERANCE * len(poses):
        raise ValueError(f"{path}: {n_wall} of {len(poses)} poses ({n_wall / len(poses):.0%}) are inside walls "
                         f"of {occupancy_map.name!r}, more than the {WALL_TOLERANCE:.0%} tolerated near walls; "
                         "the data does not match the map (wrong map, origin or frame?)")
    if n_wall:
        first = ", ".join(str(i) for i in np.flatnonzero(in_wall)[:5])
        warnings.warn(f"{path}: {n_wall} of {len(poses)} poses (index {first}{', ...' if n_wall > 5 else ''}) "
                      f"lie in occupied cells of {occupancy_map.name!r}; they are scored against those cells "
                      f"(tolerated up to {WALL_TOLERANCE:.0%}: poses near walls on a coarsened map)",
                      stacklevel=2)
    return Episode(occupancy_map, spec, scans.astype(np.float32), poses, cells,
                   np.zeros_like(poses) if odom is None else odom, protocol=protocol,
                   meta={"source": str(path)})


def _is_point_cloud_file(path: Path) -> bool:
    try:
        with np.load(path, allow_pickle=False) as z:
            return "points" in z.files and "counts" in z.files
    except Exception:
        return False


def _load_collected(path: Path, occupancy_map: OccupancyMap, spec: LidarSpec):
    """Scans and poses of a ``beliefloc collect`` dataset taken on ``occupancy_map``."""
    from ..data.format import load_dataset

    ds = load_dataset(path)
    if ds.n_maps != 1 or not np.array_equal(ds.grids[0], occupancy_map.grid):
        shapes = sorted({tuple(g.shape) for g in ds.grids})
        raise ValueError(f"{path} was collected on {ds.n_maps} map(s) of shape {shapes}, not on "
                         f"{occupancy_map.name!r} {occupancy_map.shape}: map/dataset mismatch")
    if ds.spec.bins != spec.bins:
        raise ValueError(f"{path} has {ds.spec.bins}-bin scans; the evaluation expects {spec.bins}")
    return np.asarray(ds.scans), np.asarray(ds.poses, dtype=np.float64), ds.spec, None
