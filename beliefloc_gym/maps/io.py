"""Loading maps: built-ins, ROS map_server YAML + image, plain images, ``.npy``, ASCII.

Every loader returns an :class:`OccupancyMap` in the package convention (row 0 = lowest y),
so image files, whose first row is the *top*, are flipped on load.
"""

from __future__ import annotations

import math
from importlib import resources
from pathlib import Path
from typing import Literal

import numpy as np

from ..checks import check_real, yaml_number
from .occupancy import OccupancyMap

__all__ = ["builtin_map", "builtin_names", "load_map", "load_ros_map", "ros_occupancy", "parse_ascii"]

_DATA = "beliefloc_gym.maps"

# name -> (file, cell size in metres). The paper maps include their border walls.
_BUILTINS: dict[str, tuple[str, float]] = {
    "paper-10x10": ("paper_10x10.npy", 10.0),
    "paper-50x50": ("paper_50x50.npy", 2.0),
    "lse-arena": ("lse_arena.yaml", 0.0),  # ROS map; cell size from its YAML
}

UnknownAs = Literal["occupied", "free"]


def builtin_names() -> list[str]:
    """Names accepted by :func:`builtin_map`."""
    return sorted(_BUILTINS)


def builtin_map(name: str) -> OccupancyMap:
    """One of the shipped maps: ``paper-10x10`` (12x12, 10 m cells), ``paper-50x50``
    (56x56, 2 m cells) or ``lse-arena`` (a small real ROS map, 0.05 m cells)."""
    if name not in _BUILTINS:
        raise ValueError(f"unknown built-in map {name!r}; available: {', '.join(builtin_names())}")
    fname, cell = _BUILTINS[name]
    ref = resources.files(_DATA).joinpath("data", fname)
    with resources.as_file(ref) as path:
        if fname.endswith(".yaml"):
            m = load_ros_map(path)
            return OccupancyMap(m.grid, m.cell_size, m.origin, name=name)
        grid = np.load(path, allow_pickle=False)
    return OccupancyMap(grid, cell_size=cell, origin=(0.0, 0.0), name=name)


def load_map(
    source: "str | Path | OccupancyMap",
    cell_size: float | None = None,
    *,
    threshold: float = 0.0,
    unknown: UnknownAs = "occupied",
    source_cell_size: float = 1.0,
    origin: tuple[float, float] = (0.0, 0.0),
) -> OccupancyMap:
    """Load a map from a built-in name or a file, optionally resampled to ``cell_size``.

    Sources: a built-in name (see :func:`builtin_names`), a ROS map_server ``.yaml``, an
    image (``.pgm .png .bmp .jpg``: dark = occupied, read with ROS default thresholds),
    a ``.npy`` 0/1 array, or an ASCII ``.txt`` (``#`` occupied, ``.`` or space free, rows of
    equal width, top row = highest y; see :func:`parse_ascii`). Files without their own
    resolution use ``source_cell_size`` and ``origin``.
    ``cell_size`` coarsens the map with :meth:`OccupancyMap.resample` and ``threshold``
    (in [0, 1), checked for every source like ``unknown``).
    ``unknown`` (how ROS's unknown pixels count) applies to ``.yaml`` and image files; a
    built-in map or an :class:`OccupancyMap` has no unknown cells, but a bad value is an
    error for every source, so that a typo does not wait for the first image to show up.
    """
    if unknown not in ("occupied", "free"):
        raise ValueError(f"unknown must be 'occupied' or 'free', got {unknown!r}")
    if cell_size is not None:
        cell_size = check_real("cell_size", cell_size, 0.0, low_open=True, unit="metres")
    # as resample checks it: a map already at cell_size (or none given) skips resample
    threshold = check_real("threshold", threshold, 0.0, 1.0, high_open=True)
    if isinstance(source, OccupancyMap):
        m = source
    elif isinstance(source, str) and source in _BUILTINS:
        m = builtin_map(source)
    elif isinstance(source, (str, Path)):
        path = Path(source)
        if not path.exists():
            raise ValueError(
                f"map {str(source)!r} is neither a built-in ({', '.join(builtin_names())}) "
                "nor an existing file"
            )
        suffix = path.suffix.lower()
        name = path.stem
        if suffix in (".yaml", ".yml"):
            m = load_ros_map(path, unknown=unknown)
        elif suffix == ".npy":
            try:
                grid = np.load(path, allow_pickle=False)
            except Exception as exc:  # numpy raises several types for corrupt files
                raise ValueError(f"cannot read {path} as a .npy array: {exc}") from exc
            m = OccupancyMap(grid, source_cell_size, origin, name=name)
        elif suffix == ".txt":
            try:
                text = path.read_text()
            except (OSError, UnicodeDecodeError) as exc:   # a folder, unreadable, not UTF-8
                raise ValueError(f"cannot read ASCII map {path}: {exc}") from exc
            m = OccupancyMap(parse_ascii(text), source_cell_size, origin, name=name)
        elif suffix in (".pgm", ".png", ".bmp", ".jpg", ".jpeg", ".tif", ".tiff", ".gif"):
            grid = ros_occupancy(_read_image(path), unknown=unknown)
            m = OccupancyMap(grid, source_cell_size, origin, name=name)
        else:
            raise ValueError(
                f"unsupported map file type {suffix!r} for {path}; expected .yaml, an image, "
                ".npy or .txt"
            )
    else:
        raise TypeError(f"map must be a name, a path or an OccupancyMap, got {type(source).__name__}")
    if cell_size is not None and not math.isclose(cell_size, m.cell_size):
        m = m.resample(cell_size, threshold=threshold)
    return m


