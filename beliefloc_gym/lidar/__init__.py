"""The simulated LiDAR: its spec, two raycasters and the binning into scans."""

from .grid_cast import GridRaycaster
from .pymunk_cast import PymunkRaycaster
from .sensor import LidarSensor, Raycaster, bin_scan, scan_from_points
from .spec import NO_RETURN, LidarSpec

__all__ = [
    "LidarSpec", "NO_RETURN", "GridRaycaster", "PymunkRaycaster", "LidarSensor", "Raycaster",
    "bin_scan", "scan_from_points",
]
