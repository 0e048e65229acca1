"""Evaluation-harness overhead (issue 5): time spent outside the localizers' ``update``.

    python benchmarks/bench_evaluation.py [--n 500] [--repeats 3]

For each localizer, ``overhead = (wall time of run_localizer - sum of update times) /
sum of update times``, both measured in the same run; the table shows the median of
``--repeats`` runs (these machines are noisy). Target: <= 10 % for the real localizers
(``uniform`` does no work, so its ratio only shows the harness' fixed cost per step in
absolute terms).

The scoring between updates can also slow the updates themselves (it evicts their data
from the cache), which that ratio counts as the localizer's time. So the last column is
end to end: ``wall time of run_localizer / wall time of a bare loop of the same updates
- 1``, the loop run alternately with the harness (median of the repeats).
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from beliefloc_gym.evaluation import build_localizer, oneshot_episode, run_localizer

SPECS = {
    "paper-10x10": ["uniform", "markov[mode=paper]", "markov[mode=beam,headings=8]", "neural"],
    "paper-50x50": ["uniform", "markov[mode=beam,headings=8]", "neural[checkpoint=general]"],
}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=500, help="poses per map")
    ap.add_argument("--repeats", type=int, default=3, help="runs per localizer; the median is shown")
    args = ap.parse_args()
    if args.n < 1 or args.repeats < 1:
        ap.error("--n and --repeats must be >= 1")
    print(f"{'map':12s} {'localizer':34s} {'ms/update':>10s} {'harness us/step':>16s} {'overhead':>9s} "
          f"{'vs bare loop':>13s}")
    for map_name, specs in SPECS.items():
        ep = oneshot_episode(map_name, n=args.n, seed=7)
        for spec in specs:
            try:
                label, loc = build_localizer(spec)
            except (ImportError, ValueError) as exc:
                print(f"{map_name:12s} {spec:34s} unavailable: {exc}")
                continue
            run_localizer(loc, ep, progress=False)  # warm-up: compile, caches
            rows, ratios = [], []
            for rep in range(args.repeats):
                # which of the two goes first alternates, so neither gets the warmer cache
                if rep % 2:
                    run = run_localizer(loc, ep, label=label, progress=False)
                    bare = _bare_loop(loc, ep)
                else:
                    bare = _bare_loop(loc, ep)
                    run = run_localizer(loc, ep, label=label, progress=False)
                upd = run.update_seconds.sum()
                rows.append((run.summary()["overhead_fraction"], 1e3 * upd / len(ep),
                             1e6 * (run.wall_seconds - upd) / len(ep)))
                ratios.append(run.wall_seconds / bare - 1.0)
            overhead, ms, per_step_us = sorted(rows)[(len(rows) - 1) // 2]   # the run with the median overhead
            end_to_end = float(np.median(ratios))
            print(f"{map_name:12s} {label:34s} {ms:10.3f} {per_step_us:16.1f} {100 * overhead:8.1f}% "
                  f"{100 * end_to_end:12.1f}%")


def _bare_loop(loc, ep) -> float:
    """Wall time of the episode's updates alone, one-shot as run_localizer's default (after
    the same reset, which is not timed there either)."""
    loc.reset(ep.map, ep.spec)
    update, scans = loc.update, ep.scans
    t0 = time.perf_counter()
    for i in range(len(ep)):
        update(scans[i], None)
    return time.perf_counter() - t0


if __name__ == "__main__":
    main()