def parse_ascii(text: str) -> np.ndarray:
    """ASCII art -> grid: ``#`` occupied, ``.`` or space free; first line is the top.

    Empty lines before the first and after the last row are ignored; every other line is
    a row, so a line of spaces is a row of free cells. All rows must have the same width:
    a short row is ambiguous (a trimmed run of free spaces, or a missing wall), so it
    raises ``ValueError`` instead of being padded.
    """
    if not isinstance(text, str):
        raise TypeError(f"ASCII map must be a str, got {type(text).__name__}")
    lines = text.splitlines()
    filled = [i for i, ln in enumerate(lines) if ln]
    if not filled:
        raise ValueError("ASCII map is empty")
    first = filled[0]
    lines = lines[first:filled[-1] + 1]
    width = len(lines[0])
    for i, ln in enumerate(lines):
        if len(ln) != width:
            raise ValueError(
                f"ASCII map rows must all have the same width: the first row has {width} "
                f"characters, line {first + i + 1} has {len(ln)}: {ln!r} (write free cells "
                "as '.' and walls as '#' to the full width)"
            )
    chars = np.array([list(ln) for ln in lines])
    bad = ~np.isin(chars, ["#", ".", " "])
    if np.any(bad):
        raise ValueError(
            f"ASCII map may contain only '#' (occupied) and '.' or ' ' (free); found "
            f"{sorted(set(chars[bad].tolist()))}"
        )
    return (chars == "#").astype(np.uint8)[::-1].copy()


def _read_image(path: Path) -> tuple[np.ndarray, np.ndarray | None]:
    """Grey levels (0..255, top row first) and alpha (or None) of an image file."""
    from PIL import Image, UnidentifiedImageError

    # Pillow reports truncated or malformed files as OSError, SyntaxError or (older
    # versions, e.g. a PGM shorter than its header says) ValueError; all mean "unreadable".
    try:
        with Image.open(path) as img:
            img.load()
            img = img.copy()
    except (UnidentifiedImageError, OSError, SyntaxError, ValueError,
            Image.DecompressionBombError) as exc:
        raise ValueError(f"cannot read map image {path}: {exc}") from exc
    # Checked first: convert() clips levels above 255, and a 16-bit PNG with a tRNS chunk
    # (transparency) would otherwise be converted to RGBA without a word.
    if img.mode in ("I", "F") or img.mode.startswith("I;16"):
        raise ValueError(f"{path}: {img.mode} images are not supported; use 8-bit")
    if img.mode in ("RGBA", "LA", "PA") or "transparency" in img.info:
        rgba = np.asarray(img.convert("RGBA"), dtype=np.float64)
        grey = rgba[..., :3].mean(axis=-1)
        alpha = rgba[..., 3]
    else:
        grey = np.asarray(img.convert("RGB"), dtype=np.float64).mean(axis=-1)
        alpha = None
    return grey, alpha


