"""Speed of the Markov localizer (issue 3 performance targets), with in-run baselines.

    python benchmarks/bench_markov.py            # ~1 minute
    python benchmarks/bench_markov.py --quick    # fewer repetitions

Prints, for ``paper-50x50`` (56 x 56 cells, 720 beams):

* beam-mode perception update, 8 headings and 72 headings (targets: <= 20 ms, <= 200 ms);
* expected-scan precomputation for 8 headings (target: <= 1 s);
* paper mode against a straightforward per-beam loop of the same algorithm, measured
  here (target: >= 100x), on ``paper-10x10`` and ``paper-50x50``;
* the tracking step and its motion update on ``paper-50x50``, the motion kernels against
  numpy baselines (per-tap slice sums, ``np.roll``) of the same plan;
* the default one-shot configuration on ``paper-10x10``.

Timings are medians over scans that have returns (an all -1 scan is cached). The CPU
may be shared: the baselines are measured in the same run, so the ratios are the
numbers to read.
"""

from __future__ import annotations

import argparse
import itertools
import time

import numpy as np

from beliefloc_gym import LidarSpec, builtin_map
from beliefloc_gym.evaluation import oneshot_episode
from localizers.markov import BeamModel, MarkovLocalizer, PaperModel
from localizers.markov.model import normal_interval
from localizers.markov.motion import rotate_headings, rotation_taps, translate_layers, translate_plan
from _timing import median_time


def _median_ms(fn, args_list, reps: int) -> float:
    """Median ms of ``fn(a)`` over ``reps`` passes through ``args_list``, after one warm-up
    call (numba compilation, caches)."""
    fn(args_list[0])
    cycle = itertools.cycle(args_list)
    return 1e3 * median_time(lambda: fn(next(cycle)), reps * len(args_list))


def _scans(name: str, n: int, seed: int = 99) -> list[np.ndarray]:
    ep = oneshot_episode(name, n=4 * n, seed=seed)
    keep = [s for s in ep.scans if np.any(s >= 0)]
    return keep[:n]


# ---------------------------------------------------------------------- paper baselines
def paper_loop_table(model: PaperModel, scan: np.ndarray) -> np.ndarray:
    """The appendix as written: beam by beam, each a perception update of every state
    (numpy over states), normalized, a heading shift after each section. Uses the model's
    log-probability table for the binned Gaussian (a conservative baseline)."""
    bel = np.zeros((8,) + model.map.shape)
    bel[:, model.free] = 1.0
    bel /= bel.sum()
    rhat = model.rhat                                  # (8, H, W): direction d per layer d
    for sec in model.sections:
        for b in sec:
            p = np.exp(model.log_p[model.keys(scan[b] - rhat)])
            bel *= p
            bel /= bel.sum()
        bel = np.roll(bel, 1, axis=0)
    return bel


def paper_loop_erf(model: PaperModel, scan: np.ndarray) -> np.ndarray:
    """Like :func:`paper_loop_table` but evaluating the binned Gaussian per state with the
    normal CDF every time, as the original code did (it called ``scipy.stats.norm``)."""
    bel = np.zeros((8,) + model.map.shape)
    bel[:, model.free] = 1.0
    bel /= bel.sum()
    rhat = model.rhat
    bw, sg = model.bin_width, model.sigma
    for sec in model.sections:
        for b in sec:
            d = np.abs(scan[b] - rhat)
            c = np.floor(d) if model.original_binning else bw * np.floor(d / bw)
            bel *= normal_interval((c - bw / 2) / sg, (c + bw / 2) / sg)
            bel /= bel.sum()
        bel = np.roll(bel, 1, axis=0)
    return bel


