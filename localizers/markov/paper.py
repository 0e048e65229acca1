"""The report's Markov baseline (appendix IX.2), ``markov`` mode ``"paper"``.

What the report does, and how it maps onto this package:

* **State**: (cell, heading), 8 headings pointing at the 8 neighbouring cells. Here heading
  ``k`` is ``theta_k = k * pi/4`` counter-clockwise from +x (k = 0..7: E, NE, N, NW, W, SW, S,
  SE), the same convention as the beam mode; N is +y, i.e. increasing row (row 0 = lowest y).
* **Expected range per heading** ``rhat(cell, d)``: from the *cell centre* along compass
  direction ``d`` by the original grid walk: step 1, 2, ... cells along (drow, dcol) until
  the first occupied cell (or the grid's edge: outside is occupied here, the original
  stopped one cell short of a free border), ``n`` steps: ``n*s - s/2`` along an axis,
  ``sqrt(2)*(n*s - s/2)`` diagonally (to the near corner of the blocking diagonal cell;
  the diagonal walk passes through cell corners, as in the original). A range beyond the
  LiDAR's max range becomes -1, as AirSim reports.
* **Sections**: the scan is cut into 8 sections of 45° (90 bins at 720 bins), section ``j``
  centred on the robot-relative direction ``j * pi/4``: bins whose centre is within
  ±22.5° of it (section 0 = bins 315..404, straight ahead). This is our reading of "expected
  range per heading" for a 45° section: *all* beams of section ``j`` are compared with the
  single range ``rhat`` along the section's central compass direction, exactly as the
  original code did (its sections were also centred on the compass directions). So
  state (cell, k) compares section ``j`` with ``rhat(cell, (k + j) mod 8)``.
* **Perception model**: binned Gaussian with std ``sigma`` (30 m) and bins of width
  ``bin_width`` = map diagonal / 21, ``sqrt((s(H+1))^2 + (s(W+1))^2) / 21`` (the original's
  formula, H, W including the border). A beam with difference ``d = |z - rhat|`` (m; both
  may be -1 and are compared *as numbers*) falls in bin ``i = floor(d / bin_width)`` and has
  ``p = Phi((i + 1/2) bw / sigma) - Phi((i - 1/2) bw / sigma)`` (floored at 1e-300). ``original_binning=True``
  reproduces the code's misplaced parenthesis ``floor(d) / bw`` (floor in metres).
* **Heading shift between sections**: the report updates section by section, and between
  two sections shifts the belief by one heading, ``Bel(theta) <- Bel(theta - 1)``
  (eq. 6), so that the layer compared with the next section's direction carries the
  evidence of the previous ones. Our scan bins run **counter-clockwise**, so the next
  section lies 45° counter-clockwise and the shift is counter-clockwise (k -> k + 1); the
  original code shifted clockwise because it assumed its scan indices ran clockwise. After
  the 8 sections (and a final eighth shift that restores the labels) layer ``k`` holds
  ``prod_j prod_{b in section j} p(z_b | rhat(cell, (k + j) mod 8))``, which is what
  :meth:`PaperModel.loglik` computes directly. The original also zeroed all headings but
  the current one after every update (treating the heading as known); the appendix does
  not, and neither do we: the heading is marginalized, which the random-yaw data needs.

The vectorization: within a section every beam meets the same ``rhat``, and there are
only a handful of distinct ``rhat`` values on a map, so the section sums are computed
once per distinct value (``(8 sections, U values)``) and gathered for every state.
:func:`paper_loglik_kernel` does both in one compiled pass (the per-call cost of a dozen
numpy operations dominated on these small tables); the tests check it against a loop over
states and beams and against the same two steps written in numpy.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from beliefloc_gym.lidar import LidarSpec
from beliefloc_gym.checks import check_bool, check_int, check_real
from beliefloc_gym.maps import OccupancyMap

from ..base import check_scan
from .model import check_every_bin_has_a_ray, normal_interval

__all__ = ["PaperModel", "compass_ranges", "paper_sections", "DIRECTIONS"]

#: Range-difference bins the likelihood table may have (each costs a normal-CDF evaluation).
MAX_KEYS = 1_000_000

DIRECTIONS: tuple[tuple[int, int], ...] = ((0, 1), (1, 1), (1, 0), (1, -1), (0, -1), (-1, -1), (-1, 0), (-1, 1))
"""(drow, dcol) of headings k = 0..7 (E, NE, N, NW, W, SW, S, SE); row increases with y."""


def compass_ranges(occupancy_map: OccupancyMap, max_range: float) -> np.ndarray:
    """``(8, H, W)`` expected range (m) from each cell centre along the 8 compass
    directions by the original grid walk; -1 beyond ``max_range``; 0 on occupied cells."""
    grid = occupancy_map.grid
    h, w = grid.shape
    s = occupancy_map.cell_size
    out = np.zeros((8, h, w))
    rows, cols = np.nonzero(grid == 0)
    for k, (dr, dc) in enumerate(DIRECTIONS):
        steps = np.zeros(rows.size, dtype=np.int64)
        open_ = np.ones(rows.size, dtype=bool)
        for i in range(1, max(h, w) + 1):
            r, c = rows + i * dr, cols + i * dc
            inside = (r >= 0) & (r < h) & (c >= 0) & (c < w)
            blocked = ~inside
            blocked[inside] = grid[r[inside], c[inside]] != 0
            newly = open_ & blocked
            steps[newly] = i
            open_ &= ~blocked
            if not open_.any():
                break
        dist = steps * s - s / 2
        if dr != 0 and dc != 0:
            dist = math.sqrt(2.0) * dist
        out[k, rows, cols] = np.where(dist > max_range, -1.0, dist)
    return out


@nb.njit(cache=True, nogil=True)
def paper_loglik_kernel(z, sec_of, values, div, log_p, value_idx, direction, out):
    """out[k, f] = sum_j T[j, value_idx[direction[k, j], f]] (direction = (k + j) mod 8) with
    T[j, u] = sum_{b in section j} log_p[floor(|z_b - values[u]| / div)];
    ``sec_of[b]`` is the section of bin b (-1: in none)."""
    U = values.size
    T = np.zeros((8, U))
    for b in range(z.size):
        j = sec_of[b]
        if j < 0:
            continue
        for u in range(U):
            T[j, u] += log_p[int(math.floor(abs(z[b] - values[u]) / div))]
    F = value_idx.shape[1]
    for k in range(direction.shape[0]):
        for f in range(F):
            acc = 0.0
            for j in range(8):
                acc += T[j, value_idx[direction[k, j], f]]
            out[k, f] = acc
    return out


def paper_sections(spec: LidarSpec) -> list[np.ndarray]:
    """Bin indices of the 8 scan sections; section j is centred on the robot-relative
    angle ``j * pi/4`` (counter-clockwise) and holds the bins whose centre lies within
    ``[-pi/8, pi/8)`` of it."""
    c = spec.bin_centers()
    out = []
    for j in range(8):
        rel = np.mod(c - j * math.pi / 4 + math.pi / 8 + 1e-12, 2 * math.pi)
        out.append(np.flatnonzero(rel < math.pi / 4))
    return out


def paper_bin_width(occupancy_map: OccupancyMap, n_bins: int = 21) -> float:
    """The original bin width (m): ``sqrt((s(H+1))^2 + (s(W+1))^2) / n_bins``."""
    h, w = occupancy_map.shape
    s = occupancy_map.cell_size
    return math.sqrt((s * (h + 1)) ** 2 + (s * (w + 1)) ** 2) / n_bins


class PaperModel:
    """The appendix's perception model over cells × 8 headings (module docstring).

    Parameters: ``sigma`` (m, 30), ``n_bins`` (21: sets ``bin_width`` = diagonal / n_bins
    unless ``bin_width`` (m) is given), ``original_binning`` (floor in metres, the code's
    slip).
    """

    K = 8

    def __init__(self, occupancy_map: OccupancyMap, spec: LidarSpec, *, sigma: float = 30.0,
                 n_bins: int = 21, bin_width: float | None = None, original_binning: bool = False) -> None:
        check_every_bin_has_a_ray(spec)
        self.sigma = check_real("sigma", sigma, 0.0, low_open=True, unit="metres")
        n_bins = check_int("n_bins", n_bins, 1)
        self.map = occupancy_map
        self.spec = spec
        self.bin_width = check_real("bin_width", paper_bin_width(occupancy_map, n_bins) if bin_width is None
                                    else bin_width, 0.0, low_open=True, unit="metres")
        self.original_binning = check_bool("original_binning", original_binning)
        self.rhat = compass_ranges(occupancy_map, spec.max_range)      # (8, H, W)
        self.sections = paper_sections(spec)
        self.free = occupancy_map.free_mask
        vals = self.rhat[:, self.free]                                   # (8, F)
        self.values, inv = np.unique(vals, return_inverse=True)         # distinct rhat (m)
        self.value_idx = np.ascontiguousarray(inv.reshape(vals.shape), dtype=np.int64)   # (8, F)
        # Bin keys are floor(|d| / div): the appendix's floor(d / bw), or the code's floor(d) slip.
        self._div = 1.0 if self.original_binning else self.bin_width
        # log p as a function of the integer bin key; |z - rhat| <= max_range + 1.
        top = spec.max_range + 1.0 + 1.0
        if top / self._div > MAX_KEYS:
            raise ValueError(f"bins of {self._div:g} m cut the {top:g} m of possible range differences (max_range "
                             f"+ 2 m) into more than {MAX_KEYS:,}; use a bin_width of at least {top / MAX_KEYS:.3g} m "
                             f"(the paper's is the map diagonal / 21) or a shorter max_range")
        n_keys = int(math.floor(top / self._div)) + 2
        centre = np.arange(n_keys, dtype=np.float64) * self._div
        bw, sg = self.bin_width, self.sigma
        p = normal_interval((centre - bw / 2) / sg, (centre + bw / 2) / sg)
        # Only a sigma far below the paper's underflows; floor it so no state is ruled out.
        self.log_p = np.log(np.maximum(p, 1e-300))
        # Section j meets direction (k + j) mod 8 in heading state k.
        self._dir = (np.arange(self.K)[:, None] + np.arange(8)[None, :]) % 8   # (K, j) int64
        self._sec_of = np.full(spec.bins, -1, dtype=np.int64)                   # section of each bin
        for j, sec in enumerate(self.sections):
            self._sec_of[sec] = j

    def keys(self, diff: np.ndarray) -> np.ndarray:
        """Integer bin key of absolute differences (m)."""
        return np.floor(np.abs(diff) / self._div).astype(np.int64)

    def loglik(self, scan: np.ndarray, checked: bool = False) -> np.ndarray:
        """``(8, F)`` log-likelihood of heading states × free cells (row-major order).
        ``checked=True``: ``scan`` already passed :func:`localizers.check_scan` (the kernel
        indexes its tables by the scan's values and length)."""
        if not checked:
            scan = check_scan(scan, self.spec)
        z = np.ascontiguousarray(scan, dtype=np.float64)
        out = np.empty((self.K, self.value_idx.shape[1]))
        return paper_loglik_kernel(z, self._sec_of, self.values, self._div, self.log_p, self.value_idx,
                                   self._dir, out)