_MODES = ("trinary", "scale", "raw")


def _check_classification(mode: object, occupied_thresh: float, free_thresh: float) -> None:
    if mode not in _MODES:
        raise ValueError(f"mode must be 'trinary', 'scale' or 'raw', got {mode!r}")
    if not (0.0 <= free_thresh <= occupied_thresh <= 1.0):
        raise ValueError(
            f"need 0 <= free_thresh <= occupied_thresh <= 1, got free_thresh={free_thresh}, "
            f"occupied_thresh={occupied_thresh}"
        )


def ros_occupancy(
    image: tuple[np.ndarray, np.ndarray | None],
    *,
    negate: bool = False,
    occupied_thresh: float = 0.65,
    free_thresh: float = 0.196,
    mode: str = "trinary",
    unknown: UnknownAs = "occupied",
) -> np.ndarray:
    """Classify image pixels the way ROS ``map_server`` does, then flip to row 0 = bottom.

    ``p = (255 - v) / 255`` (``v`` the grey level, inverted first when ``negate``);
    ``p > occupied_thresh`` is occupied, ``p < free_thresh`` free, the rest unknown. In mode
    ``trinary`` an image with alpha has ``v = (3 grey + alpha) / 4``, the mean of R, G, B
    and alpha, as in ROS 1 and nav2 (a transparent white pixel is ``p = 0.25``).
    Mode ``scale``: in-between pixels are kept as occupancy ``1 + 98 r`` (ROS 1),
    ``r = (p - free)/(occ - free)``, and count as occupied from 50 up, i.e. from ``r >= 1/2``
    (nav2's ``round(100 r)`` reaches 50 from ``r = 0.495``); only (semi-)transparent ones
    are unknown.
    Mode ``raw``: the grey level *is* the occupancy in percent (0..100, other values
    unknown; ``negate`` is ignored, as in nav2), compared to the same thresholds. Unknown
    becomes ``unknown``.
    """
    grey, alpha = image
    _check_classification(mode, occupied_thresh, free_thresh)
    if unknown not in ("occupied", "free"):
        raise ValueError(f"unknown must be 'occupied' or 'free', got {unknown!r}")
    v = grey.astype(np.float64)
    if mode == "raw":
        # Follows ROS 2 nav2 map_io: the grey level is the occupancy as-is (negate ignored)
        # and levels above 100 are unknown. ROS 1 map_server's image_loader.cpp differs: it
        # applies negate first and stores every level unchecked. Neither thresholds raw
        # values; this binary grid needs it, so the same thresholds as trinary apply.
        p = v / 100.0
        known = v <= 100
        occupied = known & (p > occupied_thresh)
        free = known & (p < free_thresh)
    else:
        if mode == "trinary" and alpha is not None:
            # ROS 1 map_server and nav2 average alpha in with R, G, B in trinary mode (both
            # keep it "to preserve existing behavior"); scale mode averages R, G, B only
            v = (3.0 * v + alpha) / 4.0
        if negate:
            v = 255.0 - v
        p = (255.0 - v) / 255.0
        occupied = p > occupied_thresh
        free = p < free_thresh
        if mode == "scale":
            mid = ~occupied & ~free
            opaque = np.ones_like(mid) if alpha is None else alpha >= 255
            # ROS 1's occupancy 1 + 98 r is >= 50 from r = 1/2 (99 r >= 50 made the half-way
            # pixel free)
            ratio = (p - free_thresh) / max(occupied_thresh - free_thresh, 1e-12)
            occupied = occupied | (mid & opaque & (ratio >= 0.5))
            free = free | (mid & opaque & (ratio < 0.5))
    grid = np.where(occupied, 1, np.where(free, 0, 1 if unknown == "occupied" else 0))
    return grid.astype(np.uint8)[::-1].copy()


def _field_error(path: Path, key: str, expected: str, value: object) -> ValueError:
    return ValueError(
        f"{path}: malformed ROS map field {key!r}: expected {expected}, got {value!r}"
    )


