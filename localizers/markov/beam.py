"""The full per-beam perception model (``markov`` mode ``"beam"``).

State: lattice points (``subcell`` × ``subcell`` per free cell, see :class:`.model.Lattice`)
× K headings ``theta_k = 2 pi k / K``. Its likelihood for a scan ``z`` is

    p(z | point, k) = mean_j  prod_b  p(z_b | zhat_b(point, theta_kj)) ** beam_weight

over ``J = heading_samples`` headings ``theta_kj = theta_k + (j + 1/2 - J/2) * 2 pi / (K J)``,
the midpoints of J equal parts of the heading bin (their mean is ``theta_k``), so a state
stands for its whole heading interval
(the sub-cell position is covered by the lattice itself, and the remaining offset of at
most half a lattice spacing by the model's ``sigma``; see :func:`auto_sigma`).

Per-beam model, for an expected range ``zhat`` (ray from the point through the bin centre;
``inf`` beyond ``max_range + 5 sigma``), measured ``z`` (m, or -1 = no return), LiDAR max and
min range ``R``, ``r0``, dropout ``q`` and random-measurement weight ``eps``:

* in range:   ``p(z) = (1 - eps)(1 - q) N(z; zhat, sigma^2) + eps * 0.5 / (R - r0)``
* no return:  ``p(-1) = (1 - eps)(1 - (1 - q)(Phi((R - zhat)/sigma) - Phi((r0 - zhat)/sigma))) + eps * 0.5``

i.e. a Gaussian range, censored at the sensor's range limits exactly as the sensor turns
out-of-range returns into -1 (so a wall just beyond ``R`` makes -1 likely but not certain),
plus a small uniform term (half on -1, half spread over ``[r0, R]``). With nothing within
reach (``zhat = inf``) ``p(-1) = 1 - eps/2``. A reading below ``r0`` (from a real sensor: the
simulated one drops such returns) arrives as -1, what the sensor reports for it
(:func:`localizers.check_scan`). ``sigma`` is one number by default; with
``sigma_slope > 0`` it grows with the expected range, ``sigma(zhat)^2 = sigma^2 +
(sigma_slope * zhat)^2`` (per 25 cm band of ``zhat``), since a heading error moves far
returns more than near ones (off by default: it gained no more than noise in tracking,
see the variants table of ``benchmarks/results/markov``).

Computation (why it is fast): ranges are quantized to ``range_resolution`` (1 cm), so a
beam's log-likelihood is a lookup ``table[base(z) - level(zhat)]`` in one small table
that holds all four cases (hit/hit by range difference, hit/no-return, -1/hit by
``zhat``, -1/-1) at disjoint offsets. Rotating the robot by one bin is a circular shift of
its scan, so one expected scan per lattice point (cast once, at heading 0) serves every
heading at bin resolution; the numba kernel sums ``table[...]`` over beams for every point ×
heading sample (serially by default; split over points with ``parallel=True``). An FFT cross-correlation would give all shifts
at once, but only for kernels that factor into products; the robust (mixture) kernel
here does not, and at 720 beams the table gather is as fast as the FFT of a low-rank
approximation while staying exact.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from beliefloc_gym.checks import check_bool, check_int, check_real
from beliefloc_gym.lidar import GridRaycaster, LidarSpec
from beliefloc_gym.maps import OccupancyMap

from ..base import check_scan
from .model import Lattice, bin_dropout, check_every_bin_has_a_ray, log_normal_cdf

__all__ = ["BeamModel", "auto_sigma", "beam_loglik_kernel", "beam_loglik_kernel_parallel"]

#: Entries the likelihood table may have (float64; building one costs about a microsecond
#: per range level): about 3,000x the default's (6,746 entries on paper-10x10, 6,467 on paper-50x50).
MAX_TABLE_ENTRIES = 20_000_000


def _kernel_body(q0, scan_of, phase_of, offset_of, base, table, out, p):
    for h in range(scan_of.shape[0]):
        row = q0[p, scan_of[h], phase_of[h]]
        o = offset_of[h]
        acc = 0.0
        for i in range(base.shape[0]):
            acc += table[base[i] - row[i + o]]
        out[h, p] = acc


_body = nb.njit(cache=True, nogil=True, inline="always")(_kernel_body)


@nb.njit(cache=True, nogil=True)
def beam_loglik_kernel(q0, scan_of, phase_of, offset_of, base, table, out):
    """out[h, p] = sum_i table[base[i] - q0[p, scan_of[h], phase_of[h], i + offset_of[h]]].

    q0: (P, S, stride, 2*nb) int16 (or int32) expected-range levels of the used beams
    (less ``band * table_stride`` with several sigma bands): expected scan ``s`` of point
    ``p`` decimated by the beam stride, one row per phase, stored twice so that a heading
    shift never wraps; a shift of ``sh`` bins reads phase ``sh % stride`` from
    ``sh // stride``, so the inner loop is contiguous; without shifts (one scan per heading
    sample, of the used beams only) ``(P, S, 1, nb)``. base: (nb,) int64 measured level +
    table offset. Serial: on a machine whose cores are shared, the static split of a
    parallel loop waits for the busiest core (measured 2x slower than serial under load)."""
    for p in range(q0.shape[0]):
        _body(q0, scan_of, phase_of, offset_of, base, table, out, p)
    return out


@nb.njit(cache=True, nogil=True, parallel=True)
def beam_loglik_kernel_parallel(q0, scan_of, phase_of, offset_of, base, table, out):
    """:func:`beam_loglik_kernel` with the points split over numba's threads."""
    for p in nb.prange(q0.shape[0]):
        _body(q0, scan_of, phase_of, offset_of, base, table, out, p)
    return out


