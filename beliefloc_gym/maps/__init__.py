"""Occupancy maps: the `OccupancyMap` type, loaders, built-ins and seeded generators."""

from .generators import generate_map, kruskal_maze, random_clutter, random_rooms
from .io import builtin_map, builtin_names, load_map, load_ros_map, parse_ascii, ros_occupancy
from .occupancy import OccupancyMap, validate_grid

__all__ = [
    "OccupancyMap", "validate_grid", "builtin_map", "builtin_names", "load_map", "load_ros_map",
    "parse_ascii", "ros_occupancy", "generate_map", "kruskal_maze", "random_clutter", "random_rooms",
]
