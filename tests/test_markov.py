"""Markov localizer: brute-force references, input errors, motion model, tracking."""

from __future__ import annotations

import itertools
import math

import gymnasium as gym
import numpy as np
import pytest

import localizers
from beliefloc_gym import LidarSpec, OccupancyMap, builtin_map
from beliefloc_gym.lidar import GridRaycaster
from beliefloc_gym.lidar.grid_cast import cast_ray
from localizers.markov import MarkovLocalizer
from localizers.markov.beam import BeamModel
from localizers.markov.motion import MotionModel, rotate_headings, translate_layers
from localizers.markov.paper import PaperModel, compass_ranges, paper_sections

# A small map with walls inside: 6 rows (y) x 7 cols (x), 1 m cells.
GRID = np.array([
    [1, 1, 1, 1, 1, 1, 1],
    [1, 0, 0, 0, 1, 0, 1],
    [1, 0, 1, 0, 0, 0, 1],
    [1, 0, 0, 0, 1, 0, 1],
    [1, 0, 0, 0, 0, 0, 1],
    [1, 1, 1, 1, 1, 1, 1],
], dtype=np.uint8)
SMALL = OccupancyMap(GRID, cell_size=1.0, origin=(0.5, -1.0), name="small")
SPEC = LidarSpec(bins=72, max_range=2.5)


def _phi(x: float) -> float:
    return 0.5 * math.erfc(-x / math.sqrt(2.0))


def _interval(lo: float, hi: float) -> float:
    """P(lo < X < hi), standard normal, from the nearer tail (same maths as Phi(hi) - Phi(lo))."""
    if hi < 0:
        lo, hi = -hi, -lo
    return 0.5 * math.erfc(lo / math.sqrt(2.0)) - 0.5 * math.erfc(hi / math.sqrt(2.0))


def _scan(m: OccupancyMap, spec: LidarSpec, pose) -> np.ndarray:
    r = GridRaycaster(m).cast_poses(np.array([pose]), spec.bin_centers(), spec.max_range)[0]
    return np.where(np.isfinite(r), r, -1.0).astype(np.float32)


def _free_pose(m: OccupancyMap, rng: np.random.Generator):
    rows, cols = np.nonzero(m.free_mask)
    i = rng.integers(rows.size)
    x0, y0 = m.origin
    s = m.cell_size
    return (x0 + (cols[i] + rng.uniform(0.1, 0.9)) * s, y0 + (rows[i] + rng.uniform(0.1, 0.9)) * s,
            rng.uniform(-math.pi, math.pi))


# ---------------------------------------------------------------------- brute force: paper
def _walk(grid, r, c, k, s, max_range):
    """The original grid walk, one cell at a time (paper appendix / DESIGN §6)."""
    dr, dc = [(0, 1), (1, 1), (1, 0), (1, -1), (0, -1), (-1, -1), (-1, 0), (-1, 1)][k]
    h, w = grid.shape
    i = 1
    while 0 <= r + i * dr < h and 0 <= c + i * dc < w and grid[r + i * dr, c + i * dc] == 0:
        i += 1
    d = i * s - s / 2
    if dr and dc:
        d *= math.sqrt(2.0)
    return -1.0 if d > max_range else d


def brute_paper(m, spec, scan, sigma, bw, original=False):
    """Appendix IX.2 literally: section by section, beam by beam, every state, normalize
    after each beam, shift the headings by one (counter-clockwise) after each section."""
    grid = m.grid
    h, w = grid.shape
    bel = np.zeros((8, h, w))
    bel[:, grid == 0] = 1.0
    bel /= bel.sum()
    for j in range(8):
        for b in range(spec.bins):
            centre = -math.pi + (b + 0.5) * spec.bin_width
            rel = (centre - j * math.pi / 4 + math.pi / 8 + 1e-12) % (2 * math.pi)
            if rel >= math.pi / 4:
                continue
            z = float(scan[b])
            for k in range(8):
                for r in range(h):
                    for c in range(w):
                        if grid[r, c]:
                            continue
                        d = abs(z - _walk(grid, r, c, k, m.cell_size, spec.max_range))
                        centre_d = math.floor(d) if original else bw * math.floor(d / bw)
                        p = _interval((centre_d - bw / 2) / sigma, (centre_d + bw / 2) / sigma)
                        bel[k, r, c] *= max(p, 1e-300)
            bel /= bel.sum()
        bel = np.roll(bel, 1, axis=0)  # Bel(theta) <- Bel(theta - 1), our CCW sense
    return bel


@pytest.mark.parametrize("original", [False, True])
@pytest.mark.parametrize("sigma,bw", [(30.0, None), (0.7, 0.4)])
def test_paper_mode_matches_brute_force(original, sigma, bw):
    rng = np.random.default_rng(1)
    loc = MarkovLocalizer("paper", sigma=sigma, bin_width=bw, original_binning=original)
    loc.reset(SMALL, SPEC)
    bw_used = loc.model.bin_width
    for _ in range(2):
        scan = _scan(SMALL, SPEC, _free_pose(SMALL, rng))
        marginal = loc.update(scan)
        ref = brute_paper(SMALL, SPEC, scan, sigma, bw_used, original)
        free = SMALL.free_mask
        np.testing.assert_allclose(np.log(loc.belief_full[:, free]), np.log(ref[:, free]), atol=1e-9, rtol=0)
        np.testing.assert_allclose(np.log(marginal[free]), np.log(ref.sum(0)[free]), atol=1e-9, rtol=0)


def numpy_paper_loglik(model: PaperModel, scan: np.ndarray) -> np.ndarray:
    """Paper mode's two steps in numpy: T[j, u] = sum over section j's beams of
    log p(z_b | rhat = values[u]); ll[k, f] = sum_j T[j, value of rhat(f, (k + j) mod 8)]."""
    per_beam = model.log_p[model.keys(np.asarray(scan, dtype=np.float64)[:, None] - model.values[None, :])]
    T = np.stack([per_beam[sec].sum(axis=0) for sec in model.sections])        # (8, U)
    j = np.arange(8)[None, :, None]
    return T[j, model.value_idx[model._dir]].sum(axis=1)                         # (K, F)


@pytest.mark.parametrize("original", [False, True])
@pytest.mark.parametrize("name", ["paper-10x10", "paper-50x50"])
def test_paper_kernel_matches_numpy(name, original):
    """The compiled paper-mode likelihood equals the numpy formulation (same bins, same sums)."""
    m = builtin_map(name)
    model = PaperModel(m, LidarSpec(), original_binning=original)
    rng = np.random.default_rng(3)
    for _ in range(4):
        scan = _scan(m, LidarSpec(), _free_pose(m, rng))
        scan[rng.random(scan.size) < 0.2] = -1.0
        np.testing.assert_allclose(model.loglik(scan), numpy_paper_loglik(model, scan), rtol=0, atol=1e-9)


def test_paper_defaults_follow_the_report():
    m = builtin_map("paper-10x10")
    loc = MarkovLocalizer("paper")
    loc.reset(m, LidarSpec())
    assert loc.K == 8 and loc.model.sigma == 30.0
    assert loc.model.bin_width == pytest.approx(math.hypot(130, 130) / 21)
    assert [s.size for s in paper_sections(LidarSpec())] == [90] * 8
    assert paper_sections(LidarSpec())[0][0] == 315  # section 0 = +-22.5° around straight ahead
    rh = compass_ranges(m, 10.0)
    assert set(np.unique(rh[:, m.free_mask]).round(6)) <= {-1.0, 5.0, round(5 * math.sqrt(2), 6)}


def test_paper_rotation_sense_finds_the_heading():
    """A sharp paper model (small sigma and bins) recovers a compass heading at a cell
    centre; with the clockwise shift of the original code (section j meeting direction
    k - j) it cannot, because our scan bins run counter-clockwise."""
    m = builtin_map("paper-10x10")
    spec = LidarSpec(max_range=30.0)

    def hit_rate(wrong_sense: bool) -> float:
        loc = MarkovLocalizer("paper", sigma=0.5, bin_width=0.5)
        loc.reset(m, spec)
        if wrong_sense:
            loc.model._dir = (np.arange(8)[:, None] - np.arange(8)[None, :]) % 8
        rows, cols = np.nonzero(m.free_mask)
        hits = n = 0
        for i in range(0, rows.size, 7):
            x, y = m.center_of(rows[i], cols[i])
            for k in range(8):
                loc.update(_scan(m, spec, (x, y, k * math.pi / 4)))
                state = np.unravel_index(np.argmax(loc.belief_full), loc.belief_full.shape)
                hits += state == (k, rows[i], cols[i])
                n += 1
        return hits / n

    assert hit_rate(False) >= 0.45
    assert hit_rate(True) <= 0.15


# ---------------------------------------------------------------------- brute force: beam
def brute_beam(m, spec, scan, *, K, J, n, beams, sigma, eps, tau, res, clearance=0.0, slope=0.0, band=0.25):
    """The beam model's one-shot posterior ``(K, H, W)`` straight from its equations, one
    state and one beam at a time: the likelihood of :func:`brute_beam_loglik` times the
    prior (each free cell the same mass, shared by its points and headings)."""
    points, loglik = brute_beam_loglik(m, spec, scan, K=K, J=J, n=n, beams=beams, sigma=sigma, eps=eps, tau=tau,
                                       res=res, clearance=clearance, slope=slope, band=band)
    logpost = loglik + np.log(_brute_prior(points, K))
    post = np.exp(logpost - logpost.max())
    post /= post.sum()
    full = np.zeros((K,) + m.shape)
    for p, (r, c, _, _) in enumerate(points):
        full[:, r, c] += post[:, p]
    return full


