"""Pieces shared by the Markov perception models: the state lattice and small math helpers.

The filter's state is a *lattice* of positions × K headings. A lattice has ``n × n``
points per map cell (``n = 1``: the cell centres), point (i, j) at

    x = x0 + (j + 0.5) * s / n,   y = y0 + (i + 0.5) * s / n      (metres, world frame)

so point (i, j) lies in cell (i // n, j // n). A point is *valid* (can hold the robot) when
its cell is free and, optionally, it is at least ``clearance`` metres from every occupied
cell (a robot of that radius cannot be closer to a wall). Headings are
``theta_k = 2 pi k / K`` (rad, counter-clockwise from +x, DESIGN §3).
"""

from __future__ import annotations

import math

import numpy as np

from beliefloc_gym.checks import check_int, check_real
from beliefloc_gym.lidar import LidarSpec
from beliefloc_gym.maps import OccupancyMap
from beliefloc_gym.world import clear_points

__all__ = ["Lattice", "check_every_bin_has_a_ray", "log_normal_cdf", "normal_cdf", "normal_interval", "bin_dropout"]


def normal_cdf(x: np.ndarray | float) -> np.ndarray:
    """Standard normal CDF, elementwise, via ``math.erfc`` (no scipy dependency).

    ``erfc`` keeps full relative precision in the lower tail, where ``1 + erf`` would
    cancel to zero."""
    f = np.frompyfunc(lambda v: 0.5 * math.erfc(-float(v) / math.sqrt(2.0)), 1, 1)
    return np.asarray(f(np.asarray(x, dtype=np.float64)), dtype=np.float64)


def _log_normal_cdf(x: float) -> float:
    if x > 0.0:
        return math.log1p(-0.5 * math.erfc(x / math.sqrt(2.0)))      # log(1 - upper tail)
    if x > -37.0:
        return math.log(0.5 * math.erfc(-x / math.sqrt(2.0)))
    # Below -37 erfc leaves the normal floats; the asymptotic (Mills ratio) series
    # Phi(x) = phi(x)/|x| (1 - 1/x^2 + 3/x^4 - 15/x^6 + 105/x^8 - ...) is then exact to
    # ~1e-12 relative (next term 945/x^10).
    r = 1.0 / (x * x)
    series = 1.0 + r * (-1.0 + r * (3.0 + r * (-15.0 + r * 105.0)))
    return -0.5 * x * x - math.log(-x) - 0.5 * math.log(2.0 * math.pi) + math.log(series)


def log_normal_cdf(x: np.ndarray | float) -> np.ndarray:
    """``log Phi(x)`` of the standard normal CDF, elementwise, to full relative precision
    wherever it is a normal float (``log(normal_cdf(x))`` is ``-inf`` below about -38.5;
    this is finite down to x = -1.9e154, where -x^2/2 leaves the float range)."""
    f = np.frompyfunc(lambda v: _log_normal_cdf(float(v)), 1, 1)
    return np.asarray(f(np.asarray(x, dtype=np.float64)), dtype=np.float64)


