"""Input features of the neural localizers (numpy/numba only; no torch here).

* :func:`normalize_scans` — the scan normalization stored in every checkpoint:
  returns scaled by ``1 / max_range`` into [0, 1], "no return" kept at ``-1`` (the paper's
  representation, DESIGN §3).
* :func:`scan_sector_features` — the generalizing network's view of a scan: per bin a
  *hit* flag and a *proximity* ``hit * (1 - r / max_range)``, grouped into ``A`` angular
  sectors of ``bins / A`` bins.
* :func:`polar_map_features` — the generalizing network's view of a map: for every free
  cell and every world-frame sector, what an exact LiDAR would see from a few points of the
  cell (its centre and four points offset along and across the sector direction) at a few
  angles inside the sector, with the same hit/proximity encoding. Computed once per map
  with the exact grid ray-marcher.
"""

from __future__ import annotations

import math
from typing import Any, Mapping

import numba as nb
import numpy as np

from beliefloc_gym.checks import check_real
from beliefloc_gym.lidar.grid_cast import cast_ray

__all__ = ["normalize_scans", "check_scan_norm", "SCAN_NORM", "scan_sector_features", "polar_map_features",
           "POLAR_OFFSETS", "polar_feature_size", "quantize_map_features", "dequantize_map_features"]

SCAN_NORM = "range_scale"


def scan_norm_config(max_range: float) -> dict[str, Any]:
    """The JSON description of :func:`normalize_scans` stored in a checkpoint."""
    return {"kind": SCAN_NORM, "scale": 1.0 / float(max_range), "no_return": -1.0}


def check_scan_norm(norm: Any) -> None:
    """Raise ValueError unless ``norm`` is a description :func:`normalize_scans` can apply:
    ``{"kind": "range_scale", "scale": finite > 0, "no_return": finite}``."""
    expected = f'{{"kind": "{SCAN_NORM}", "scale": a number > 0, "no_return": a number}}'
    if not isinstance(norm, Mapping):
        raise ValueError(f"scan normalization must be {expected}, got {type(norm).__name__} {norm!r}")
    if norm.get("kind") != SCAN_NORM:
        raise ValueError(f"unknown scan normalization {norm.get('kind')!r}; expected {expected}")
    for key, low in (("scale", 0.0), ("no_return", None)):
        try:
            check_real(key, norm.get(key), low, low_open=True)
        except (TypeError, ValueError):
            raise ValueError(f"scan normalization {key!r} is {norm.get(key)!r}; expected {expected}") from None


def normalize_scans(scans: np.ndarray, norm: Mapping[str, Any]) -> np.ndarray:
    """``(N, bins)`` scans (m, -1 = none) -> float32 network input (see module doc)."""
    check_scan_norm(norm)
    # C order: a Fortran-ordered batch reached torch as a strided tensor, whose products
    # round differently (the same scans gave beliefs 5e-8 apart)
    s = np.ascontiguousarray(scans, dtype=np.float32)
    return np.where(s >= 0, s * np.float32(norm["scale"]), np.float32(norm["no_return"]))   # float32, C order


def scan_sector_features(scans: np.ndarray, max_range: float, sectors: int) -> np.ndarray:
    """``(N, bins)`` scans -> ``(N, sectors, 2 * bins / sectors)`` float32: per bin of a sector
    its hit flag then its proximity ``1 - r / max_range`` (0 without a return)."""
    s = np.asarray(scans, dtype=np.float32)
    n, bins = s.shape
    if bins % sectors:
        raise ValueError(f"{bins} scan bins cannot be split into {sectors} equal sectors")
    hit = (s >= 0).astype(np.float32)
    prox = hit * np.clip(1.0 - s / np.float32(max_range), 0.0, 1.0)
    per = bins // sectors
    return np.concatenate([hit.reshape(n, sectors, per), prox.reshape(n, sectors, per)], axis=-1)


# Points of a cell the map features look from: centre, then +-along and +-across the
# sector direction, as fractions of the cell size.
POLAR_OFFSETS = ((0.0, 0.0), (0.3, 0.0), (-0.3, 0.0), (0.0, 0.3), (0.0, -0.3))


@nb.njit(cache=True, nogil=True)
def _polar_kernel(grid, x0, y0, s, min_range, max_range, sectors, sub, offsets, out):
    h, w = grid.shape
    npts = offsets.shape[0]
    width = 2.0 * math.pi / sectors
    for r in range(h):
        for c in range(w):
            if grid[r, c] != 0:
                continue
            cx = x0 + (c + 0.5) * s
            cy = y0 + (r + 0.5) * s
            for a in range(sectors):
                phi = -math.pi + (a + 0.5) * width
                ux, uy = math.cos(phi), math.sin(phi)
                k = 0
                for p in range(npts):
                    px = cx + (offsets[p, 0] * ux - offsets[p, 1] * uy) * s
                    py = cy + (offsets[p, 0] * uy + offsets[p, 1] * ux) * s
                    for q in range(sub):
                        ang = phi + ((q + 0.5) / sub - 0.5) * width
                        d = cast_ray(grid, x0, y0, s, px, py, math.cos(ang), math.sin(ang), max_range)
                        if min_range <= d <= max_range:     # what the scan's bins keep
                            out[r, c, a, k] = 1.0
                            out[r, c, a, k + 1] = 1.0 - d / max_range
                        k += 2
    return out


def polar_feature_size(sub: int) -> int:
    """Values per cell and world sector of :func:`polar_map_features`: a return flag and
    ``1 - range / max_range`` for each of ``sub`` rays from each of the POLAR_OFFSETS."""
    return 2 * len(POLAR_OFFSETS) * sub


def quantize_map_features(features: np.ndarray) -> np.ndarray:
    """Polar map features (in [0, 1]) as uint8 steps of 1/255. Training keeps them so (a
    quarter of the memory), so inference reads them the same way: the network sees the
    values it was trained on (unrounded ones moved single beliefs by up to 0.006)."""
    return np.round(features * 255.0).astype(np.uint8)


def dequantize_map_features(quantized: Any) -> Any:
    """A torch uint8 tensor of :func:`quantize_map_features` as the float32 values the
    network takes (duck-typed: this module does not import torch)."""
    return quantized.float() / 255.0


def polar_map_features(grid: np.ndarray, cell_size: float, max_range: float, sectors: int,
                       sub: int = 2, origin: tuple[float, float] = (0.0, 0.0),
                       min_range: float = 0.0) -> np.ndarray:
    """``(H, W, sectors, 2 * len(POLAR_OFFSETS) * sub)`` float32 (zeros on occupied cells).
    A ray counts as a return when it hits within ``[min_range, max_range]`` m, as a scan bin
    does (:func:`beliefloc_gym.lidar.grid_cast.bin_ranges`).

    World sector ``a`` is centred on the world angle ``-pi + (a + 0.5) * 2 pi / sectors``,
    the same layout as scan sectors in the robot frame, so a robot with heading
    ``k * 2 pi / sectors`` sees world sector ``(j + k) mod sectors`` in its scan sector ``j``.
    """
    g = np.ascontiguousarray(grid, dtype=np.uint8)
    h, w = g.shape
    f = polar_feature_size(sub)
    out = np.zeros((h, w, sectors, f), dtype=np.float32)
    offs = np.asarray(POLAR_OFFSETS, dtype=np.float64)
    return _polar_kernel(g, float(origin[0]), float(origin[1]), float(cell_size), float(min_range),
                         float(max_range), int(sectors), int(sub), offs, out)