def _yaml_number(path: Path, key: str, value: object, expected: str = "a number") -> float:
    v = yaml_number(value)      # numeric text too: map_server's yaml-cpp reads 5e-2 as a number
    if v is None:
        raise _field_error(path, key, expected, value)
    return v


def load_ros_map(path: "str | Path", *, unknown: UnknownAs = "occupied") -> OccupancyMap:
    """Load a ROS ``map_server`` map: a YAML file naming an ``image`` (a path, relative to
    the YAML's folder unless absolute), its ``resolution`` (m/pixel, > 0), ``origin``
    ``[x, y]`` or ``[x, y, yaw]`` of the lower-left pixel (yaw must be 0), ``negate``
    (0, 1, true or false; default 0), ``occupied_thresh`` and ``free_thresh`` (numbers,
    ``0 <= free_thresh <= occupied_thresh <= 1``; defaults 0.65 and 0.196) and optional
    ``mode`` (``trinary``, ``scale`` or ``raw``). A field of the wrong type or out of range
    raises ``ValueError`` naming the file and the field. Unknown pixels count as occupied
    unless ``unknown="free"``."""
    import yaml

    path = Path(path)
    try:
        meta = yaml.safe_load(path.read_text())
    except (OSError, UnicodeDecodeError) as exc:
        raise ValueError(f"cannot read map YAML {path}: {exc}") from exc
    except yaml.YAMLError as exc:
        raise ValueError(f"{path} is not valid YAML: {exc}") from exc
    if not isinstance(meta, dict):
        raise ValueError(f"{path}: expected a ROS map YAML mapping, got {type(meta).__name__}")
    missing = [k for k in ("image", "resolution", "origin") if k not in meta]
    if missing:
        raise ValueError(f"{path}: ROS map YAML lacks required key(s) {missing}")

    positive = "a positive number of metres per pixel"
    resolution = _yaml_number(path, "resolution", meta["resolution"], positive)
    if resolution <= 0:
        raise _field_error(path, "resolution", positive, meta["resolution"])

    xy_yaw = "a list [x, y] or [x, y, yaw] of numbers"
    raw_origin = meta["origin"]
    if not isinstance(raw_origin, list) or len(raw_origin) not in (2, 3):
        raise _field_error(path, "origin", xy_yaw, raw_origin)
    origin = [_yaml_number(path, "origin", v, xy_yaw) for v in raw_origin]
    if len(origin) == 3 and abs(origin[2]) > 1e-9:
        raise ValueError(
            f"{path}: origin yaw {origin[2]} is not supported (grids are axis-aligned); "
            "rotate the image and set yaw to 0"
        )

    negate = meta.get("negate", 0)
    if not (isinstance(negate, int) and negate in (0, 1)):  # bool is an int: true/false pass
        raise _field_error(path, "negate", "0, 1, true or false", negate)

    occ_th = _yaml_number(path, "occupied_thresh", meta.get("occupied_thresh", 0.65))
    free_th = _yaml_number(path, "free_thresh", meta.get("free_thresh", 0.196))
    mode = meta.get("mode", "trinary")
    if not isinstance(mode, str):
        raise _field_error(path, "mode", f"one of {', '.join(map(repr, _MODES))}", mode)
    mode = mode.lower()
    try:
        _check_classification(mode, occ_th, free_th)
    except ValueError as exc:
        raise ValueError(f"{path}: {exc}") from None

    image = meta["image"]
    if not isinstance(image, str) or not image:
        raise _field_error(path, "image", "the image file name as a string", image)
    image_path = Path(image)
    if not image_path.is_absolute():
        image_path = path.parent / image_path
    if not image_path.exists():
        raise ValueError(f"{path}: image file {image_path} does not exist")
    grid = ros_occupancy(
        _read_image(image_path),
        negate=bool(negate),
        occupied_thresh=occ_th,
        free_thresh=free_th,
        mode=mode,
        unknown=unknown,
    )
    return OccupancyMap(grid, cell_size=resolution, origin=(origin[0], origin[1]), name=path.stem)
