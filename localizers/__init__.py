"""Pluggable localizers: scans (+ odometry) -> belief over the map's cells.

    import localizers
    loc = localizers.make("markov", mode="beam", headings=8)
    prior = loc.reset(occupancy_map, lidar_spec)
    belief = loc.update(scan)                      # one-shot
    belief = loc.update(scan, odometry=(dx, dy, dth))  # tracking
    localizers.register("mine", MyLocalizer); localizers.available()
"""

from .base import Localizer, NotResetError, check_odometry, check_scan, check_scans, normalize_belief
from .registry import ENTRY_POINT_GROUP, available, make, register, resolve

__all__ = [
    "Localizer", "NotResetError", "make", "register", "available", "resolve", "ENTRY_POINT_GROUP",
    "check_scan", "check_scans", "check_odometry", "normalize_belief",
]
