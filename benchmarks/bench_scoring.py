"""The harness' scoring of one chunk: the compiled kernel against its numpy reference.

    python benchmarks/bench_scoring.py [--rounds 5]

``metrics._score_in_place`` (what ``run_localizer`` calls: check, normalize in place, cell
error, top-1/top-5, log-likelihood, entropy) against ``metrics._score_in_place_numpy``, the
numpy expressions it computes to the bit, on the same beliefs in the same process, rounds
alternating. Beliefs are zero on the occupied cells, as every localizer's are: ``uniform``
(one value on every free cell) and ``peaked`` (softmax of random scores x 8, every free
cell a different value). Prints us per belief (median of each round's median of 60 calls,
with the range over rounds) and the ratio.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from beliefloc_gym import builtin_map, metrics

CHUNKS = {"paper-50x50": 41, "paper-10x10": 512}      # run_localizer's chunk sizes on these maps


def _per_belief_us(fn, beliefs: np.ndarray, cells: np.ndarray, scratch: np.ndarray, calls: int = 60) -> float:
    buf = np.empty_like(beliefs)
    times = []
    for _ in range(calls):
        buf[:] = beliefs
        t0 = time.perf_counter()
        fn(buf, cells, 1e-12, top=(1, 5), with_entropy=True, scratch=scratch)
        times.append(time.perf_counter() - t0)
    return float(np.median(times)) / len(beliefs) * 1e6


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=5, help="alternating rounds per case")
    args = ap.parse_args()
    if args.rounds < 1:
        ap.error("--rounds must be >= 1")
    rng = np.random.default_rng(0)
    print(f"compiled logs (numpy's log is libm's here): {metrics.compiled_log_is_numpys()}")
    print(f"{'map':12s} {'belief':8s} {'numpy us':>16s} {'kernel us':>16s} {'ratio':>6s}")
    for name, n in CHUNKS.items():
        m = builtin_map(name)
        free = m.free_mask
        z = rng.normal(size=(n,) + m.shape) * 8.0
        cases = {"uniform": np.broadcast_to(free / free.sum(), (n,) + m.shape).copy(),
                 "peaked": np.exp(z - z.max()) * free}
        cells = np.argwhere(free)[rng.integers(0, free.sum(), n)]
        scratch = np.empty(n * free.size)
        for kind, beliefs in cases.items():
            ref, fast = [], []
            for _ in range(args.rounds):
                ref.append(_per_belief_us(metrics._score_in_place_numpy, beliefs, cells, scratch))
                fast.append(_per_belief_us(metrics._score_in_place, beliefs, cells, scratch))
            r, f = np.median(ref), np.median(fast)
            print(f"{name:12s} {kind:8s} {r:6.2f} [{min(ref):.2f}-{max(ref):.2f}] "
                  f"{f:6.2f} [{min(fast):.2f}-{max(fast):.2f}] {f / r:6.2f}")


if __name__ == "__main__":
    main()
