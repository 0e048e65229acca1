"""Why ``NeuralLocalizer(threads=1)`` is the default: batch-1 ``update`` next to busy threads.

    python benchmarks/bench_neural_threads.py [--poses 300] [--map paper-10x10]

Runs what an evaluation does — ``markov`` mode ``beam`` (numba threads) and the neural
localizer in one process, through the evaluation harness, with the OpenMP settings as the
user has them (``bench_neural.py`` instead times each localizer in a process of its own) — and
prints the neural ms/update with ``threads=1`` (the default) and ``threads=None`` (torch's
setting), each right after a Markov run. With torch's default of one thread a core, on a
2-core machine that also ran another job, ``threads=None`` once measured 20-180x slower than
``threads=1`` (before the numpy one-scan path; at 120595d the two run alike); with
``OMP_NUM_THREADS=1`` they are the same. Last, the cost of setting and restoring the thread
count (``torch_threads``) with no work in between: what resizing OpenMP's pool costs at the
next parallel region is not in it.
"""

from __future__ import annotations

import argparse
import os


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--poses", type=int, default=300)
    p.add_argument("--map", default="paper-10x10")
    p.add_argument("--checkpoints", default="paper-10x10,general")
    p.add_argument("--repeats", type=int, default=2)
    a = p.parse_args()
    import torch

    from beliefloc_gym.evaluation import build_localizer, oneshot_episode, run_localizer

    print(f"torch {torch.__version__}, {torch.get_num_threads()} thread(s); OMP_NUM_THREADS="
          f"{os.environ.get('OMP_NUM_THREADS')}, OMP_WAIT_POLICY={os.environ.get('OMP_WAIT_POLICY')}; "
          f"{a.map}, {a.poses} one-shot poses")
    ep = oneshot_episode(a.map, n=a.poses, seed=2024)
    _, markov = build_localizer("markov[mode=beam]")
    print(f"markov beam: {run_localizer(markov, ep, progress=False).summary()['ms_per_update']:.3f} ms/update")
    print()
    print("| checkpoint | threads | neural ms/update (after a markov run, each repeat) | torch threads after |")
    print("|---|---|---|---|")
    for ck in a.checkpoints.split(","):
        for threads in (1, None):
            label, loc = build_localizer(f"neural[checkpoint={ck},threads={'null' if threads is None else threads}]")
            ms = []
            for _ in range(a.repeats):
                run_localizer(markov, ep, progress=False)
                ms.append(run_localizer(loc, ep, label=label, progress=False).summary()["ms_per_update"])
            print(f"| {ck} | {threads} | {', '.join(f'{x:.3f}' for x in ms)} | {torch.get_num_threads()} |")
    from _timing import median_time
    from localizers.neural.localizer import torch_threads

    def switch() -> None:
        with torch_threads(1 if torch.get_num_threads() != 1 else 2):
            pass
    print()
    print(f"cost of setting and restoring the thread count (torch_threads, no work in between): "
          f"{1e6 * median_time(switch, 5000):.2f} us")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
