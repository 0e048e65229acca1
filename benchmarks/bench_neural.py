"""Neural-localizer and dataset-collection performance (issue 4).

    python benchmarks/bench_neural.py [--quick] [--threads N]

Prints, for each shipped checkpoint on its map:
* batch-1 latency of ``update`` (the full Localizer call: validation, forward, normalization;
  on the localizer's default ``threads=1``),
* batched throughput of ``update_batch`` (its chunks side by side on as many worker threads
  as torch's thread setting, ``--threads``),
* the ratio to ``markov`` mode ``beam`` ``update`` on the same map, measured in the same run
  (these machines are noisy: compare ratios, not absolute numbers across runs);
the generalizing network's ``update_batch`` under its ways of splitting the work against the
scheme used before them (:func:`bench_batch_schemes`) and its inference formulations against
the training path's, on the same scans (:func:`bench_polar_paths`); and the collection rate
on ``paper-50x50`` with all cores.
Each localizer is timed in a fresh process of its own, as a user runs one: numba's and
torch's OpenMP thread pools in one process spin-wait against each other on 2 cores, and the
usual cure, ``OMP_WAIT_POLICY=PASSIVE``, slows torch's batched passes (run this script with
it set: ``general`` went from 10,532 to 6,339 scans/s in back-to-back runs, with chunks in
sequence on torch's threads, the scheme of then);
``benchmarks/bench_neural_threads.py`` measures the one-process case.
Targets: <= 1 ms/scan at batch 1 and >= 10,000 scans/s batched, for every shipped
checkpoint on its map; collection >= 2,000 samples/s on paper-50x50 with both cores.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from contextlib import contextmanager

from _timing import best_time as _best, median_time as _median_time


def bench_localizer(name: str, kwargs: dict, map_name: str, n_single: int, n_batch: int, batch: int) -> dict:
    import localizers
    from beliefloc_gym import LidarSpec, builtin_map
    from beliefloc_gym.data import collect_samples

    m = builtin_map(map_name)
    spec = LidarSpec()
    ds = collect_samples(m, max(n_single, n_batch), seed=0)
    loc = localizers.make(name, **kwargs)
    loc.reset(m, spec)
    scans = ds.scans
    for s in scans[:20]:
        loc.update(s)  # warm-up (compilation, allocator)
    it = iter(range(10**9))
    t1 = _median_time(lambda: loc.update(scans[next(it) % len(scans)]), n_single)
    out = {"ms_batch1": 1e3 * t1}
    if hasattr(loc, "batch_size") and type(loc).update_batch is not localizers.Localizer.update_batch:
        loc.update_batch(scans[:batch])  # the localizer's own default chunking
        tb = _best(lambda: loc.update_batch(scans[:n_batch]), 3)
        out["scans_per_s_batched"] = n_batch / tb
    return out


def bench_collect(n: int, workers: int) -> float:
    from beliefloc_gym import LidarSpec, builtin_map
    from beliefloc_gym.data.collect import CollectConfig, collect

    m = builtin_map("paper-50x50")
    cfg = CollectConfig(n=n, lidar=LidarSpec().to_dict(), seed=0, chunk_size=2048,
                        map={"name": m.name, "grid": m.grid.tolist(), "cell_size": m.cell_size,
                             "origin": list(m.origin)})
    d = tempfile.mkdtemp(prefix="bench_collect_")
    try:
        collect(os.path.join(d, "warm"), CollectConfig(**{**cfg.__dict__, "n": 2048}), workers=1, progress=False)
        t = time.perf_counter()
        collect(os.path.join(d, "data"), cfg, workers=workers, progress=False)
        return n / (time.perf_counter() - t)
    finally:
        shutil.rmtree(d, ignore_errors=True)


@contextmanager
def _instead_of_class_default(obj, name: str, value):
    """``obj.name = value`` for the block, then back to the class attribute."""
    setattr(obj, name, value)
    try:
        yield
    finally:
        delattr(obj, name)


def bench_polar_paths(n_scans: int, chunk: int = 64) -> list[tuple[str, float, float]]:
    """The generalizing network's inference formulations on paper-50x50, same scans, same run:
    (name, ms at batch 1, scans/s in chunks of ``chunk``). The reference is the training path,
    ``softmax(logsumexp over headings)``; the others are what ``PolarNet.probabilities`` does
    (``direct`` below ``SPECTRAL_FROM`` scans, ``spectral`` from there), ``direct`` without
    the clamp that keeps exp out of subnormal numbers, and the numpy path that
    ``NeuralLocalizer.update`` takes for one scan."""
    import numpy as np
    import torch

    import localizers
    from beliefloc_gym import LidarSpec, builtin_map
    from beliefloc_gym.data import collect_samples
    from localizers.neural.features import scan_sector_features
    from localizers.neural.localizer import torch_threads

    m = builtin_map("paper-50x50")
    loc = localizers.make("neural", checkpoint="general", device="cpu")
    loc.reset(m, LidarSpec())
    net, spec = loc.model, loc._map_spec
    x = torch.as_tensor(scan_sector_features(collect_samples(m, n_scans, seed=0).scans, 10.0, net.sectors))

    def unclamped(xs):
        z = net.heading_scores(xs, spec["emb"])
        z -= z.amax(dim=(1, 2), keepdim=True)
        p = z.exp_().sum(dim=1)
        return p / p.sum(dim=1, keepdim=True)

    def forced(path_from):
        def run(xs):
            with _instead_of_class_default(net, "SPECTRAL_FROM", path_from):
                return net.probabilities(xs, spec)
        return run

    def numpy_one_at_a_time(xs):           # what NeuralLocalizer.update does for one scan
        masses = [loc._one_scan.cell_mass(row, spec) for row in xs.numpy()]
        return [m / m.sum() for m in masses]

    paths = [("reference: softmax(logsumexp)", lambda xs: torch.softmax(net(xs, spec["emb"]), dim=1)),
             ("direct, exp not clamped", unclamped), ("direct", forced(10**9)), ("spectral", forced(1)),
             ("direct in numpy, one scan at a time (`PolarOneScan`)", numpy_one_at_a_time)]
    rows = []
    with torch.inference_mode():
        # every formulation must give the reference's probabilities before it is timed
        ref = paths[0][1](x[:chunk]).numpy()
        for name, fn in paths[1:]:
            got = fn(x[:chunk])
            got = np.stack(got) if isinstance(got, list) else got.numpy()
            if not np.allclose(got, ref, rtol=1e-3, atol=1e-5):
                raise AssertionError(f"{name} differs from the reference: max |diff| {np.abs(got - ref).max():.2e}")
        for name, fn in paths:
            fn(x[:chunk])                      # warm-up
            it = iter(range(10**9))
            with torch_threads(1):             # as NeuralLocalizer.update runs
                t1 = _median_time(lambda: fn(x[next(it) % len(x)][None]), 200)
            tb = _best(lambda: [fn(x[i:i + chunk]) for i in range(0, len(x), chunk)], 5)
            rows.append((name, 1e3 * t1, len(x) / tb))
    return rows


def bench_batch_schemes(n_scans: int) -> list[tuple[str, float]]:
    """``general``'s ``update_batch`` on paper-50x50 under its ways of splitting the work, same
    scans, same process: (name, scans/s). The baseline is the scheme of 0c1316d, rebuilt from
    today's per-chunk code: chunks of 64 scans one after the other, each split over torch's
    threads, the map-side product in one pass per chunk."""
    import numpy as np
    import torch

    import localizers
    from beliefloc_gym import LidarSpec, builtin_map
    from beliefloc_gym.data import collect_samples
    from localizers.base import check_scans

    m = builtin_map("paper-50x50")
    scans = collect_samples(m, n_scans, seed=0).scans
    default = localizers.make("neural", checkpoint="general", device="cpu")
    one_core = localizers.make("neural", checkpoint="general", device="cpu", batch_threads=1)
    for loc in (default, one_core):
        loc.reset(m, LidarSpec())

    def one_map_pass(run):                 # the map-side product in one pass per chunk
        def wrapped():
            with _instead_of_class_default(default.model, "MAP_PASS_BYTES", 1 << 40):
                return run()
        return wrapped

    def chunks_of_64_in_sequence():
        arr = check_scans(scans, default.spec)
        out = np.empty((len(arr),) + m.shape)
        with torch.inference_mode():
            for i in range(0, len(arr), 64):
                default._forward(arr[i:i + 64], out[i:i + 64])
        return out

    cases = [(f"chunks of 64 in sequence on torch's {torch.get_num_threads()} threads, one map pass a "
              "chunk (baseline)", one_map_pass(chunks_of_64_in_sequence)),
             ("chunks of 256 in sequence on 1 thread (`batch_threads=1`)", lambda: one_core.update_batch(scans)),
             ("chunks of 256 side by side, one map pass a chunk", one_map_pass(lambda: default.update_batch(scans))),
             ("chunks of 256 side by side, ~2 MB map passes (default)", lambda: default.update_batch(scans))]
    rows = []
    ref = cases[0][1]()
    for name, fn in cases:
        got = fn()                                         # warm-up, and the same beliefs as the baseline
        if not np.allclose(got, ref, rtol=1e-4, atol=1e-7):
            raise AssertionError(f"{name}: beliefs differ from the baseline's by up to {np.abs(got - ref).max():.2e}")
        rows.append((name, n_scans / _best(fn, 3)))
    return rows


def _run_own_process(job: list) -> object:
    out = subprocess.run([sys.executable, __file__, "--one", json.dumps(job)], capture_output=True, text=True)
    if out.returncode != 0:
        last = (out.stderr.strip().splitlines() or ["(no output)"])[-1]
        raise RuntimeError(f"{job[:2]}: {last}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def _in_own_process(name: str, kwargs: dict, map_name: str, n_single: int, n_batch: int, batch: int,
                    threads: int | None) -> dict:
    return _run_own_process(["localizer", threads, name, kwargs, map_name, n_single, n_batch, batch])


def _one(job: str) -> int:
    kind, threads, *args = json.loads(job)
    if threads:
        import numba
        import torch

        torch.set_num_threads(threads)
        numba.set_num_threads(min(threads, numba.config.NUMBA_NUM_THREADS))
    result = bench_localizer(*args) if kind == "localizer" else bench_batch_schemes(*args)
    print(json.dumps(result))
    return 0


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--quick", action="store_true")
    p.add_argument("--threads", type=int, default=None, help="torch and numba threads (default: theirs)")
    p.add_argument("--one", default=None, help=argparse.SUPPRESS)   # internal: time one localizer
    a = p.parse_args()
    if a.one:
        return _one(a.one)
    import torch

    if a.threads:
        torch.set_num_threads(a.threads)
    n_single, n_batch = (300, 4096) if a.quick else (2000, 20000)
    print(f"torch {torch.__version__}, {torch.get_num_threads()} thread(s), CPU cores: {os.cpu_count()}; "
          "neural update (batch 1) on its default threads=1, update_batch on torch's setting; "
          "each localizer in its own process")
    cases = [("paper-10x10", "neural", {"checkpoint": "paper-10x10", "device": "cpu"}),
             ("paper-50x50", "neural", {"checkpoint": "paper-50x50", "device": "cpu"}),
             ("paper-50x50", "neural", {"checkpoint": "general", "device": "cpu"})]
    from localizers.neural.checkpoint import shipped_names

    have = set(shipped_names())
    rows = []
    for map_name, name, kw in cases:
        if kw["checkpoint"] not in have:
            print(f"(skipping {kw['checkpoint']}: not shipped)")
            continue
        r = _in_own_process(name, kw, map_name, n_single, n_batch, 1024, a.threads)
        try:
            mk = _in_own_process("markov", {"mode": "beam"}, map_name, max(50, n_single // 10), 0, 1, a.threads)
        except RuntimeError as exc:  # markov not available
            print(f"(markov beam unavailable: {exc})")
            mk = None
        rows.append((map_name, kw["checkpoint"], r, mk))
    print()
    print("| map | checkpoint | ms/scan batch 1 | scans/s batched | markov beam ms/update | speed-up batch 1 | speed-up batched |")
    print("|---|---|---|---|---|---|---|")
    for map_name, ck, r, mk in rows:
        mk_ms = mk["ms_batch1"] if mk else float("nan")
        sb = r.get("scans_per_s_batched", float("nan"))
        print(f"| {map_name} | {ck} | {r['ms_batch1']:.3f} | {sb:,.0f} | {mk_ms:.3f} | "
              f"{mk_ms / r['ms_batch1']:.1f}x | {mk_ms * sb / 1e3:.1f}x |")
    print()
    print("general network on paper-50x50, update_batch's ways of splitting the work (same scans, same run):")
    print()
    print("| scheme | scans/s | speed-up |")
    print("|---|---|---|")
    schemes = _run_own_process(["schemes", a.threads, 2048 if a.quick else 8192])
    for name, sb in schemes:
        print(f"| {name} | {sb:,.0f} | {sb / schemes[0][1]:.2f}x |")
    print()
    print("general network on paper-50x50, inference formulations (same scans, same run; forward pass only):")
    print()
    print("| formulation | ms batch 1 (1 thread) | scans/s in chunks of 64 | speed-up batch 1 / batched |")
    print("|---|---|---|---|")
    paths = bench_polar_paths(1024 if a.quick else 4096)
    ref1, refb = paths[0][1], paths[0][2]
    for name, t1, sb in paths:
        print(f"| {name} | {t1:.3f} | {sb:,.0f} | {ref1 / t1:.2f}x / {sb / refb:.2f}x |")
    rate = bench_collect(20000 if a.quick else 60000, os.cpu_count() or 1)
    rate1 = bench_collect(10000 if a.quick else 30000, 1)
    print()
    print(f"collection on paper-50x50: {rate:,.0f} samples/s with {os.cpu_count()} workers "
          f"({rate1:,.0f} with 1; target >= 2,000 with both cores)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