def _brute_prior(points, K):
    """``(K, P)``: every free cell the same mass, shared by its points and the K headings."""
    counts = {}
    for r, c, _, _ in points:
        counts[(r, c)] = counts.get((r, c), 0) + 1
    w = np.array([1.0 / counts[(r, c)] for r, c, _, _ in points])
    return np.broadcast_to(w / (len(counts) * K), (K, len(points)))


def brute_beam_loglik(m, spec, scan, *, K, J, n, beams, sigma, eps, tau, res, clearance=0.0, slope=0.0,
                      band=0.25):
    """The beam model straight from its equations, one state and one beam at a time: the
    lattice points ``[(row, col, x, y)]`` (row-major over the ``n``-times finer lattice; those
    within ``clearance`` of a wall or the grid's edge left out) and the ``(K, P)``
    log-likelihood of ``scan`` at each heading state and point."""

    def sigma_of(lz):  # the std at the centre of the expected range's band
        if slope == 0:
            return sigma
        nb_ = round(band / res)
        return math.sqrt(sigma ** 2 + (slope * (lz // nb_ + 0.5) * nb_ * res) ** 2)

    grid = np.ascontiguousarray(m.grid)
    h, w = grid.shape
    s = m.cell_size
    x0, y0 = m.origin
    R, r0, q = spec.max_range, spec.min_range, spec.dropout
    r_ext = R + 5 * math.sqrt(sigma ** 2 + (slope * R) ** 2)
    Q = math.floor(R / res + 0.5)
    u = eps * 0.5 / (R - r0)
    points = []
    for i in range(h * n):
        for j in range(w * n):
            r, c = i // n, j // n
            if grid[r, c]:
                continue
            px, py = x0 + (j + 0.5) * s / n, y0 + (i + 0.5) * s / n
            if clearance > 0:
                # outside the grid counts as occupied (DESIGN §3)
                near = min(px - x0, x0 + w * s - px, py - y0, y0 + h * s - py) < clearance
                for rr in range(h):
                    for cc in range(w):
                        if grid[rr, cc]:
                            dx = max(x0 + cc * s - px, 0.0, px - (x0 + (cc + 1) * s))
                            dy = max(y0 + rr * s - py, 0.0, py - (y0 + (rr + 1) * s))
                            near |= dx * dx + dy * dy < clearance ** 2
                if near:
                    continue
            points.append((r, c, px, py))
    step = spec.bins // beams
    loglik = np.full((K, len(points)), -np.inf)
    for p, (r, c, px, py) in enumerate(points):
        for k in range(K):
            terms = []
            for jj in range(J):
                theta = 2 * math.pi / K * (k - 0.5 + (jj + 0.5) / J)     # midpoints of J equal parts
                ll = 0.0
                for b in range(0, spec.bins, step):
                    a = theta - math.pi + (b + 0.5) * spec.bin_width
                    zhat = cast_ray(grid, x0, y0, s, px, py, math.cos(a), math.sin(a), r_ext)
                    lz = round(zhat / res) if math.isfinite(zhat) else None
                    z = float(scan[b])
                    if z < r0:
                        z = -1.0                 # a sensor with this r0 reports no return there
                    if z >= 0:
                        qz = min(round(z / res), Q)
                        if lz is None:
                            prob = u
                        else:
                            d = (qz - lz) * res
                            sg = sigma_of(lz)
                            prob = ((1 - eps) * (1 - q) * math.exp(-0.5 * (d / sg) ** 2)
                                    / (sg * math.sqrt(2 * math.pi)) + u)
                    else:
                        if lz is None:
                            prob = (1 - eps) + eps * 0.5
                        else:
                            zh = lz * res
                            sg = sigma_of(lz)
                            p_in = (1 - q) * (_phi((R - zh) / sg) - _phi((r0 - zh) / sg))
                            prob = (1 - eps) * (1 - p_in) + eps * 0.5
                    ll += math.log(prob)
                terms.append(tau * ll)
            mx = max(terms)
            loglik[k, p] = mx + math.log(sum(math.exp(t - mx) for t in terms)) - math.log(J)
    return points, loglik


BEAM_CASES = [
    dict(K=4, J=3, n=2, beams=36, sigma=0.3, eps=0.05, tau=0.5, clearance=0.0),
    dict(K=8, J=1, n=1, beams=72, sigma=0.15, eps=0.02, tau=1.0, clearance=0.0),
    dict(K=3, J=2, n=3, beams=24, sigma=0.4, eps=0.1, tau=0.3, clearance=0.2),
    dict(K=4, J=3, n=2, beams=36, sigma=0.1, eps=0.05, tau=0.5, clearance=0.0, slope=0.1, band=0.25),
    dict(K=8, J=1, n=1, beams=72, sigma=0.15, eps=0.02, tau=1.0, clearance=0.0, slope=0.04, band=0.1),
    # 0.1 mm levels: the "nothing in reach" level (2 R / res = 50,000) does not fit int16
    dict(K=4, J=1, n=1, beams=36, sigma=0.2, eps=0.05, tau=1.0, clearance=0.0, res=1e-4),
]


def test_beam_clearance_counts_the_outside_of_the_grid_as_occupied():
    """A map without border walls: the brute force's clearance must see the grid's edge too
    (SMALL's walls hid that the reference ignored it: 5.65 apart in log belief)."""
    grid = np.zeros((3, 4), dtype=np.uint8)
    grid[1, 2] = 1
    m = OccupancyMap(grid, 1.0, origin=(0.5, -1.0))
    spec = LidarSpec(bins=72, max_range=2.5, min_range=0.1, dropout=0.02)
    kw = dict(K=4, J=3, n=3, beams=36, sigma=0.3, eps=0.05, tau=0.5, clearance=0.2)
    loc = MarkovLocalizer("beam", headings=kw["K"], heading_samples=kw["J"], subcell=kw["n"], beams=kw["beams"],
                          sigma=kw["sigma"], p_rand=kw["eps"], beam_weight=kw["tau"], clearance=kw["clearance"])
    loc.reset(m, spec)
    scan = _scan(m, spec, (1.2, 0.3, 0.4))
    marginal = loc.update(scan)
    ref = brute_beam(m, spec, scan, res=0.01, **kw)
    free = m.free_mask
    np.testing.assert_allclose(np.log(marginal[free]), np.log(ref.sum(0)[free]), atol=1e-9, rtol=0)


@pytest.mark.parametrize("case", BEAM_CASES)
def test_beam_mode_matches_brute_force(case):
    rng = np.random.default_rng(7)
    spec = LidarSpec(bins=72, max_range=2.5, min_range=0.1, dropout=0.02)
    loc = MarkovLocalizer("beam", headings=case["K"], heading_samples=case["J"], subcell=case["n"],
                          beams=case["beams"], sigma=case["sigma"], p_rand=case["eps"],
                          beam_weight=case["tau"], clearance=case["clearance"],
                          sigma_slope=case.get("slope", 0.0), sigma_band=case.get("band", 0.25),
                          range_resolution=case.get("res", 0.01))
    loc.reset(SMALL, spec)
    assert loc.model.shift_mode
    if "res" in case:
        assert loc.model.level_miss > np.iinfo(np.int16).max and loc.model.q0.dtype == np.int32
    for _ in range(2):
        scan = _scan(SMALL, spec, _free_pose(SMALL, rng))
        scan[rng.integers(0, 72, 5)] = -1.0              # spurious dropouts
        scan[3] = 0.05                                   # a reading below min_range: scored as -1
        marginal = loc.update(scan)
        ref = brute_beam(SMALL, spec, scan, K=case["K"], J=case["J"], n=case["n"], beams=case["beams"],
                         sigma=case["sigma"], eps=case["eps"], tau=case["tau"], res=case.get("res", 0.01),
                         clearance=case["clearance"], slope=case.get("slope", 0.0),
                         band=case.get("band", 0.25))
        free = SMALL.free_mask
        np.testing.assert_allclose(np.log(loc.belief_full[:, free]), np.log(ref[:, free]), atol=1e-9, rtol=0)
        np.testing.assert_allclose(np.log(marginal[free]), np.log(ref.sum(0)[free]), atol=1e-9, rtol=0)


def test_beam_general_headings_cast_per_heading():
    """Heading samples off the bin grid fall back to one expected scan per heading."""
    spec = LidarSpec(bins=72, max_range=2.5)
    rng = np.random.default_rng(3)
    loc = MarkovLocalizer("beam", headings=5, heading_samples=1, subcell=1, beams=None, sigma=0.3)
    loc.reset(SMALL, spec)
    assert not loc.model.shift_mode
    scan = _scan(SMALL, spec, _free_pose(SMALL, rng))
    marginal = loc.update(scan)
    ref = brute_beam(SMALL, spec, scan, K=5, J=1, n=1, beams=72, sigma=0.3, eps=0.05,
                     tau=1.0, res=0.01)
    free = SMALL.free_mask
    np.testing.assert_allclose(np.log(marginal[free]), np.log(ref.sum(0)[free]), atol=1e-9, rtol=0)


@pytest.mark.parametrize("K, J, beams", [(5, 3, 36), (7, 2, 24), (11, 1, 8), (8, 2, 36)])
def test_beam_general_headings_with_samples_and_subsampled_beams_match_brute_force(K, J, beams):
    """Heading samples off the bin grid (one expected scan per sample) with J > 1 and every
    bins/beams-th beam: the gather of the non-shift path against the equations. (8, 2): even
    samples 2.25 bins off their state. (Headings whose rays run exactly through grid corners
    are left out: there the reference's scalar cast and the batch caster may pass a corner
    on different sides by rounding.)"""
    spec = LidarSpec(bins=72, max_range=2.5, min_range=0.1, dropout=0.02)
    rng = np.random.default_rng(2)
    loc = MarkovLocalizer("beam", headings=K, heading_samples=J, subcell=2, beams=beams, sigma=0.3,
                          p_rand=0.05, beam_weight=0.7)
    loc.reset(SMALL, spec)
    assert not loc.model.shift_mode
    assert loc.model.q0.shape[1:] == (K * J, 1, beams)    # only the used beams are cast and kept
    scan = _scan(SMALL, spec, _free_pose(SMALL, rng))
    scan[[4, 9]] = -1.0
    loc.update(scan)
    ref = brute_beam(SMALL, spec, scan, K=K, J=J, n=2, beams=beams, sigma=0.3, eps=0.05, tau=0.7, res=0.01)
    free = SMALL.free_mask
    np.testing.assert_allclose(np.log(loc.belief_full[:, free]), np.log(ref[:, free]), atol=1e-9, rtol=0)


def test_beam_finds_an_exact_lattice_pose():
    m = builtin_map("paper-50x50")
    spec = LidarSpec()
    loc = localizers.make("markov", headings=72, subcell=1, beams=None)
    loc.reset(m, spec)
    rng = np.random.default_rng(0)
    rows, cols = np.nonzero(m.free_mask)
    ok = 0
    for i in rng.choice(rows.size, 10, replace=False):
        x, y = m.center_of(rows[i], cols[i])
        k = int(rng.integers(72))
        loc.update(_scan(m, spec, (x, y, 2 * math.pi * k / 72)))
        full = loc.belief_full
        # The true state is (nearly) the most likely one: the map repeats itself, so ties
        # happen, and a twin without walls just beyond max range explains -1 slightly better.
        ok += full[k, rows[i], cols[i]] >= 0.9 * full.max()
    assert ok == 10


@pytest.mark.parametrize("slope", [0.0, 0.3])
def test_parallel_kernel_equals_the_serial_one(slope):
    """The threaded kernel sums the same look-ups in the same order per state, so it is
    bit-identical; with several sigma bands the levels are int32."""
    rng = np.random.default_rng(3)
    spec = LidarSpec(bins=72, max_range=2.5)
    models = [BeamModel(SMALL, spec, headings=4, subcell=2, beams=36, sigma=0.1, sigma_slope=slope,
                        parallel=par) for par in (False, True)]
    assert models[0].q0.dtype == models[1].q0.dtype == (np.int16 if slope == 0 else np.int32)
    for _ in range(3):
        scan = _scan(SMALL, spec, _free_pose(SMALL, rng))
        np.testing.assert_array_equal(models[0].loglik(scan), models[1].loglik(scan))


def test_empty_scan_cache_is_exact():
    loc = MarkovLocalizer("beam", headings=4, subcell=2, beams=36, sigma=0.3)
    loc.reset(SMALL, SPEC)
    empty = np.full(72, -1.0)
    a = loc.update(empty)
    b = loc.update(empty)
    np.testing.assert_array_equal(a, b)
    fresh = MarkovLocalizer("beam", headings=4, subcell=2, beams=36, sigma=0.3)
    fresh.reset(SMALL, SPEC)
    np.testing.assert_allclose(fresh.update(empty), a, atol=1e-15)


@pytest.mark.parametrize("eps, q, r0", [(0.0, 0.0, 0.0), (0.0, 0.1, 0.5), (1e-12, 0.0, 0.0),
                                         (0.05, 0.0, 0.0), (0.05, 0.1, 0.5), (0.0, 1.0, 0.0)])
def test_beam_table_is_the_exact_log_likelihood(eps, q, r0):
    """Every table entry against the module docstring's equations in 40-digit arithmetic:
    far residuals (exp underflows beyond ~38 sigma) and -1 where a wall is well inside the
    range (1 - p_in cancels) must stay exact, not -inf or off by cancellation."""
    mpmath = pytest.importorskip("mpmath")
    mpmath.mp.dps = 40
    spec = LidarSpec(bins=8, max_range=6.0, min_range=r0, dropout=q)
    m = OccupancyMap(np.pad(np.zeros((3, 3), np.uint8), 1, constant_values=1), 1.0)
    bm = BeamModel(m, spec, headings=1, subcell=1, beams=None, sigma=0.05, p_rand=eps)
    E, Q, R, sig = mpmath.mpf(eps), mpmath.mpf(q), spec.max_range, bm.sigma

    def exact_log(p):
        return float(mpmath.log(p)) if p > 0 else -math.inf

    for d in range(-bm.Qe, bm.Q + 1, 3):                 # a return, d levels from zhat
        p = (1 - E) * (1 - Q) * mpmath.npdf(mpmath.mpf(d) * bm.res / sig) / sig + E / 2 / (R - r0)
        got, want = bm.table[bm.table_zero + d], exact_log(p)
        assert got == want if math.isinf(want) else abs(got - want) <= 1e-12 * max(1.0, abs(want)), d
    for lz in range(0, bm.Qe + 1, 3):                   # no return, expected range lz levels
        zh = mpmath.mpf(lz) * bm.res
        # 1 - p_in with p_in = (1 - q) (Phi((R - zh)/sig) - Phi((r0 - zh)/sig)), written with
        # the tails (1 - Phi(x) = Phi(-x)): 40 digits cannot hold 1 - p_in = 1e-50 otherwise.
        miss = Q + (1 - Q) * (mpmath.ncdf((zh - R) / sig) + mpmath.ncdf((r0 - zh) / sig))
        p = (1 - E) * miss + E / 2
        got, want = bm.table[bm.table_zero + bm.level_none - lz], exact_log(p)
        assert got == want if math.isinf(want) else abs(got - want) <= 1e-12 * max(1.0, abs(want)), lz


def _direct_table_reference(bm):
    """The table written out from the module docstring: probabilities first, then their log
    (how it was built before the log-space build, exact where nothing underflows)."""
    spec, res, eps, sig = bm.spec, bm.res, bm.p_rand, bm.sigma
    R, r0, q = spec.max_range, spec.min_range, spec.dropout
    t = np.full(bm.table_stride, np.nan)
    d = np.arange(-bm.Qe, bm.Q + 1)
    dens = np.exp(-0.5 * (d * res / sig) ** 2) / (sig * math.sqrt(2.0 * math.pi))
    t[bm.table_zero + d] = np.log((1 - eps) * (1 - q) * dens + eps * 0.5 / (R - r0))
    t[bm.table_zero - bm.level_miss: bm.table_zero - bm.Qe] = math.log(eps * 0.5 / (R - r0))
    zhat = np.arange(bm.Qe + 1) * res
    phi = np.vectorize(_phi)
    p_in = (1 - q) * (phi((R - zhat) / sig) - phi((r0 - zhat) / sig))
    t[bm.table_zero + bm.level_none - np.arange(bm.Qe + 1)] = np.log((1 - eps) * (1 - p_in) + eps * 0.5)
    t[bm.table_zero + bm.level_none - bm.level_miss] = math.log((1 - eps) + eps * 0.5)
    return t


def test_default_tables_match_the_direct_formulas():
    """Where nothing underflows (every entry of the default model) the log-space table is
    the docstring's formulas to rounding."""
    for name in ("paper-10x10", "paper-50x50"):
        for kw in ({}, {"p_rand": 1e-3}, {"sigma": 0.3}):
            bm = BeamModel(builtin_map(name), LidarSpec(min_range=0.3, dropout=0.1), **kw)
            np.testing.assert_allclose(bm.table, _direct_table_reference(bm), rtol=1e-12, atol=1e-12)


def test_log_normal_cdf_against_mpmath():
    mpmath = pytest.importorskip("mpmath")
    mpmath.mp.dps = 60
    from localizers.markov.model import log_normal_cdf

    for x in (-1e6, -500.0, -40.0, -37.0001, -36.9, -10.0, -1.0, 0.0, 0.5, 3.0, 8.5, 15.0, 30.0):
        exact = float(mpmath.log1p(-mpmath.ncdf(-x)) if x > 0 else mpmath.log(mpmath.ncdf(x)))
        assert abs(float(log_normal_cdf(x)) - exact) <= 1e-12 * abs(exact), x


def test_no_uniform_term_survives_an_outlier_beam():
    """p_rand = 0: one beam 50 sigma off, or one dropout before a near wall, is a finite
    (very unlikely) term, so the other beams still place the robot (it was -inf for every
    state and the filter fell back to the uniform prior)."""
    grid = np.ones((7, 9), np.uint8)
    grid[1:-1, 1:-1] = 0
    grid[3, 3] = grid[2, 6] = 1
    m = OccupancyMap(grid, 1.0)
    spec = LidarSpec(bins=72, max_range=20.0)
    pose = (2.5, 4.5, 0.0)                               # a lattice state: cell centre, heading 0
    scan = _scan(m, spec, pose)
    loc = MarkovLocalizer("beam", headings=8, subcell=1, beams=None, sigma=0.05, p_rand=0.0)
    loc.reset(m, spec)
    for value in (scan[10] + 2.5, -1.0):
        bad = scan.copy()
        bad[10] = value
        assert np.all(np.isfinite(loc.loglik(bad)))
        assert loc.update(bad)[m.cell_of(pose[0], pose[1])] > 0.99


# ---------------------------------------------------------------------- errors
def test_bad_inputs_give_clear_errors():
    loc = localizers.make("markov", mode="beam", headings=4, subcell=1)
    with pytest.raises(RuntimeError, match="before reset"):   # also a ValueError: see below
        loc.update(np.zeros(72))
    loc.reset(SMALL, SPEC)
    with pytest.raises(ValueError, match=r"shape \(72,\)"):
        loc.update(np.zeros(71))
    bad = np.zeros(72)
    bad[5] = np.nan
    with pytest.raises(ValueError, match="NaN or inf"):
        loc.update(bad)
    bad[5] = np.inf
    with pytest.raises(ValueError, match="NaN or inf"):
        loc.update(bad)
    with pytest.raises(ValueError, match="odometry must have shape"):
        loc.update(np.full(72, -1.0), odometry=(1.0, 2.0))
    with pytest.raises(ValueError, match="odometry contains NaN"):
        loc.update(np.full(72, -1.0), odometry=(1.0, np.nan, 0.0))
    paper = localizers.make("markov", mode="paper")
    with pytest.raises(RuntimeError, match="before reset"):
        paper.update(np.zeros(720))


@pytest.mark.parametrize("mode", ["paper", "beam"])
def test_public_loglik_checks_its_scan(mode):
    """The models' kernels index their tables by the scan's values and length: a 1440-bin
    scan on a 720-bin sensor crashed the interpreter in paper mode, 1e7 m read past a table."""
    spec = LidarSpec()
    loc = MarkovLocalizer(mode)
    with pytest.raises(RuntimeError, match="before reset"):
        loc.loglik(np.full(720, -1.0))
    loc.reset(builtin_map("paper-10x10"), spec)
    good = np.full(720, -1.0)
    np.testing.assert_array_equal(loc.loglik(good), loc.model.loglik(good, checked=True))
    for fn in (loc.loglik, loc.model.loglik):
        with pytest.raises(ValueError, match=r"shape \(720,\)"):
            fn(np.full(1440, 1.0))
        for value in (1e7, -5.0, np.nan):
            bad = good.copy()
            bad[3] = value
            with pytest.raises(ValueError, match="scan"):
                fn(bad)
    if mode == "beam":
        with pytest.raises(ValueError, match="scan"):
            loc.model.raw_loglik(np.full(10, 1.0))


def test_use_before_reset_is_a_value_error_too():
    loc = localizers.make("markov", headings=4, subcell=1)
    for call in (lambda: loc.update(np.zeros(72)), lambda: loc.update_batch(np.zeros((2, 72)))):
        with pytest.raises(ValueError, match="before reset"):
            call()
        with pytest.raises(localizers.NotResetError):
            call()


def test_a_failed_reset_leaves_no_half_bound_localizer():
    loc = localizers.make("markov", headings=8, subcell=1, beams=60)
    loc.reset(builtin_map("paper-10x10"), LidarSpec())
    with pytest.raises(ValueError, match="divisor of the bin count"):
        loc.reset(SMALL, SPEC)                       # 60 beams do not divide 72 bins
    with pytest.raises(ValueError, match="before reset.*failed"):
        loc.update(np.full(72, -1.0))
    assert loc.belief_full is None          # was the old map's (8, 12, 12) belief
    loc.reset(builtin_map("paper-10x10"), LidarSpec())
    assert loc.update(np.full(720, -1.0)).shape == (12, 12)
    assert loc.belief_full.shape == (8, 12, 12)


@pytest.mark.parametrize("mode", ["beam", "paper"])
def test_a_sensor_with_bins_no_ray_reaches_is_refused(mode):
    # rays=360 of 720 bins: every other bin always reads -1, which the models took for "no
    # wall there" (default beams are even bins, the rays land in odd ones: cell error 18.8,
    # worse than the uniform belief's 19.1 on paper-50x50 only by luck).
    loc = localizers.make("markov", mode=mode, **({"subcell": 1, "headings": 8} if mode == "beam" else {}))
    with pytest.raises(ValueError, match=r"ray in every scan bin.*rays=360, bins=720.*bins=360"):
        loc.reset(builtin_map("paper-10x10"), LidarSpec(rays=360))
    for ok in (LidarSpec(rays=1440), LidarSpec(bins=360, rays=360)):
        assert loc.reset(builtin_map("paper-10x10"), ok).shape == (12, 12)
    # the models themselves refuse it, for code that builds one without the localizer
    model = BeamModel if mode == "beam" else PaperModel
    with pytest.raises(ValueError, match="ray in every scan bin"):
        model(builtin_map("paper-10x10"), LidarSpec(rays=360))


@pytest.mark.parametrize("name", ["uniform", "markov"])
def test_update_batch_checks_its_scans(name):
    loc = localizers.make(name, **({"headings": 4, "subcell": 1} if name == "markov" else {}))
    loc.reset(SMALL, SPEC)
    with pytest.raises(ValueError, match=r"shape \(N, 72\)"):
        loc.update_batch(np.full(72, -1.0))          # one scan is not 72 scans
    with pytest.raises(ValueError, match="NaN or inf"):
        loc.update_batch(np.full((3, 72), np.nan))
    assert loc.update_batch(np.full((3, 72), -1.0)).shape == (3,) + SMALL.shape
    # the values: each scan's one-shot belief, as a fresh localizer gives it
    rng = np.random.default_rng(5)
    scans = np.stack([_scan(SMALL, SPEC, _free_pose(SMALL, rng)) for _ in range(3)])
    batch = loc.update_batch(scans)
    for scan, got in zip(scans, batch):
        loc.reset(SMALL, SPEC)
        np.testing.assert_array_equal(got, loc.update(scan))


@pytest.mark.parametrize("kwargs, spec, match", [
    ({"sigma": 1e12}, LidarSpec(), "likelihood table would have"),            # MemoryError
    ({"sigma": 1e5}, LidarSpec(), "likelihood table would have"),             # 60 s and more
    ({"sigma_slope": 1e6}, LidarSpec(), "likelihood table would have"),       # MemoryError
    ({"range_resolution": 1e-7}, LidarSpec(), "likelihood table would have"), # hung
    ({}, LidarSpec(max_range=1e6), "likelihood table would have"),            # MemoryError
    ({"mode": "paper", "bin_width": 1e-9}, LidarSpec(), "bin_width of at least"),   # MemoryError
])
def test_settings_whose_tables_outgrow_memory_are_refused(kwargs, spec, match):
    kwargs = dict(kwargs)
    mode = kwargs.pop("mode", "beam")
    if mode == "beam":
        kwargs.update(headings=8, subcell=1)
    loc = localizers.make("markov", mode=mode, **kwargs)
    with pytest.raises(ValueError, match=match):
        loc.reset(builtin_map("paper-10x10"), spec)


@pytest.mark.parametrize("mode, flag", [("beam", "parallel"), ("paper", "original_binning")])
def test_flags_must_be_booleans(mode, flag):
    # bool("no") and bool("False") are True: the string switched the option on
    kw = {"headings": 8, "subcell": 1} if mode == "beam" else {}
    for bad in ("no", "False", 1, None):
        with pytest.raises(TypeError, match=f"{flag} must be True or False"):
            localizers.make("markov", mode=mode, **kw, **{flag: bad}).reset(builtin_map("paper-10x10"), LidarSpec())
    assert localizers.make("markov", mode=mode, **kw, **{flag: np.True_}).reset(
        builtin_map("paper-10x10"), LidarSpec()).shape == (12, 12)


def test_a_lattice_that_outgrows_memory_is_refused():
    # 1e6 m cells and a 5 m range: 'auto' asked for 1.2 million points per cell axis, and
    # the lattice died in np.meshgrid before the beam model's own size check.
    huge = OccupancyMap(np.pad(np.zeros((4, 4), np.uint8), 1, constant_values=1), 1e6)
    loc = localizers.make("markov", headings=8)
    with pytest.raises(ValueError, match="smaller subcell"):
        loc.reset(huge, LidarSpec(bins=72, max_range=5.0))


def test_auto_beams_never_starves_a_bin_count_without_divisors():
    from localizers.markov.beam import auto_beams

    assert auto_beams(720) == 60 and auto_beams(1000) == 50 and auto_beams(36) == 36
    assert auto_beams(541) == 541 and auto_beams(359) == 359      # primes: every bin
    assert auto_beams(128) == 32
    loc = localizers.make("markov", headings=8, subcell=1)
    loc.reset(SMALL, LidarSpec(bins=541, max_range=2.5))
    assert loc.model.n_beams == 541


def test_memory_guard_names_the_right_remedy():
    big = OccupancyMap(np.zeros((600, 600), np.uint8), cell_size=0.05)
    with pytest.raises(ValueError, match="smaller subcell"):
        BeamModel(big, LidarSpec(), headings=48, subcell=1)


def test_bad_options_give_clear_errors():
    with pytest.raises(ValueError, match="mode must be"):
        localizers.make("markov", mode="particles")
    with pytest.raises(ValueError, match="exactly 8 headings"):
        localizers.make("markov", mode="paper", headings=16)
    with pytest.raises(TypeError, match="beam-mode option"):
        localizers.make("markov", mode="paper", subcell=2)
    with pytest.raises(TypeError, match="unexpected option 'bogus'"):
        localizers.make("markov", bogus=1)
    loc = localizers.make("markov", beams=7)
    with pytest.raises(ValueError, match="divisor of the bin count"):
        loc.reset(SMALL, SPEC)
    for key, bad, what in (("sigma_slope", -0.1, "finite number of metres per metre >= 0"),
                           ("sigma_slope", float("nan"), "finite number of metres per metre >= 0"),
                           ("sigma_band", 0.0, "finite number of metres > 0")):
        with pytest.raises(ValueError, match=f"{key} must be a {what}"):
            localizers.make("markov", **{key: bad}).reset(SMALL, SPEC)
    for key, bad in (("sigma", "x"), ("p_rand", "0.1"), ("beam_weight", "1"), ("range_resolution", None),
                     ("headings", 2.5)):
        with pytest.raises(TypeError, match=f"{key} must be"):
            MarkovLocalizer("beam", **{key: bad}).reset(SMALL, SPEC)
    with pytest.raises(TypeError, match="beam-mode option"):
        localizers.make("markov", mode="paper", sigma_slope=0.1)
    with pytest.raises(TypeError, match="floor must be a number"):
        localizers.make("markov", floor="0.1")
    for bad, err in (({"trans_per_m": float("nan")}, ValueError), ({"rot_per_rad": float("inf")}, ValueError),
                     ({"trans_per_m": -5.0}, ValueError), ({"rot_per_m": "0.1"}, TypeError)):
        with pytest.raises(err, match=f"MotionModel.{next(iter(bad))} must be"):
            localizers.make("markov", motion=bad)


def test_registry_errors():
    assert "markov" in localizers.available()
    with pytest.raises(ValueError, match="unknown localizer 'markovv'"):
        localizers.make("markovv")
    localizers.register("broken-markov", "localizers.markov.does_not_exist:Nope", overwrite=True)
    with pytest.raises(ImportError, match="broken-markov"):
        localizers.make("broken-markov")


# ---------------------------------------------------------------------- motion
def test_translate_moves_mass_by_the_rotated_displacement():
    K, H, W = 8, 21, 21
    bel = np.zeros((K, H, W))
    valid = np.ones((H, W), bool)
    for k in range(K):
        bel[k, 10, 10] = 1.0
    mm = MotionModel(0.0, 0.0, 0.0)
    out = mm.apply(bel, valid, 1.0, np.array([4.0, 0.0, 0.0]))
    for k in range(K):  # heading k moves 4 lattice units along theta_k (row = y, col = x)
        th = 2 * math.pi * k / K
        r, c = np.unravel_index(np.argmax(out[k]), (H, W))
        assert abs(r - (10 + 4 * math.sin(th))) <= 0.5 + 1e-9 and abs(c - (10 + 4 * math.cos(th))) <= 0.5 + 1e-9
    np.testing.assert_allclose(out.sum(axis=(1, 2)), 1.0, atol=1e-12)   # nothing hit a wall
    walls = valid.copy()
    walls[:, 13:] = False
    out = mm.apply(bel, walls, 1.0, np.array([4.0, 0.0, 0.0]))
    assert out[0].sum() < 1e-6 and out[2].sum() > 0.99                  # east runs into the wall


def test_rotate_headings_exact_and_blurred():
    bel = np.zeros((8, 3, 3))
    bel[1, 1, 1] = 1.0
    out = rotate_headings(bel, 1.0, 0.0)
    assert out[2, 1, 1] > 0.999
    out = rotate_headings(bel, -2.0, 0.0)
    assert out[7, 1, 1] > 0.999                                          # circular
    out = rotate_headings(bel, 0.5, 0.0)
    assert out[1, 1, 1] == pytest.approx(out[2, 1, 1], rel=1e-9) and out.sum() == pytest.approx(1.0)


def test_translate_layers_handles_fractional_shifts():
    bel = np.zeros((1, 9, 9))
    bel[0, 4, 4] = 1.0
    out = translate_layers(bel, np.ones((9, 9), bool), np.array([[0.0, 0.5]]), np.zeros((1, 2, 2)))
    assert out[0, 4, 4] == pytest.approx(out[0, 4, 5], rel=1e-6)
    assert out.sum() == pytest.approx(1.0)


def _noise_points(axis_sds, wide=1.0):
    """The quadrature of the motion noise from its definition: standard-normal points on a
    grid over [-4, 4] per axis of the noise ellipse (``axis_sds``: each axis' widest sd, in
    lattice units), of step 0.5 / max(1, widest sd of all) while that is below 2, else
    min(0.5, wide / the axis' own sd) (points ``wide`` lattice units apart: half a unit in
    the 2-D translation, one on the heading circle); weights exp(-|z|^2 / 2), normalized."""
    widest = max(axis_sds)
    axes = []
    for sd in axis_sds:
        step = 0.5 / max(1.0, widest) if widest < 2.0 else min(0.5, wide / sd) if sd > 0 else 0.5
        n = math.ceil(4.0 / step)
        axes.append([i * step for i in range(-n, n + 1)])
    pts = [p for p in itertools.product(*axes)]
    w = [math.exp(-0.5 * sum(z * z for z in p)) for p in pts]
    return pts, [x / sum(w) for x in w]


def _linear_taps(x):
    """Linear interpolation of the point x (one axis): {lattice point: weight}."""
    lo = math.floor(x)
    return {lo: 1.0 - (x - lo), lo + 1: x - lo}


def _translate_reference(bel, valid, shift_rc, covs):
    """translate_layers from its definition: every source point sends its mass to
    ``point + shift + e`` for the noise points ``e = V diag(sd) z`` of covs[k] (eigenvectors
    V, standard deviations sd), each shared among its four lattice neighbours bilinearly."""
    K, H, W = bel.shape
    out = np.zeros_like(bel)
    per_layer = [[math.sqrt(max(v, 0.0)) for v in np.linalg.eigh(covs[k])[0]] for k in range(K)]
    pts, wts = _noise_points([max(sd[i] for sd in per_layer) for i in range(2)], wide=0.5)
    for k in range(K):
        vals, vecs = np.linalg.eigh(covs[k])
        sd = np.sqrt(np.maximum(vals, 0.0))
        kernel = {}
        for z, wz in zip(pts, wts):
            e = vecs @ (sd * np.array(z))
            for r, wr in _linear_taps(shift_rc[k, 0] + e[0]).items():
                for c, wc in _linear_taps(shift_rc[k, 1] + e[1]).items():
                    kernel[r, c] = kernel.get((r, c), 0.0) + wz * wr * wc
        for i in range(H):
            for j in range(W):
                for (r, c), wk in kernel.items():
                    ti, tj = i + r, j + c
                    if 0 <= ti < H and 0 <= tj < W and valid[ti, tj]:
                        out[k, ti, tj] += bel[k, i, j] * wk
    return out


def _rotate_reference(bel, shift, var):
    """rotate_headings from its definition: layer k sends its mass to heading
    ``k + shift + sd z`` for the noise points z, each shared between its two neighbouring
    layers linearly, circularly (taps <= 1e-12, after adding up those a whole turn apart
    when the window is longer than the circle, dropped)."""
    K = bel.shape[0]
    pts, wts = _noise_points([math.sqrt(var)])
    taps = {}
    for (z,), wz in zip(pts, wts):
        for o, wo in _linear_taps(shift + math.sqrt(var) * z).items():
            taps[o] = taps.get(o, 0.0) + wz * wo
    if max(taps) - min(taps) + 1 > K:
        folded = {}
        for o, wo in taps.items():
            folded[o % K] = folded.get(o % K, 0.0) + wo
        taps = folded
    out = np.zeros_like(bel)
    for k in range(K):
        for o, wo in taps.items():
            if wo > 1e-12:
                out[(k + o) % K] += wo * bel[k]
    return out


def _moments(kernel_out, axis_offsets):
    """Mean and variance of a 1-D distribution over integer offsets."""
    p = np.asarray(kernel_out, dtype=float)
    mean = float((p * axis_offsets).sum() / p.sum())
    return mean, float((p * (axis_offsets - mean) ** 2).sum() / p.sum())


@pytest.mark.parametrize("frac", [0.0, 0.1, 0.2, 0.5, 0.77, 0.9])
@pytest.mark.parametrize("var", [0.0, 0.01, 0.09, 0.6, 4.0])
def test_motion_moves_the_mean_by_exactly_the_shift(frac, var):
    # A Gaussian centred between lattice points and sampled on them has its mean pulled to
    # the nearest point (0.2 moved 0.121): 10 steps of 0.2 moved 1.2, not 2.
    H = W = 41
    bel = np.zeros((1, H, W))
    bel[0, 20, 20] = 1.0
    cov = np.array([[[var, 0.3 * var], [0.3 * var, 0.5 * var]]])
    out = translate_layers(bel, np.ones((H, W), bool), np.array([[3.0 + frac, -2.0 + 0.5 * frac]]), cov)
    rows, cols = np.arange(H) - 20.0, np.arange(W) - 20.0
    mr, vr = _moments(out[0].sum(axis=1), rows)
    mc, vc = _moments(out[0].sum(axis=0), cols)
    assert out.sum() == pytest.approx(1.0, abs=1e-12)
    assert mr == pytest.approx(3.0 + frac, abs=1e-12) and mc == pytest.approx(-2.0 + 0.5 * frac, abs=1e-12)
    # the noise's variance is kept (to the quadrature's 4-sigma cut) and interpolation adds
    # at most 1/4 per axis
    assert 0.998 * var - 1e-12 <= vr <= var + 0.25 + 1e-12
    assert 0.998 * 0.5 * var - 1e-12 <= vc <= 0.5 * var + 0.25 + 1e-12
    K = 40                                       # wider than the kernel: no wrapping
    hb = np.zeros((K, 1, 1))
    hb[0] = 1.0
    moved = rotate_headings(hb, 2.0 + frac, var)[:, 0, 0]
    offsets = np.arange(K, dtype=float)
    offsets[offsets > K // 2] -= K               # the circle, unrolled around layer 0
    m, v = _moments(moved, offsets)
    assert m == pytest.approx(2.0 + frac, abs=1e-12)
    assert 0.998 * var - 1e-12 <= v <= var + 0.25 + 1e-12


@pytest.mark.parametrize("sd", [2.0, 3.0, 6.0])
@pytest.mark.parametrize("angle", [0.0, 0.3, math.pi / 4])
def test_a_wide_turned_blur_is_the_gaussian_it_stands_for(sd, angle):
    """A blur two lattice units wide or more, its ellipse turned against the lattice (the
    heading layers between the axes): the kernel against its definition, the expected
    bilinear interpolation of frac + e, e ~ N(0, cov), from a quadrature 0.05 lattice units
    fine on the lattice's own axes. Noise points one lattice unit apart along the turned
    axes left a moire: off by 22 % of the peak at sd 3 and 45 degrees, 27 % at sd 6."""
    from localizers.markov.motion import translate_plan

    c, s = math.cos(angle), math.sin(angle)
    rot = np.array([[c, -s], [s, c]])
    cov = rot @ np.diag([sd ** 2, (0.8 * sd) ** 2]) @ rot.T
    frac = np.array([0.3, 0.6])
    _, kernels, half = translate_plan(frac[None], cov[None])
    h = 0.05
    g = np.arange(-math.ceil(6 * sd / h), math.ceil(6 * sd / h) + 1) * h
    er, ec = np.meshgrid(g, g, indexing="ij")
    inv = np.linalg.inv(cov)
    w = np.exp(-0.5 * (inv[0, 0] * er ** 2 + 2 * inv[0, 1] * er * ec + inv[1, 1] * ec ** 2)).ravel()
    w /= w.sum()
    xr, xc = (frac[0] + er).ravel(), (frac[1] + ec).ravel()
    want = np.zeros((2 * half + 1, 2 * half + 1))
    lr, lc = np.floor(xr).astype(int), np.floor(xc).astype(int)
    tr, tc = xr - lr, xc - lc
    for dr in (0, 1):
        for dc in (0, 1):
            r, cc = lr + dr + half, lc + dc + half
            inside = (r >= 0) & (r <= 2 * half) & (cc >= 0) & (cc <= 2 * half)
            wt = w * (tr if dr else 1 - tr) * (tc if dc else 1 - tc)
            np.add.at(want, (r[inside], cc[inside]), wt[inside])
    assert np.abs(kernels[0] - want).max() <= 0.05 * want.max()


def test_noise_that_leaves_the_lattice_is_left_out_exactly():
    # A blur wider than the lattice: the noise points that land beyond it from everywhere
    # are not generated, and what stays is what the whole grid would give.
    rng = np.random.default_rng(5)
    bel = rng.random((2, 5, 6))
    valid = rng.random((5, 6)) < 0.8
    shift = np.array([[0.3, -1.2], [2.5, 0.7]])
    covs = np.array([[[9.0, 2.0], [2.0, 6.0]], [[16.0, 0.0], [0.0, 1.0]]])   # sd 2.4-4: 4 sd > reach
    np.testing.assert_allclose(translate_layers(bel, valid, shift, covs),
                               _translate_reference(bel, valid, shift, covs), rtol=1e-12, atol=1e-15)


@pytest.mark.parametrize("motion", [{"trans_per_m": 1e3}, {"floor_trans": 1e4}, {"rot_per_m": 1e6}])
def test_absurd_motion_noise_is_cheap_and_spreads_the_belief(motion):
    # The blur kernel of trans_per_m = 1e3 outgrew memory (MemoryError in the first update).
    loc = localizers.make("markov", headings=8, subcell=2, motion=motion)
    m = builtin_map("paper-10x10")
    loc.reset(m, LidarSpec())
    scan = _scan(m, LidarSpec(), _free_pose(m, np.random.default_rng(1)))
    loc.update(scan)
    # the prediction is spread: flat over the positions (a position blur far wider than the
    # map) or over the headings (a heading blur of many turns); 1.067 over the positions with
    # the moire of noise points a lattice unit apart
    predicted = loc._predict(loc._bel, np.array([2.0, 0.5, 0.1]))
    spread = predicted.sum(axis=1) if "rot_per_m" in motion else predicted.sum(axis=0)
    assert spread.max() / spread.min() < 1.03
    after = loc.update(np.full(720, -1.0), (2.0, 0.5, 0.1))
    assert after.shape == m.shape and np.isfinite(after).all()


def test_wide_blurs_go_through_the_fft_and_agree_with_the_direct_kernel():
    # A blur of tens of lattice steps: the direct loop costs L^2 per point (a 50 m odometry
    # with trans_per_m = 1 on paper-50x50 took 16 s an update).
    from localizers.markov.motion import FFT_KERNEL, _translate, _translate_fft, translate_plan

    rng = np.random.default_rng(9)
    bel = rng.random((3, 9, 11))
    valid = rng.random((9, 11)) < 0.8
    shift = np.array([[2.3, -1.7], [-4.5, 0.2], [0.0, 6.9]])
    covs = np.array([[[25.0, 5.0], [5.0, 16.0]], [[9.0, 0.0], [0.0, 36.0]], [[30.0, -8.0], [-8.0, 20.0]]])
    base, kernels, half = translate_plan(shift, covs, reach=30.0)
    assert 2 * half + 1 > FFT_KERNEL
    direct = _translate(bel, valid, base[:, 0].copy(), base[:, 1].copy(), kernels, half, np.zeros_like(bel))
    np.testing.assert_allclose(_translate_fft(bel, valid, base, kernels, half), direct, rtol=1e-9, atol=1e-14)
    np.testing.assert_allclose(translate_layers(bel, valid, shift, covs), direct, rtol=1e-9, atol=1e-14)
    # and a wide blur on an open lattice still moves the mean exactly
    H = W = 121
    one = np.zeros((1, H, W))
    one[0, 60, 60] = 1.0
    out = translate_layers(one, np.ones((H, W), bool), np.array([[3.4, -2.2]]), np.array([[[36.0, 0.0], [0.0, 36.0]]]))
    mr, _ = _moments(out[0].sum(axis=1), np.arange(H) - 60.0)
    mc, _ = _moments(out[0].sum(axis=0), np.arange(W) - 60.0)
    assert mr == pytest.approx(3.4, abs=1e-9) and mc == pytest.approx(-2.2, abs=1e-9)


def test_many_small_steps_add_up():
    # A filter that under-moves by a fraction of a lattice step each step loses the robot.
    H = W = 40
    bel = np.zeros((1, H, W))
    bel[0, 5, 5] = 1.0
    valid = np.ones((H, W), bool)
    mm = MotionModel()
    for _ in range(10):
        bel = mm.apply(bel, valid, 1.0, np.array([0.2, 0.0, 0.0]))
    cols = np.arange(W)
    mean, _ = _moments(bel[0].sum(axis=0), cols)
    assert mean == pytest.approx(5.0 + 2.0, abs=1e-9)


@pytest.mark.parametrize("seed", range(6))
def test_motion_kernels_match_the_reference_loops(seed):
    rng = np.random.default_rng(seed)
    K, H, W = int(rng.integers(1, 9)), int(rng.integers(1, 12)), int(rng.integers(1, 12))
    bel = rng.random((K, H, W)) * (rng.random((K, H, W)) < 0.7)     # zeros, as a scattered lattice has
    valid = rng.random((H, W)) < 0.8
    shift = rng.normal(0.0, 3.0, (K, 2))
    a = rng.normal(0.0, 0.8, (K, 2, 2))
    covs = a @ a.transpose(0, 2, 1)                                   # anisotropic, rotated
    np.testing.assert_allclose(translate_layers(bel, valid, shift, covs),
                               _translate_reference(bel, valid, shift, covs), rtol=1e-12, atol=1e-15)
    for shift_k, var in ((float(rng.normal(0.0, 4.0)), 0.0), (-2.5, 0.3), (1.25, 4.0), (0.5, 1e4)):
        np.testing.assert_allclose(rotate_headings(bel, shift_k, var), _rotate_reference(bel, shift_k, var),
                                   rtol=1e-12, atol=1e-15)


def test_huge_odometry_is_cheap_and_leaves_only_the_prior():
    loc = localizers.make("markov", headings=8, subcell=2)
    m = builtin_map("paper-10x10")
    loc.reset(m, LidarSpec())
    scan = _scan(m, LidarSpec(), _free_pose(m, np.random.default_rng(1)))
    one_shot = loc.update(scan)
    for odo in ((3000.0, 0.0, 0.0), (1e300, -1e300, 0.5)):   # every hypothesis leaves the map
        loc.update(scan)
        np.testing.assert_allclose(loc.update(scan, odo), one_shot, rtol=1e-12, atol=1e-15)
    turn = MotionModel().rotation(np.array([0.0, 0.0, 1e25]), 8)
    assert turn is not None and abs(turn[0]) <= 4 and math.isfinite(turn[1])
    assert loc.update(scan, (0.0, 0.0, 1e25)).shape == m.shape
    # a turn so large that its noise is wider than every heading: uniform headings (the
    # variance overflowed to an OverflowError beyond ~1e154 rad)
    bel = np.random.default_rng(2).random((8, 5, 6))
    for dth in (1e200, 1.7e308):
        shift, var = MotionModel().rotation(np.array([0.0, 0.0, dth]), 8)
        moved = rotate_headings(bel, shift, var)
        # (uniform up to the kernel's cut at 4 sigma, 6e-5 of its mass)
        np.testing.assert_allclose(moved, np.broadcast_to(bel.mean(0), bel.shape), rtol=1e-4)
        assert loc.update(scan, (0.0, 0.0, dth)).shape == m.shape
    # a whole turn more changes the shift not at all
    a = MotionModel().rotation(np.array([0.1, 0.0, 0.4]), 8)[0]
    b = MotionModel().rotation(np.array([0.1, 0.0, 0.4 + 4 * math.pi]), 8)[0]
    assert a == pytest.approx(b, abs=1e-12)


# ---------------------------------------------------------------------- tracking
def _run_walk(loc, env, steps, kidnap_at=None, seed=0):
    obs, info = env.reset(seed=seed)
    loc.reset(env.unwrapped.occupancy_map, env.unwrapped.lidar)
    far = []
    for t in range(steps):
        belief = loc.update(obs["scan"], obs["odometry"])
        am = np.array(np.unravel_index(np.argmax(belief), belief.shape))
        far.append(int(np.abs(am - np.array(info["cell"])).max()))
        if kidnap_at is not None and t + 1 == kidnap_at:
            env.unwrapped.kidnap()
        obs, _, _, _, info = env.step(belief)
    return np.array(far)


def test_tracking_converges_and_recovers_after_kidnap():
    env = gym.make("GridLidarLoc-v0", motion="random_walk")
    good = 0
    for seed in range(3):
        loc = localizers.make("markov", headings=36, subcell=3)
        far = _run_walk(loc, env, 36, kidnap_at=18, seed=seed)
        # within one cell for the last steps of both halves
        good += (far[12:18] <= 1).mean() >= 0.8 and (far[30:] <= 1).mean() >= 0.8
    assert good >= 2


def test_tracking_with_zero_odometry_is_the_floored_belief_times_the_likelihood():
    """Without motion a tracking step is Bayes' rule on the last belief mixed with the
    floor: post2 ~ ((1 - floor) post1 + floor prior) L(scan2), with L(scan2) ~ the one-shot
    posterior of scan2 under the uniform prior of these states (one point per cell). The
    first update from the prior is the one-shot update itself."""
    loc = localizers.make("markov", headings=4, subcell=1, beams=36, sigma=0.3, floor=0.05)
    loc.reset(SMALL, SPEC)
    scan1, scan2 = _scan(SMALL, SPEC, (2.0, 0.7, 0.3)), _scan(SMALL, SPEC, (1.2, 1.6, 2.0))
    one1 = loc.update(scan1)
    post1 = loc.belief_full.copy()
    loc.reset(SMALL, SPEC)
    loc.update(scan2)
    oneshot2 = loc.belief_full.copy()
    loc.reset(SMALL, SPEC)
    np.testing.assert_allclose(loc.update(scan1, odometry=(0.0, 0.0, 0.0)), one1, atol=1e-12)
    loc.update(scan2, odometry=(0.0, 0.0, 0.0))
    free = SMALL.free_mask
    prior = np.where(free, 1.0, 0.0)[None] / (4 * free.sum())
    want = (0.95 * post1 + 0.05 * prior) * oneshot2
    want /= want.sum()
    np.testing.assert_allclose(loc.belief_full[:, free], want[:, free], rtol=1e-9, atol=1e-15)
    # the first scan counts: forgetting it (the one-shot belief of scan2) is far outside that tolerance
    ratio = loc.belief_full[:, free] / oneshot2[:, free]
    assert ratio.max() / ratio.min() > 10.0



@pytest.mark.parametrize("odometry", [(0.6, 0.25, 0.5), (-0.3, 0.0, -2.0), (0.0, 0.0, 0.7)])
def test_a_tracking_step_matches_the_filter_equations(odometry):
    """A whole tracking step against its equations, from independent parts: the moved
    belief of every heading layer (the displacement R(theta_k) (dx, dy), the odometry noise
    and the heading bin's lateral spread as a Gaussian, then the turn, blurred), mixed with
    the floor, times the brute-force likelihood of the second scan."""
    K, J, n, beams, sigma, eps, tau, floor = 4, 3, 2, 36, 0.3, 0.05, 0.5, 0.05
    spec = LidarSpec(bins=72, max_range=2.5, min_range=0.1, dropout=0.02)
    motion = MotionModel(trans_per_m=0.15, rot_per_rad=0.1, rot_per_m=0.05, floor_trans=0.02, floor_rot=0.01)
    loc = MarkovLocalizer("beam", headings=K, heading_samples=J, subcell=n, beams=beams, sigma=sigma,
                          p_rand=eps, beam_weight=tau, motion=motion, floor=floor)
    loc.reset(SMALL, spec)
    kw = dict(K=K, J=J, n=n, beams=beams, sigma=sigma, eps=eps, tau=tau, res=0.01)
    scan1, scan2 = _scan(SMALL, spec, (2.1, 0.6, 0.3)), _scan(SMALL, spec, (2.5, 0.9, 0.8))
    loc.update(scan1)
    loc.update(scan2, odometry)

    points, ll1 = brute_beam_loglik(SMALL, spec, scan1, **kw)
    _, ll2 = brute_beam_loglik(SMALL, spec, scan2, **kw)
    prior = _brute_prior(points, K)
    post1 = prior * np.exp(ll1 - ll1.max())
    post1 /= post1.sum()
    # the dense lattice (rows = y) of n x n points per cell
    H, W = SMALL.shape[0] * n, SMALL.shape[1] * n
    a = SMALL.cell_size / n
    idx = [(int(round((y - SMALL.origin[1]) / a - 0.5)), int(round((x - SMALL.origin[0]) / a - 0.5)))
           for _, _, x, y in points]
    valid = np.zeros((H, W), bool)
    dense = np.zeros((K, H, W))
    for p, (i, j) in enumerate(idx):
        valid[i, j] = True
        dense[:, i, j] = post1[:, p]
    dx, dy, dth = odometry
    dist = math.hypot(dx, dy)
    if dist > 0:
        shift, covs = np.zeros((K, 2)), np.zeros((K, 2, 2))
        for k in range(K):
            th = 2 * math.pi * k / K
            wx, wy = math.cos(th) * dx - math.sin(th) * dy, math.sin(th) * dx + math.cos(th) * dy
            shift[k] = (wy / a, wx / a)
            along = np.array([wy, wx]) / dist                       # (row, col)
            across = np.array([along[1], -along[0]])
            iso = (motion.trans_per_m * dist + motion.floor_trans) / a
            lateral = dist * (2 * math.pi / K) / math.sqrt(12) / a   # a heading uniform over its bin
            covs[k] = iso ** 2 * np.eye(2) + lateral ** 2 * np.outer(across, across)
        dense = _translate_reference(dense, valid, shift, covs)
    turn_sd = (motion.rot_per_rad * abs(dth) + motion.rot_per_m * dist + motion.floor_rot) / (2 * math.pi / K)
    dense = _rotate_reference(dense, dth / (2 * math.pi / K), turn_sd ** 2)
    moved = np.array([dense[:, i, j] for i, j in idx]).T             # (K, P)
    predicted = (1 - floor) * moved / moved.sum() + floor * prior
    post2 = predicted * np.exp(ll2 - ll2.max())
    post2 /= post2.sum()
    want = np.zeros((K,) + SMALL.shape)
    for p, (r, c, _, _) in enumerate(points):
        want[:, r, c] += post2[:, p]
    free = SMALL.free_mask
    np.testing.assert_allclose(np.log(loc.belief_full[:, free]), np.log(want[:, free]), atol=1e-9, rtol=0)
    # the motion counts: the one-shot belief of scan2 is far outside that tolerance
    loc.reset(SMALL, spec)
    loc.update(scan2)
    assert np.abs(np.log(loc.belief_full[:, free]) - np.log(want[:, free])).max() > 0.1

def test_env_three_lines():
    env = gym.make("GridLidarLoc-v0")
    obs, info = env.reset(seed=3)
    loc = localizers.make("markov", mode="paper")
    loc.reset(env.unwrapped.occupancy_map, env.unwrapped.lidar)
    obs, reward, *_ , info = env.step(loc.update(obs["scan"]))
    assert np.isfinite(reward) and "cell_error" in info


def test_reset_on_the_same_map_keeps_the_precomputation():
    """Resetting on an equal map and sensor restarts from the prior without casting the
    expected scans again; another map or sensor builds a new model."""
    m = builtin_map("paper-10x10")
    loc = MarkovLocalizer("beam", headings=8, subcell=2)
    prior = loc.reset(m, LidarSpec())
    model = loc.model
    scan = _scan(m, LidarSpec(), _free_pose(m, np.random.default_rng(0)))
    first = loc.update(scan)
    again = loc.reset(builtin_map("paper-10x10"), LidarSpec())
    assert loc.model is model
    np.testing.assert_array_equal(again, prior)
    np.testing.assert_array_equal(loc.update(scan), first)            # the prior really is back
    loc.reset(m, LidarSpec(max_range=8.0))
    assert loc.model is not model and loc.model.spec.max_range == 8.0
    loc.reset(builtin_map("paper-50x50"), LidarSpec())
    assert loc.model.map.shape == (56, 56)


@pytest.mark.parametrize("K", [1, 3, 5, 8, 9, 16, 18, 20, 24, 30, 36, 48, 72])
def test_heading_samples_are_centred_on_their_state(K):
    """The J samples of state k are the midpoints of J equal parts of its heading bin, so
    their mean is theta_k for every J (with even J, offsets (j - J//2) / J put it half a
    sample below: a quarter of the bin for J = 2, about -5 deg for K = 18)."""
    from localizers.markov.beam import auto_heading_samples, samples_on_whole_bins

    spec = LidarSpec(bins=720, max_range=5.0)
    J = auto_heading_samples(K, spec.bins)
    assert samples_on_whole_bins(K, J, spec.bins) and K * J >= 36
    model = BeamModel(SMALL, spec, headings=K, heading_samples=J, subcell=1, beams=36)
    assert model.shift_mode                          # auto J keeps every sample on a whole bin
    step = 2 * math.pi / K
    want = np.array([[step * (k - 0.5 + (j + 0.5) / J) for j in range(J)] for k in range(K)])
    np.testing.assert_allclose(model.sample_headings, want, rtol=0, atol=1e-12)
    np.testing.assert_allclose(model.sample_headings.mean(axis=1), step * np.arange(K), rtol=0, atol=1e-12)


def test_auto_heading_samples_keep_even_samples_on_whole_bins():
    from localizers.markov.beam import auto_heading_samples, samples_on_whole_bins

    # 24 x 2 samples would sit at odd multiples of 3.75 bins: J = 3 is the smallest on whole bins
    assert not samples_on_whole_bins(24, 2, 720) and auto_heading_samples(24, 720) == 3
    assert samples_on_whole_bins(18, 2, 720) and auto_heading_samples(18, 720) == 2
    assert samples_on_whole_bins(8, 5, 720) and not samples_on_whole_bins(72, 10, 720)


@pytest.mark.parametrize("offset", [-0.45, -0.25, 0.0, 0.25, 0.45])
def test_a_heading_inside_a_state_with_two_samples_is_that_state(offset):
    """K = 18 (J = 2): a robot within half a state of theta_5 is state 5 on both sides; with
    the samples at -5 deg and 0 it was state 6 from +0.45 of a state on."""
    g = np.ones((8, 9), np.uint8)
    g[1:-1, 1:-1] = 0
    g[3, 3] = g[2, 6] = g[5, 5] = 1
    m = OccupancyMap(g, 1.0)
    spec = LidarSpec(bins=720, max_range=20.0)
    model = BeamModel(m, spec, headings=18, subcell=1, beams=None, sigma=0.05)
    assert model.J == 2
    x, y = m.center_of(4, 2)
    point = int(np.flatnonzero(np.abs(model.lattice.xy - (x, y)).sum(1) < 1e-9)[0])
    theta = 2 * math.pi / 18 * (5 + offset)
    ranges = GridRaycaster(m).cast_poses(np.array([[x, y, theta]]), spec.bin_centers(), spec.max_range)[0]
    ll = model.loglik(np.where(np.isfinite(ranges), ranges, -1.0))[:, point]
    post = np.exp(ll - ll.max())
    assert post[5] / post.sum() > 0.99


def test_model_settings_are_read_only_and_shown():
    """reset() keeps the model of an unchanged map and sensor, so a sigma set afterwards was
    ignored on that map and used on the next one; the settings are read-only now."""
    loc = MarkovLocalizer("beam", headings=8, sigma=0.3, floor=0.01, subcell=1)
    for name, value in (("sigma", 0.1), ("K", 16), ("mode", "paper"), ("model_kwargs", {})):
        with pytest.raises(AttributeError, match="no setter"):
            setattr(loc, name, value)
    kw = loc.model_kwargs
    kw["subcell"] = 3                                   # a copy: the localizer keeps its own
    assert loc.model_kwargs == {"subcell": 1}
    assert repr(loc) == "MarkovLocalizer(mode='beam', headings=8, subcell=1, sigma=0.3, floor=0.01)"
    assert repr(MarkovLocalizer("paper")) == "MarkovLocalizer(mode='paper', headings=8)"



def test_a_reading_below_min_range_scores_as_no_return():
    spec = LidarSpec(bins=72, max_range=2.5, min_range=0.5)
    model = BeamModel(SMALL, spec, headings=4, subcell=1, beams=None)
    scan = _scan(SMALL, spec, _free_pose(SMALL, np.random.default_rng(3))).astype(np.float64)
    below, none = scan.copy(), scan.copy()
    below[[3, 40]] = (0.0, 0.3)
    none[[3, 40]] = -1.0
    np.testing.assert_array_equal(model.loglik(below), model.loglik(none))
    at = scan.copy()
    at[3] = 0.5                                          # the min range itself is a range
    assert model.measured_levels(at)[3] == 50


@pytest.mark.parametrize("spec", [LidarSpec(bins=72, max_range=20.0, angle_jitter=0.1),
                                  LidarSpec(bins=72, max_range=20.0, angle_jitter=0.05, dropout=0.2),
                                  LidarSpec(bins=72, rays=100, max_range=20.0, angle_jitter=0.03),
                                  LidarSpec(bins=72, rays=144, max_range=20.0, dropout=0.3)])
def test_bin_dropout_is_the_share_of_empty_bins_the_sensor_makes(spec):
    """In a closed room every ray hits a wall in range, so a bin reads -1 only when no ray
    was binned into it: the simulated share against bin_dropout (0.0087 rad bins of 720 and
    0.01 rad jitter leave 32 % of them empty; the models had taken the spec's dropout)."""
    from beliefloc_gym.lidar import LidarSensor
    from localizers.markov.model import bin_dropout

    sensor = LidarSensor(spec, GridRaycaster(SMALL))
    rng = np.random.default_rng(0)
    x, y = SMALL.center_of(*np.argwhere(SMALL.free_mask)[0])
    share = np.array([np.mean(sensor.scan((x, y, 0.3), rng) == -1.0) for _ in range(2000)])
    # scans are independent; bins within a scan are not, so the error is taken over scans
    assert share.mean() == pytest.approx(bin_dropout(spec), abs=4 * share.std() / math.sqrt(share.size))
    assert bin_dropout(LidarSpec(dropout=0.02)) == 0.02 and bin_dropout(LidarSpec()) == 0.0


@pytest.mark.parametrize("k", range(8))
def test_motion_moves_each_heading_layer_by_the_composed_pose(k):
    """Noise-free motion of a point mass at heading layer k: the robot-frame odometry
    (dx, dy, dtheta), dy != 0, rotated by theta_k into the world (row = y, col = x), then
    the heading turned by dtheta: the moved mean is the pose composition, on a non-square map."""
    from localizers.markov.model import Lattice

    m = OccupancyMap(np.zeros((30, 40), np.uint8), 1.0)
    lat = Lattice(m, 1)
    K, (dx, dy, dth) = 8, (3.0, 2.0, math.pi / 4)
    bel = np.zeros((K,) + lat.shape)
    bel[k, 15, 20] = 1.0
    out = MotionModel(trans_per_m=0.0, rot_per_rad=0.0, rot_per_m=0.0).apply(
        bel, lat.valid, lat.spacing, np.array([dx, dy, dth]))
    theta = 2 * math.pi * k / K
    assert out.sum() == pytest.approx(1.0)
    mean_row = (out.sum(axis=(0, 2)) * np.arange(lat.shape[0])).sum()
    mean_col = (out.sum(axis=(0, 1)) * np.arange(lat.shape[1])).sum()
    assert mean_row == pytest.approx(15 + math.sin(theta) * dx + math.cos(theta) * dy, abs=1e-9)
    assert mean_col == pytest.approx(20 + math.cos(theta) * dx - math.sin(theta) * dy, abs=1e-9)
    assert int(np.argmax(out.sum(axis=(1, 2)))) == (k + 1) % K          # turned by 45 deg = 1 layer