@nb.njit(cache=True, nogil=True)
def mix_heading_samples(raw, weight, K, J, out):
    """out[k, p] = log(mean_j exp(weight * raw[k*J + j, p])): the tempered likelihood of
    heading state k, averaged over its J heading samples (a stable log-sum-exp)."""
    logj = math.log(J)
    for p in range(raw.shape[1]):
        for k in range(K):
            m = -math.inf
            for j in range(J):
                v = weight * raw[k * J + j, p]
                if v > m:
                    m = v
            if m == -math.inf:
                out[k, p] = m
                continue
            acc = 0.0
            for j in range(J):
                acc += math.exp(weight * raw[k * J + j, p] - m)
            out[k, p] = m + math.log(acc) - logj
    return out


def auto_sigma(spacing: float, heading_step: float, max_range: float, noise_std: float = 0.0) -> float:
    """Default range std (m) of the beam model.

    Besides the sensor noise it absorbs what the lattice cannot resolve: the robot lies
    up to half a lattice ``spacing`` (m) from its point and up to half a ``heading_step``
    (rad, between heading samples) from its heading; that moves returns by about the
    position offset plus ``range × angle`` (a quarter of ``max_range`` as typical range).
    Each uniform offset contributes its standard deviation ``width / sqrt(12)``; the
    floor of 5 cm keeps the model from trusting the 1 cm quantization.
    """
    pos = spacing / math.sqrt(12.0)
    ang = 0.25 * max_range * heading_step / math.sqrt(12.0)
    return math.sqrt(0.05 ** 2 + noise_std ** 2 + pos ** 2 + ang ** 2)


def _divisors(n: int) -> list[int]:
    return [d for d in range(1, n + 1) if n % d == 0]


def samples_on_whole_bins(headings: int, samples: int, bins: int) -> bool:
    """Whether the ``samples`` heading samples of every one of ``headings`` states (at the
    midpoints of equal parts of the state, see :class:`BeamModel`) fall on whole scan bins:
    ``headings * samples`` divides ``bins`` for odd ``samples``, twice that for even ones
    (their offsets are odd multiples of half a sample spacing)."""
    return bins % (headings * samples * (1 if samples % 2 else 2)) == 0


def auto_heading_samples(headings: int, bins: int, min_total: int = 36) -> int:
    """Smallest J with ``headings * J >= min_total`` (heading samples at most 10° apart)
    whose samples fall on whole bins (:func:`samples_on_whole_bins`); 1 if none does."""
    for j in range(1, max(1, min_total) + 1):
        if headings * j >= min_total and samples_on_whole_bins(headings, j, bins):
            return j
    return 1