def normal_interval(lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """``P(lo < X < hi)`` for a standard normal X, elementwise (``lo <= hi``), computed from
    the nearer tail with ``erfc`` so that far intervals keep their relative precision."""
    lo = np.asarray(lo, dtype=np.float64)
    hi = np.asarray(hi, dtype=np.float64)
    # Mirror intervals on the negative side: P(lo < X < hi) = P(-hi < X < -lo).
    flip = hi < 0
    a = np.where(flip, -hi, lo)
    b = np.where(flip, -lo, hi)
    qa = normal_cdf(-a)                           # P(X > a)
    qb = normal_cdf(-b)
    # With a >= 0 both tails are small and exact; straddling 0 the result is O(1) anyway.
    return qa - qb


def bin_dropout(spec: LidarSpec) -> float:
    """Chance (mean over bins) that a bin reads -1 although a wall is within range: every
    ray binned into it dropped out (``spec.dropout`` each), and, with ``angle_jitter``, the
    rays that would have been are cast off into a neighbour, as the sensor bins each ray by
    the angle it was cast at. That is ``prod_i (1 - (1 - dropout) P(ray i lands in the
    bin))`` over the scan's rays, with the jitter a wrapped Gaussian; one ray per bin and no
    jitter gives ``spec.dropout`` itself. (0.01 rad of jitter over 720 bins of 0.0087 rad
    leaves 32 % of the bins empty; the models had taken none.)"""
    if spec.angle_jitter == 0.0 and spec.rays is None:
        return float(spec.dropout)
    # Evenly spaced rays put every bin in the same place relative to its rays after
    # bins / gcd(bins, rays) bins: those are enough for the mean.
    period = spec.bins // math.gcd(spec.bins, spec.n_rays)
    if spec.angle_jitter == 0.0:
        p_in = (spec.ray_bins()[:, None] == np.arange(period)[None, :]).astype(np.float64)
    else:
        lo = -math.pi + np.arange(period) * spec.bin_width             # lower bin edges (rad)
        rel = lo[None, :] - spec.ray_angles()[:, None]                 # (rays, period)
        turns = int(math.ceil(4.0 * spec.angle_jitter / (2.0 * math.pi))) + 1
        p_in = np.zeros(rel.shape)
        for t in range(-turns, turns + 1):                               # the wrapped Gaussian
            a = (rel + 2.0 * math.pi * t) / spec.angle_jitter
            p_in += normal_interval(a, a + spec.bin_width / spec.angle_jitter)
    with np.errstate(divide="ignore"):
        log_empty = np.log1p(-(1.0 - spec.dropout) * np.minimum(p_in, 1.0)).sum(axis=0)
    return float(np.mean(np.exp(log_empty)))


def check_every_bin_has_a_ray(spec: LidarSpec) -> None:
    """Both perception models read a bin's value as what a ray through it saw. With fewer
    rays than bins some bins always read -1, which they would take for "no wall within
    range": refused."""
    if spec.rays is not None and spec.rays < spec.bins:
        raise ValueError(f"markov needs a ray in every scan bin: LidarSpec(rays={spec.rays}, bins={spec.bins}) "
                         f"leaves {spec.bins - spec.rays} bins that no ray reaches; use bins={spec.rays} "
                         f"(one bin per ray) or rays >= bins")


#: Points a lattice may have (valid or not): each costs about 40 bytes while it is built.
MAX_LATTICE_POINTS = 20_000_000


class Lattice:
    """``n × n`` position samples per cell over a map; see the module docstring.

    Attributes: ``n``, ``shape`` = (H·n, W·n), ``valid`` (bool, that shape), ``xy``
    ``(P, 2)`` world coordinates (m) of the valid points in row-major order, ``flat``
    ``(P,)`` their flat indices into ``shape``, ``cells`` ``(P,)`` flat index of their map
    cell, ``spacing`` = s / n metres.
    """

    def __init__(self, occupancy_map: OccupancyMap, n: int = 1, clearance: float = 0.0) -> None:
        self.n = check_int("subcell (points per cell axis)", n, 1)
        clearance = check_real("clearance", clearance, 0.0, unit="metres")
        self.map = occupancy_map
        h, w = occupancy_map.shape
        s = occupancy_map.cell_size
        x0, y0 = occupancy_map.origin
        self.spacing = s / self.n
        self.shape = (h * self.n, w * self.n)
        if self.shape[0] * self.shape[1] > MAX_LATTICE_POINTS:
            raise ValueError(f"a lattice of {self.n} x {self.n} points per cell on the {h}x{w} map has "
                             f"{self.shape[0] * self.shape[1]:,} points (at most {MAX_LATTICE_POINTS:,}): choose a "
                             f"smaller subcell (points per cell axis; 'auto' spaces them max_range / 6 apart, "
                             f"so cells much larger than the range ask for many) or a finer map")
        ii, jj = np.meshgrid(np.arange(self.shape[0]), np.arange(self.shape[1]), indexing="ij")
        free = np.repeat(np.repeat(occupancy_map.free_mask, self.n, axis=0), self.n, axis=1)
        xs = x0 + (jj + 0.5) * self.spacing
        ys = y0 + (ii + 0.5) * self.spacing
        valid = free.copy()
        if clearance > 0:
            ok = np.empty(valid.size, dtype=np.bool_)
            clear_points(np.ascontiguousarray(occupancy_map.grid), x0, y0, s, xs.ravel().copy(),
                          ys.ravel().copy(), float(clearance), ok)
            valid &= ok.reshape(self.shape)
            # A free cell whose every sample is too close to a wall keeps its middle sample
            # (the centre for odd n, the one up and right of it for even n): the model must
            # never rule out a free cell on geometry alone.
            has = valid.reshape(h, self.n, w, self.n).any(axis=(1, 3))
            lonely = occupancy_map.free_mask & ~has
            if lonely.any():
                mid = self.n // 2
                rows, cols = np.nonzero(lonely)
                valid[rows * self.n + mid, cols * self.n + mid] = True
        self.valid = valid
        self.flat = np.flatnonzero(valid.ravel())
        self.xy = np.stack([xs.ravel()[self.flat], ys.ravel()[self.flat]], axis=-1)
        pi, pj = np.divmod(self.flat, self.shape[1])
        self.cells = (pi // self.n) * w + (pj // self.n)

    @property
    def n_points(self) -> int:
        return int(self.flat.size)

    def to_cells(self, field: np.ndarray) -> np.ndarray:
        """Sum a ``(..., H·n, W·n)`` field over the points of each cell -> ``(..., H, W)``."""
        h, w = self.map.shape
        n = self.n
        lead = field.shape[:-2]
        return field.reshape(lead + (h, n, w, n)).sum(axis=(-3, -1))

    def scatter(self, values: np.ndarray, fill: float = 0.0) -> np.ndarray:
        """``(..., P)`` per-valid-point values -> ``(..., H·n, W·n)`` with ``fill`` elsewhere."""
        lead = values.shape[:-1]
        out = np.full(lead + (self.shape[0] * self.shape[1],), fill, dtype=np.float64)
        out[..., self.flat] = values
        return out.reshape(lead + self.shape)