def bench_paper(name: str, reps: int, n_scans: int) -> None:
    m = builtin_map(name)
    spec = LidarSpec()
    scans = _scans(name, n_scans)
    loc = MarkovLocalizer("paper")
    loc.reset(m, spec)
    fast = _median_ms(lambda s: loc.update(s), scans, reps)
    table = _median_ms(lambda s: paper_loop_table(loc.model, s.astype(np.float64)), scans, 1)
    erf = _median_ms(lambda s: paper_loop_erf(loc.model, s.astype(np.float64)), scans[:2], 1)
    loc.update(scans[0])
    ref = paper_loop_table(loc.model, scans[0].astype(np.float64))
    free = m.free_mask
    err = float(np.max(np.abs(np.log(loc.belief_full[:, free]) - np.log(ref[:, free]))))
    print(f"paper mode, {name:12s}: vectorized {fast:8.3f} ms | per-beam loop (table) {table:8.1f} ms "
          f"= {table / fast:6.0f}x | per-beam loop (normal CDF per state) {erf:8.1f} ms = {erf / fast:7.0f}x "
          f"| max |log-belief diff| {err:.1e}")


# ---------------------------------------------------------------------- beam
def bench_beam(reps: int, n_scans: int) -> None:
    m = builtin_map("paper-50x50")
    spec = LidarSpec()
    scans = _scans("paper-50x50", n_scans)
    BeamModel(m, spec, headings=8, heading_samples=1, subcell=1, beams=None)   # compile / warm caches
    t0 = time.perf_counter()
    pre = BeamModel(m, spec, headings=8, heading_samples=1, subcell=1, beams=None)
    t_pre = time.perf_counter() - t0
    print(f"beam precompute, paper-50x50, {pre.lattice.n_points} points x 720 rays (K=8): "
          f"{1e3 * t_pre:.0f} ms (target <= 1000 ms)")
    for K, target in ((8, 20.0), (72, 200.0)):
        for parallel in (False, True):
            loc = MarkovLocalizer("beam", headings=K, heading_samples=1, subcell=1, beams=None,
                                  parallel=parallel)
            loc.reset(m, spec)
            ms = _median_ms(lambda s: loc.update(s), scans, reps)
            terms = loc.model.terms_per_update
            print(f"beam update, paper-50x50, K={K:2d}, 720 beams, {'parallel' if parallel else 'serial  '}: "
                  f"{ms:7.2f} ms  ({terms / 1e6:5.1f} M look-ups, {terms / ms / 1e6:5.2f} G/s; target <= {target:.0f} ms)")
    # tracking step: motion + perception, default configuration
    loc = MarkovLocalizer("beam")
    loc.reset(m, spec)
    loc.update(scans[0], (0.0, 0.0, 0.0))
    odo = np.array([0.9, 0.1, 0.2])
    ms_track = _median_ms(lambda s: loc.update(s, odo), scans, reps)
    ms_motion = _median_ms(lambda s: loc._predict(loc._bel, odo), scans[:3], reps)
    print(f"tracking step, paper-50x50, default (K={loc.K}, subcell {loc.lattice.n}, {loc.model.n_beams} beams): "
          f"{ms_track:.1f} ms (motion update {ms_motion:.1f} ms)")
    bench_motion_kernels(loc, odo, reps)


# ---------------------------------------------------------------------- motion baselines
def translate_numpy(bel: np.ndarray, valid: np.ndarray, shift_rc: np.ndarray, covs: np.ndarray) -> np.ndarray:
    """translate_layers as numpy would say it: per layer and kernel tap, one shifted slice sum."""
    base, kernels, half = translate_plan(shift_rc, covs)
    K, H, W = bel.shape
    out = np.zeros_like(bel)
    L = 2 * half + 1
    for k in range(K):
        for a, b in itertools.product(range(L), range(L)):
            dr, dc = base[k, 0] + a - half, base[k, 1] + b - half
            r0, r1, c0, c1 = max(0, dr), min(H, H + dr), max(0, dc), min(W, W + dc)
            if r1 > r0 and c1 > c0:
                out[k, r0:r1, c0:c1] += kernels[k, a, b] * bel[k, r0 - dr:r1 - dr, c0 - dc:c1 - dc]
    out[:, ~valid] = 0.0
    return out