def auto_subcell(cell_size: float, max_range: float) -> int:
    """Lattice points per cell axis so that their spacing is at most ``max_range / 6``:
    what a scan resolves scales with the range it sees (10 m cells, 10 m range -> 6)."""
    return max(1, math.ceil(cell_size / (max_range / 6.0) - 1e-9))


def auto_beams(bins: int, target: int = 60) -> int:
    """The largest divisor of ``bins`` that is at most ``target`` (every 12th of 720 bins):
    neighbouring 0.5° beams carry nearly the same information, so the budget is better
    spent on a finer lattice (on validation seed 7, 60, 72 and 90 beams gave the same
    one-shot accuracy within noise on both paper maps; 60 is the cheapest). The beams are
    every ``bins / beams``-th bin, so a count with no divisor in ``[target / 2, target]``
    (a prime such as 541) takes the smallest divisor above ``target``: fewer beams would
    leave too little of the scan (541 bins: all 541, not 1)."""
    divs = _divisors(bins)
    below = max(d for d in divs if d <= target)
    if 2 * below >= min(target, bins):
        return below
    return min(d for d in divs if d >= target)


class BeamModel:
    """Per-beam likelihood on a lattice of positions × K headings; see the module docstring.

    Parameters (units: metres, radians; ``"auto"`` values are chosen per map and sensor):
    headings: K, number of heading states.
    heading_samples: J heading samples per state, averaged (integrates the heading bin);
        ``"auto"``: :func:`auto_heading_samples` (K·J ≥ 36).
    subcell: points per cell axis (the lattice); ``"auto"``: :func:`auto_subcell`.
    clearance: lattice points closer than this to a wall are not valid (e.g. robot radius).
    sigma: range std of the hit term (m) at zero expected range; ``None`` = :func:`auto_sigma`.
    sigma_slope: growth of that std with the expected range ``zhat`` (m per m):
        ``sigma(zhat) = sqrt(sigma^2 + (sigma_slope * zhat)^2)``, evaluated at the centre of
        ``zhat``'s band of ``sigma_band`` metres (one table per band). 0 = one std for all
        ranges. A heading offset ``delta`` moves a return at range ``zhat`` sideways by
        ``zhat * delta``, so far returns are the less certain ones.
    sigma_band: width (m) of the expected-range bands of ``sigma_slope``.
    p_rand: weight ``eps`` of the uniform term.
    beam_weight: exponent of each beam's likelihood (``< 1`` tempers the product of
        correlated beams); ``None`` = ``min(1, 72 / beams)``, as if 72 beams were independent.
    beams: number of beams used (every ``bins/beams``-th bin); ``None`` = all; ``"auto"`` =
        :func:`auto_beams` (60 of 720).
    range_resolution: quantization step of ranges (m).
    parallel: split the likelihood kernel over numba's threads (worth it on idle cores).
    """

    def __init__(self, occupancy_map: OccupancyMap, spec: LidarSpec, *, headings: int = 48,
                 heading_samples: int | str = "auto", subcell: int | str = "auto", clearance: float = 0.0,
                 sigma: float | None = None, sigma_slope: float = 0.0, sigma_band: float = 0.25,
                 p_rand: float = 0.05, beam_weight: float | None = None,
                 beams: int | str | None = "auto", range_resolution: float = 0.01,
                 parallel: bool = False) -> None:
        check_every_bin_has_a_ray(spec)
        bins = spec.bins
        headings = check_int("headings", headings, 1)
        if heading_samples == "auto":
            heading_samples = auto_heading_samples(headings, bins)
        heading_samples = check_int("heading_samples (or 'auto')", heading_samples, 1)
        p_rand = check_real("p_rand", p_rand, 0.0, 1.0, high_open=True)
        range_resolution = check_real("range_resolution", range_resolution, 0.0, low_open=True, unit="metres")
        self.map = occupancy_map
        self.spec = spec
        self.K = int(headings)
        self.J = int(heading_samples)
        if subcell == "auto":
            subcell = auto_subcell(occupancy_map.cell_size, spec.max_range)
        self.lattice = Lattice(occupancy_map, subcell, clearance)
        if beams is None:
            beams = bins
        elif beams == "auto":
            beams = auto_beams(bins)
        if (isinstance(beams, bool) or not isinstance(beams, (int, np.integer)) or not 1 <= beams <= bins
                or bins % beams):
            raise ValueError(f"beams must be a divisor of the bin count {bins} (every "
                             f"{bins}/beams-th bin is used), 'auto' or None for all, got {beams!r}")
        self.stride = bins // int(beams)
        self.beam_idx = np.arange(int(beams), dtype=np.int64) * self.stride
        self.n_beams = int(beams)
        heading_step = 2.0 * math.pi / (self.K * self.J)
        if sigma is None:
            sigma = auto_sigma(self.lattice.spacing, heading_step, spec.max_range, spec.noise_std)
        self.sigma = check_real("sigma", sigma, 0.0, low_open=True, unit="metres")
        self.sigma_slope = check_real("sigma_slope", sigma_slope, 0.0, unit="metres per metre")
        sigma_band = check_real("sigma_band", sigma_band, 0.0, low_open=True, unit="metres")
        self.p_rand = p_rand
        if beam_weight is None:
            beam_weight = min(1.0, 72.0 / self.n_beams)
        self.beam_weight = check_real("beam_weight", beam_weight, 0.0, low_open=True)
        self.res = float(range_resolution)
        self.band_levels = max(1, int(round(sigma_band / self.res)))
        self._kernel = beam_loglik_kernel_parallel if check_bool("parallel", parallel) else beam_loglik_kernel

        # Heading samples theta_kj, k-major, at the midpoints (j + 1/2) / J - 1/2 of J equal
        # parts of the state's heading bin, so that their mean is theta_k: the motion update
        # takes state k as uniform on theta_k +- half a bin. Written (2j + 1 - J) / (2J), an
        # exact integer ratio (for odd J the offsets (j - J//2) / J to the bit).
        frac = 2 * np.arange(self.J) + 1 - self.J
        self.sample_headings = (2.0 * math.pi / self.K) * (
            np.arange(self.K)[:, None] + frac[None, :] / (2 * self.J))    # (K, J) rad
        shifts = self.sample_headings.ravel() / spec.bin_width
        self.shift_mode = samples_on_whole_bins(self.K, self.J, bins)
        self._build_table()
        self._precompute(shifts)
        self._empty_ll: np.ndarray | None = None

    # ------------------------------------------------------------------ precomputation
    def sigma_at(self, zhat_level: np.ndarray | int) -> np.ndarray:
        """Range std (m) of the hit term for expected-range level(s) ``zhat_level``
        (``zhat / range_resolution``): :attr:`sigma` grown by ``sigma_slope`` at the centre
        of the level's band (exactly :attr:`sigma` when ``sigma_slope == 0``)."""
        centre = (np.floor_divide(zhat_level, self.band_levels) + 0.5) * self.band_levels * self.res
        return np.hypot(self.sigma, self.sigma_slope * centre)

    def _build_table(self) -> None:
        """The lookup tables of per-beam log-likelihoods (module docstring), in float64:
        one per expected-range band (one in all when ``sigma_slope == 0``), ``table_stride``
        entries apart, so a stored level ``level(zhat) - band * table_stride`` selects its
        band's table with the same single look-up.

        A beam reads ``table[table_zero + d]``, ``d = measured level - expected level``, with
        ranges in levels of ``range_resolution``: ``Q`` the max range, ``Qe`` the farthest
        expected return (``r_ext``), ``M = Q + Qe + 1`` stored for "nothing within r_ext"
        and ``D = M + Q + Qe + 2`` measured for -1. The four cases fall in disjoint ranges::

            measured     expected          d                 entry
            hit  0..Q    hit  0..Qe        -Qe .. Q           Gaussian + uniform
            hit  0..Q    nothing (M)       -M .. -Qe-1        uniform only
            -1   (D)     hit  0..Qe        D-Qe .. D          dropout + censored tails + uniform
            -1   (D)     nothing (M)       D-M                1 - eps/2
        """
        spec, res, eps = self.spec, self.res, self.p_rand
        R, r0, q = spec.max_range, spec.min_range, bin_dropout(spec)
        self.r_ext = R + 5.0 * math.hypot(self.sigma, self.sigma_slope * R)  # beyond: no return
        Q = int(math.floor(R / res + 0.5))
        Qe = int(math.ceil(self.r_ext / res))
        M = Q + Qe + 1                                  # level of "nothing within r_ext"
        D = M + Q + Qe + 2                              # level of a measured -1
        self.Q, self.Qe, self.level_miss, self.level_none = Q, Qe, M, D
        self.table_zero = M                             # table index = table_zero + d, d in [-M, D]
        T = M + D + 1
        width = self.band_levels if self.sigma_slope > 0 else Qe + 1   # a constant sigma: one band
        n_bands = Qe // width + 1
        if n_bands * T > MAX_TABLE_ENTRIES:
            raise ValueError(f"the beam likelihood table would have {n_bands * T:,} entries (at most "
                             f"{MAX_TABLE_ENTRIES:,}): ranges up to max_range + 5 sigma = {self.r_ext:.4g} m "
                             f"at range_resolution {res:g} m{f' in {n_bands:,} sigma bands' if n_bands > 1 else ''}; "
                             f"use a coarser range_resolution, a smaller sigma or sigma_slope, or a shorter max_range")
        levels = np.arange(Qe + 1)
        bands = levels // width
        self.band_of_level = bands
        self.table_stride = T
        # In log space, so that no term underflows or cancels: with p_rand = 0 a residual of
        # 40 sigma, or a -1 where a wall is well inside the range, must still score finitely
        # (the density and 1 - p_in formed first are 0 there).
        with np.errstate(divide="ignore"):
            log_u_hit = math.log(eps * 0.5 / (R - r0)) if eps > 0 else -np.inf
            log_u_none = math.log(eps * 0.5) if eps > 0 else -np.inf
            log_keep = np.log1p(-eps)                       # log(1 - eps)
            log_ret = np.log1p(-q) if q < 1 else -np.inf    # log(1 - q)
            log_q = np.log(q)
        d = np.arange(-Qe, Q + 1)
        table = np.full((n_bands, T), np.nan)
        with np.errstate(divide="ignore"):     # log(0) = -inf is a valid entry (p_rand = 0)
            for b in range(n_bands):
                sig = float(self.sigma_at(b * width))
                t = table[b]
                z2 = (d * res / sig) ** 2
                t[self.table_zero + d] = np.logaddexp(
                    log_keep + log_ret - 0.5 * z2 - math.log(sig * math.sqrt(2.0 * math.pi)), log_u_hit)
                t[self.table_zero - M: self.table_zero - Qe] = log_u_hit
                mine = levels[bands == b]
                zhat = mine * res
                # 1 - p_in = q + (1 - q) (P(z > R) + P(z < r0)), from the two tails directly.
                log_out = np.logaddexp(log_normal_cdf((zhat - R) / sig), log_normal_cdf((r0 - zhat) / sig))
                t[self.table_zero + D - mine] = np.logaddexp(log_keep + np.logaddexp(log_q, log_ret + log_out),
                                                         log_u_none)
                t[self.table_zero + D - M] = np.logaddexp(log_keep, log_u_none)
        self.table = table.ravel()

    def _precompute(self, shifts: np.ndarray) -> None:
        """Cast the expected scans (m) of every lattice point and quantize them to levels."""
        spec = self.spec
        bins = spec.bins
        caster = GridRaycaster(self.map)
        xy = self.lattice.xy
        P = xy.shape[0]
        if self.shift_mode:
            # one whole scan per point, at heading 0: every heading reads it shifted
            thetas = np.zeros((1,))
            rel = spec.bin_centers()
            self.scan_of = np.zeros(self.K * self.J, dtype=np.int64)
            self.shift_of = np.mod(np.round(shifts).astype(np.int64), bins)
            self.phase_of = self.shift_of % self.stride
            self.offset_of = self.shift_of // self.stride
            cast = bins
        else:
            # one scan per heading sample, of the used beams only (read unshifted: phase 0)
            thetas = self.sample_headings.ravel()
            rel = spec.bin_centers()[self.beam_idx]
            self.scan_of = np.arange(self.K * self.J, dtype=np.int64)
            self.shift_of = np.zeros(self.K * self.J, dtype=np.int64)
            self.phase_of = self.offset_of = self.shift_of
            cast = self.n_beams
        S = thetas.size
        if P * S * cast > 200_000_000:
            if self.shift_mode:
                raise ValueError(
                    f"{P} lattice points x {bins} bins of expected scans is too much memory; "
                    f"choose a smaller subcell, a coarser map (load_map(..., cell_size=...)) or "
                    f"fewer scan bins")
            raise ValueError(
                f"{self.K} headings x {self.J} heading samples do not fall on whole scan bins "
                f"({bins} bins), so every heading needs its own expected scan: {P} points x {S} "
                f"headings x {cast} beams is too much memory; choose headings and heading_samples "
                f"whose samples fall on whole bins (headings * heading_samples dividing {bins}, "
                f"twice that for an even heading_samples)")
        poses = np.empty((P, S, 3))
        poses[..., 0] = xy[:, None, 0]
        poses[..., 1] = xy[:, None, 1]
        poses[..., 2] = thetas[None, :]
        ranges = caster.cast_poses(poses.reshape(-1, 3), rel, self.r_ext).reshape(P, S, cast)
        levels = np.where(np.isfinite(ranges), np.round(ranges / self.res), self.level_miss)
        levels = np.minimum(levels, self.level_miss).astype(np.int64)
        if self.band_of_level[-1] > 0:
            # Several bands: the stored value also selects the band's table.
            hit = levels < self.level_miss
            levels[hit] -= self.band_of_level[levels[hit]] * self.table_stride
        i16 = np.iinfo(np.int16)
        small = levels.min() >= i16.min and levels.max() <= i16.max   # e.g. 1 cm levels beyond ~160 m
        levels = levels.astype(np.int16 if small else np.int32)
        if self.shift_mode:
            twice = np.concatenate([levels, levels], axis=-1)             # (P, S, 2*bins)
            # phase f, element i  <-  bin f + i*stride of the doubled scan
            self.q0 = np.ascontiguousarray(
                twice.reshape(P, S, 2 * self.n_beams, self.stride).transpose(0, 1, 3, 2))
        else:
            self.q0 = np.ascontiguousarray(levels[:, :, None, :])        # (P, S, 1 phase, beams)

    # ------------------------------------------------------------------ evaluation
    def measured_levels(self, scan: np.ndarray) -> np.ndarray:
        """Integer range level (``round(z / range_resolution)``, at most the max range's) of
        each used beam of a checked ``(bins,)`` scan (m; :func:`localizers.check_scan` has
        turned readings below the min range into -1), :attr:`level_none` for -1."""
        z = np.asarray(scan, dtype=np.float64)[self.beam_idx]
        hit = z >= 0
        lv = np.where(hit, np.clip(np.round(np.where(hit, z, 0.0) / self.res), 0, self.Q), self.level_none)
        return lv.astype(np.int64)

    def raw_loglik(self, scan: np.ndarray, checked: bool = False) -> np.ndarray:
        """``(K*J, P)`` untempered ``sum_b log p(z_b | point, heading sample)``.
        ``checked=True``: ``scan`` already passed :func:`localizers.check_scan`."""
        if not checked:
            scan = check_scan(scan, self.spec)
        base = self.table_zero + self.measured_levels(scan)
        out = np.empty((self.K * self.J, self.lattice.n_points))
        self._kernel(self.q0, self.scan_of, self.phase_of, self.offset_of, base, self.table, out)
        return out

    def loglik(self, scan: np.ndarray, checked: bool = False) -> np.ndarray:
        """``(K, P)`` log-likelihood of each heading state × valid lattice point.
        ``checked=True``: ``scan`` already passed :func:`localizers.check_scan`."""
        if not checked:
            scan = check_scan(scan, self.spec)
        empty = not np.any(scan[self.beam_idx] >= 0)
        if empty and self._empty_ll is not None:
            # A scan without any return is common (open space) and always the same.
            return self._empty_ll.copy()
        raw = self.raw_loglik(scan, checked=True)
        if self.J == 1:
            ll = raw
            ll *= self.beam_weight
        else:
            ll = mix_heading_samples(raw, self.beam_weight, self.K, self.J,
                                     np.empty((self.K, self.lattice.n_points)))
        if empty:
            self._empty_ll = ll.copy()
        return ll

    @property
    def terms_per_update(self) -> int:
        """Table look-ups per scan (points × heading samples × beams): the cost measure."""
        return self.lattice.n_points * self.K * self.J * self.n_beams