def rotate_numpy(bel: np.ndarray, shift: float, var: float) -> np.ndarray:
    """rotate_headings as a weighted sum of ``np.roll`` of the whole belief."""
    out = np.zeros_like(bel)
    for s, w in zip(*rotation_taps(shift, var, bel.shape[0])):
        out += w * np.roll(bel, int(s), axis=0)
    return out


def bench_motion_kernels(loc: MarkovLocalizer, odo: np.ndarray, reps: int) -> None:
    """The two motion kernels on the tracking step's own belief and motion plan, against
    the numpy forms."""
    lat = loc.lattice
    dense = lat.scatter(loc._bel)
    K = dense.shape[0]
    move, turn = loc.motion.translation(odo, K, lat.spacing), loc.motion.rotation(odo, K)
    cases = [("translate", lambda: translate_layers(dense, lat.valid, *move),
              lambda: translate_numpy(dense, lat.valid, *move)),
             ("rotate   ", lambda: rotate_headings(dense, *turn), lambda: rotate_numpy(dense, *turn))]
    for name, fast, slow in cases:
        diff = float(np.max(np.abs(fast() - slow())))
        t_fast, t_slow = (1e3 * median_time(f, 3 * max(reps, 1)) for f in (fast, slow))
        print(f"motion kernel {name} (K={K}, {dense.shape[1]}x{dense.shape[2]} lattice): {t_fast:6.2f} ms vs numpy "
              f"{t_slow:6.2f} ms = {t_slow / t_fast:.1f}x | max |diff| {diff:.1e}")


def bench_oneshot_default(reps: int, n_scans: int) -> None:
    """The default beam filter's one-shot cost against the dense reference, on the same
    scans, alternating the two scan by scan for ``2 + reps`` rounds: a default timed in one
    40 ms block and the dense one in a later 1.6 s block moved the ratio from 1/45 to 1/72
    with the machine's load (benchmark review of stop 19)."""
    m = builtin_map("paper-10x10")
    spec = LidarSpec()
    scans = _scans("paper-10x10", min(n_scans, 3))
    default = MarkovLocalizer("beam")
    dense = MarkovLocalizer("beam", headings=72, heading_samples=5, subcell=6, beams=None)
    for loc in (default, dense):
        loc.reset(m, spec)
        loc.update(scans[0])                # warm-up: compilation, caches
    ratios, t_default, t_dense = [], [], []
    for _ in range(2 + reps):
        for scan in scans:
            dn = median_time(lambda: dense.update(scan), 1)
            df = median_time(lambda: default.update(scan), 10)     # cheap: more calls
            t_dense.append(dn)
            t_default.append(df)
            ratios.append(dn / df)
    ms_default, ms_dense = 1e3 * float(np.median(t_default)), 1e3 * float(np.median(t_dense))
    lo, mid, hi = np.percentile(ratios, [0, 50, 100])
    td, tr = default.model.terms_per_update, dense.model.terms_per_update
    print(f"one-shot paper-10x10: default beam {ms_default:.2f} ms ({td / 1e6:.1f} M look-ups) vs dense "
          f"reference {ms_dense:.0f} ms ({tr / 1e6:.0f} M), alternated on {len(scans)} scans: time 1/{mid:.0f} "
          f"(1/{lo:.0f}-1/{hi:.0f} over {len(ratios)} pairs), look-ups 1/{tr / td:.0f} (target <= 1/50)")


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer repetitions")
    args = ap.parse_args(argv)
    reps, n_scans = (1, 4) if args.quick else (3, 8)
    import numba

    print(f"numba {numba.__version__}, {numba.get_num_threads()} threads")
    bench_beam(reps, n_scans)
    bench_paper("paper-10x10", reps, n_scans)
    bench_paper("paper-50x50", reps, n_scans)
    bench_oneshot_default(reps, n_scans)


if __name__ == "__main__":
    main()
