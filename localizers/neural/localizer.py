"""``NeuralLocalizer``: a trained network (paper or generalizing) behind the Localizer API.

    loc = localizers.make("neural")                          # shipped "paper-10x10"
    loc = localizers.make("neural", checkpoint="general")    # any map with 2 m cells (or a multiple)
    loc = localizers.make("neural", checkpoint="run/best.pt", device="cuda")
    loc.reset(occupancy_map, lidar_spec); loc.update(scan); loc.update_batch(scans)

The network is *one-shot*: each belief comes from its scan alone; odometry is accepted
(for the API) and ignored. Runs on CPU by default and on CUDA when it is available.

**Threads.** A batch-1 forward pass is a few small matrix products: splitting them over
torch's intra-op threads gains nothing and, on a busy machine (another process, or numba's
threads of the Markov filter in the same evaluation), the threads wait for each other and
``update`` gets up to a hundred times slower (measured: 36 ms instead of 0.2 ms). So ``update``
runs its forward pass on ``threads=1`` torch thread by default; the setting is changed only
around the localizer's own forward passes and restored after them (cost: 1.3-1.5 µs a
call, ``benchmarks/bench_neural_threads.py``);
``None`` leaves torch's setting alone. On CPU one scan goes through
:func:`~localizers.neural.models.one_scan_path` (the same network in numpy, its matrix
products on those torch threads), since torch's cost per operation is most of a one-scan pass.

``update_batch`` splits the scans into chunks of ``batch_size`` and, on CPU, runs whole chunks
side by side on ``batch_threads`` worker threads (default: torch's setting), each chunk on one
torch thread from its features to its float64 beliefs, instead of splitting each of a chunk's
dozen small tensor operations over the threads: a chunk per core keeps its working set in
that core's cache and needs no fork and join per operation (``benchmarks/bench_neural.py``
measures both schemes in the same run). A batch of one chunk, and any batch on CUDA,
runs in the calling thread on ``batch_threads`` torch threads, as ``reset`` does. The worker
threads are shared by all localizers and set to one torch thread each for the length of a
chunk. That setting is not strictly per thread (with torch 2.13 another thread's
``torch.get_num_threads()`` reads 1 while a worker holds it), but the caller waits for its
batch and finds its own setting unchanged afterwards (tested); other threads running torch
during an ``update_batch`` may see one thread.
"""

from __future__ import annotations

import os
import threading
import warnings
from concurrent.futures import ThreadPoolExecutor
from contextlib import contextmanager
from typing import Any, Iterator

import numba as nb
import numpy as np
import torch

from beliefloc_gym.checks import check_int
from beliefloc_gym.lidar import LidarSpec
from beliefloc_gym.maps import OccupancyMap

from ..base import Localizer
from .checkpoint import load_checkpoint, load_model
from .features import (dequantize_map_features, normalize_scans, polar_map_features, quantize_map_features,
                       scan_sector_features)
from .models import exp_from_max_, one_scan_path

__all__ = ["NeuralLocalizer", "torch_threads"]

#: Memory the generalizing network's map features may take (float32: sectors x the
#: architecture's ``map_features`` values per refined cell).
MAX_MAP_FEATURE_BYTES = 4 * 2**30


def _check_threads(value: Any, name: str) -> int | None:
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise TypeError(f"{name} must be a positive int or None (leave torch's setting alone), "
                        f"got {type(value).__name__} {value!r}")
    if value < 1:
        raise ValueError(f"{name} must be >= 1 or None (leave torch's setting alone), got {value}")
    return int(value)


@contextmanager
def torch_threads(n: int | None) -> Iterator[None]:
    """Run the block with ``n`` torch intra-op threads and restore the previous setting
    afterwards (also on errors); ``None`` leaves the setting alone."""
    n = _check_threads(n, "threads")
    old = torch.get_num_threads()
    if n is None or n == old:
        yield
        return
    torch.set_num_threads(n)
    try:
        yield
    finally:
        torch.set_num_threads(old)


@nb.njit(nogil=True, cache=True)
def _scatter_beliefs(mass: np.ndarray, free_idx: np.ndarray, occupied_idx: np.ndarray, out: np.ndarray) -> None:
    """``(n, free cells)`` masses -> ``out (n, cells)`` float64 beliefs: each row normalized
    (summed in float64) onto the free cells, zero on the occupied ones. One pass over ``out``:
    the torch form (convert, normalize, zero, ``index_copy_``) took 2-3x as long
    (``benchmarks/bench_neural_parts.py``)."""
    for i in range(mass.shape[0]):
        total = 0.0
        for j in range(mass.shape[1]):
            total += mass[i, j]
        inv = 1.0 / total
        for j in range(occupied_idx.size):
            out[i, occupied_idx[j]] = 0.0
        for j in range(mass.shape[1]):
            out[i, free_idx[j]] = mass[i, j] * inv


_POOLS: dict[int, ThreadPoolExecutor] = {}
_POOLS_LOCK = threading.Lock()


def _chunk_pool(workers: int) -> ThreadPoolExecutor:
    """The shared pool of (up to) ``workers`` threads that run ``update_batch`` chunks, each
    thread on one torch thread; the threads start as work first needs them."""
    with _POOLS_LOCK:
        pool = _POOLS.get(workers)
        if pool is None:
            pool = _POOLS[workers] = ThreadPoolExecutor(workers, thread_name_prefix="beliefloc-neural")
        return pool


def _forget_pools_after_fork() -> None:
    # A forked child inherits the executors but not their threads: work sent to them would
    # never run. The child makes its own when it needs them.
    global _POOLS_LOCK
    _POOLS.clear()
    _POOLS_LOCK = threading.Lock()


if hasattr(os, "register_at_fork"):
    os.register_at_fork(after_in_child=_forget_pools_after_fork)


class NeuralLocalizer(Localizer):
    """A neural localizer loaded from a checkpoint (a shipped name or a ``.pt`` path).

    Parameters
    ----------
    checkpoint: ``"paper-10x10"`` (default), ``"general"``, another shipped name or a path.
    device: ``"cpu"`` or ``"cuda"`` (``"cuda:1"``, a ``torch.device``; default: CUDA when
        available, else CPU); other devices are a ValueError.
    batch_size: scans per chunk in :meth:`update_batch` (default 256). A chunk runs on one
        core. For every shipped network 256 was as fast as the best of 128-1024 within the
        machine's noise, and 1.5-2x faster than 1024 for the paper networks (scratch runs of
        ``update_batch`` on 4,096 scans); the generalizing network passes over the map a few
        scans at a time within a chunk, see ``PolarNet.MAP_PASS_BYTES``.
    threads: torch intra-op threads for the forward pass of :meth:`update` (one scan);
        default 1, ``None`` = torch's setting (see the module docstring).
    batch_threads: worker threads for :meth:`update_batch` (chunks side by side, one torch
        thread each) and torch threads for :meth:`reset` and a one-chunk batch; default
        ``None`` = torch's setting.
    """

    name = "neural"

    def __init__(self, checkpoint: str | os.PathLike = "paper-10x10", device: str | None = None,
                 batch_size: int | None = None, threads: int | None = 1,
                 batch_threads: int | None = None) -> None:
        super().__init__()
        self.threads = _check_threads(threads, "threads")
        self.batch_threads = _check_threads(batch_threads, "batch_threads")
        obj = load_checkpoint(checkpoint)
        self.checkpoint_path = obj["path"]
        self.model, self.config = load_model(obj)
        self.arch = self.config["architecture"]["kind"]
        try:
            self.device = torch.device(device if device is not None else ("cuda" if torch.cuda.is_available() else "cpu"))
        except (RuntimeError, TypeError) as exc:
            raise ValueError(f"device must be a torch device such as 'cpu' or 'cuda', got {device!r} ({exc})") from None
        if self.device.type not in ("cpu", "cuda"):
            # mps has no float64 (the map spectrum), meta holds no data: refused before use
            raise ValueError(f"device must be 'cpu' or 'cuda' (the devices this localizer runs on), got {device!r}")
        if self.device.type == "cuda" and not torch.cuda.is_available():
            raise ValueError(f"device {device!r}: this torch build or machine has no CUDA; use device='cpu'")
        if self.device.type == "cuda" and (self.device.index or 0) >= torch.cuda.device_count():
            raise ValueError(f"device {device!r}: this machine has {torch.cuda.device_count()} CUDA device(s), "
                             f"numbered from 0")
        self.batch_size = 256 if batch_size is None else check_int("batch_size", batch_size, 1)
        self.model.to(self.device)
        self.trained_spec = LidarSpec.from_dict(self.config["lidar"])
        self.cell_size = float(self.config["cell_size"])
        self.map_input: torch.Tensor | None = None   # what the network is fed for the map
        self._one_scan = one_scan_path(self.model) if self.device.type == "cpu" else None   # update()'s path
        self._refine = 1

    def __repr__(self) -> str:
        return (f"NeuralLocalizer(arch={self.arch!r}, checkpoint={self.checkpoint_path!r}, "
                f"device={str(self.device)!r}, threads={self.threads!r}, batch_threads={self.batch_threads!r})")

    # ------------------------------------------------------------------ reset
    def _check_spec(self, spec: LidarSpec) -> None:
        t = self.trained_spec
        diff = [k for k in ("bins", "max_range", "min_range") if getattr(spec, k) != getattr(t, k)]
        if diff:
            raise ValueError(f"this network was trained for LidarSpec(bins={t.bins}, max_range={t.max_range}, "
                             f"min_range={t.min_range}); the given spec differs in {', '.join(diff)}: {spec}")

    def _reset(self, occupancy_map: OccupancyMap, spec: LidarSpec) -> np.ndarray:
        self._check_spec(spec)
        with torch_threads(self.batch_threads):
            return self._prepare_map(occupancy_map, spec)

    def _prepare_map(self, occupancy_map: OccupancyMap, spec: LidarSpec) -> np.ndarray:
        m = occupancy_map
        if self.arch == "paper":
            a = self.config["architecture"]
            shape = (int(a["height"]), int(a["width"]))
            if m.shape != shape:
                raise ValueError(f"checkpoint {self.checkpoint_path} is a paper network for a {shape[0]}x{shape[1]} "
                                 f"map ({self.config.get('map', {}).get('name', '?')}); map {m.name!r} is "
                                 f"{m.shape[0]}x{m.shape[1]}. Train one for this map (beliefloc train) or use the "
                                 "generalizing network: checkpoint='general' (on the command line "
                                 "-l \"neural[checkpoint=general]\")")
            if m.cell_size != self.cell_size:
                raise ValueError(f"checkpoint {self.checkpoint_path} was trained with {self.cell_size} m cells; "
                                 f"map {m.name!r} has {m.cell_size} m cells")
            trained = self.config.get("map", {}).get("grid")
            if trained is not None and not np.array_equal(np.asarray(trained, dtype=np.uint8), m.grid):
                warnings.warn(f"map {m.name!r} differs from the map this paper network was trained on "
                              f"({self.config['map'].get('name')}); its beliefs will not be meaningful",
                              stacklevel=4)     # _prepare_map < _reset < Localizer.reset < the caller
            # The true map, row 0 = lowest y (DESIGN §3): exactly the grid, no shuffling.
            self.map_input = torch.from_numpy(np.array(m.grid, dtype=np.float32)).to(self.device)
            with torch.inference_mode():
                self._map_feat = self.model.map_features(self.map_input)
            self._map_feat_np = self._map_feat.cpu().numpy()
        else:
            ratio = m.cell_size / self.cell_size
            k = int(round(ratio))
            if k < 1 or abs(ratio - k) > 1e-9:
                raise ValueError(f"the generalizing network works at {self.cell_size} m cells (or integer "
                                 f"multiples, which it refines); map {m.name!r} has {m.cell_size} m cells")
            self._refine = k
            feats = self.config["features"]
            need = m.grid.size * k * k * feats["sectors"] * self.config["architecture"]["map_features"] * 4
            if need > MAX_MAP_FEATURE_BYTES:     # 3x3 cells of 2000 m asked for 24 GiB
                raise ValueError(f"map {m.name!r} refined to the network's {self.cell_size} m cells is "
                                 f"{m.shape[0] * k}x{m.shape[1] * k} cells, whose map features would take "
                                 f"{need / 2**30:.1f} GiB (at most {MAX_MAP_FEATURE_BYTES / 2**30:.0f}); "
                                 f"use a smaller map or one with cells nearer {self.cell_size} m")
            grid = np.kron(m.grid, np.ones((k, k), dtype=np.uint8)) if k > 1 else m.grid
            polar = polar_map_features(grid, self.cell_size, spec.max_range, feats["sectors"], feats["sub"],
                                       m.origin, min_range=spec.min_range)
            free = grid.ravel() == 0
            self._fine_shape = grid.shape
            self.map_input = torch.from_numpy(np.array(grid, dtype=np.float32)).to(self.device)
            # quantized as in training (features.quantize_map_features)
            pf = dequantize_map_features(torch.from_numpy(quantize_map_features(
                polar.reshape(-1, *polar.shape[2:])[free]))).to(self.device)
            with torch.inference_mode():
                self._map_spec = self.model.map_spectrum(self.model.encode_map(pf))
        # the cells the network scores (the refined grid for a polar network on coarser cells)
        free = self.map_input.cpu().numpy().ravel() == 0
        self._free_idx, self._occupied_idx = np.flatnonzero(free), np.flatnonzero(~free)
        return m.free_mask.astype(np.float64)

    # ------------------------------------------------------------------ inference
    def belief_batch(self, scans: np.ndarray) -> np.ndarray:
        """``(N, bins)`` validated scans -> ``(N, H, W)`` float64 beliefs (0 on occupied cells,
        each summing to 1), computed in chunks of ``batch_size`` scans: in the calling thread
        for one chunk or on CUDA, else side by side on the worker threads."""
        assert self.map is not None and self.spec is not None
        out = np.empty((scans.shape[0],) + self.map.shape)
        step = self.batch_size
        starts = range(0, scans.shape[0], step)

        def chunk(i: int) -> None:
            with torch.inference_mode():     # a per-thread mode: a worker enters its own
                self._forward(scans[i:i + step], out[i:i + step])

        def worker_chunk(i: int) -> None:
            # One torch thread per worker, set and restored per chunk: torch.set_num_threads
            # also changes the default that threads started later inherit.
            with torch_threads(1):
                chunk(i)

        workers = self.batch_threads or torch.get_num_threads()
        if len(starts) <= 1 or workers <= 1 or self.device.type != "cpu":
            for i in starts:
                chunk(i)
        else:
            for done in [_chunk_pool(workers).submit(worker_chunk, i) for i in starts]:
                done.result()                 # re-raises a worker's error here
        return out

    def _forward(self, scans: np.ndarray, out: np.ndarray) -> None:
        """Beliefs of ``(n, bins)`` scans into ``out`` ``(n, H, W)`` (every element written),
        in float64 and normalized per chunk, while it is in cache."""
        h, w = self.map.shape
        n = scans.shape[0]
        if self.arch == "paper":
            x = normalize_scans(scans, self.config["scan_norm"])
            if n == 1 and self._one_scan is not None:        # one scan on CPU: numpy
                logits = self._one_scan.logits(x[0], self._map_feat_np)[None]
            else:
                logits = self.model(torch.as_tensor(x, device=self.device), self._map_feat).cpu().numpy()
            mass = exp_from_max_(logits[:, self._free_idx], axis=1)    # the softmax's numerator
        else:
            x = scan_sector_features(scans, self.spec.max_range, self.config["features"]["sectors"])
            if n == 1 and self._one_scan is not None:        # one scan on CPU: numpy
                mass = self._one_scan.cell_mass(x[0], self._map_spec)[None]
            else:
                mass = self.model.cell_mass(torch.as_tensor(x, device=self.device), self._map_spec).cpu().numpy()
        if self._refine == 1:
            _scatter_beliefs(mass, self._free_idx, self._occupied_idx, out.reshape(n, -1))   # a view of out
            return
        fh, fw = self._fine_shape
        k = self._refine
        full = np.empty((n, fh * fw))
        _scatter_beliefs(mass, self._free_idx, self._occupied_idx, full)
        out[:] = full.reshape(n, h, k, w, k).sum(axis=(2, 4))

    def _update(self, scan: np.ndarray, odometry: np.ndarray | None) -> np.ndarray:
        with torch_threads(self.threads):
            return self.belief_batch(scan[None])[0]

    def update_batch(self, scans: np.ndarray) -> np.ndarray:
        """One-shot beliefs for ``(N, bins)`` scans -> ``(N, H, W)`` float64 (batched)."""
        arr = self._checked_batch(scans)
        with torch_threads(self.batch_threads):
            b = self.belief_batch(arr)
        if not np.isfinite(b).all():      # update() has the base class check its output; a batch not
            raise ValueError(f"the network of {self.checkpoint_path} returned beliefs with NaN or inf "
                             f"(diverged or damaged weights?)")
        self.belief = b[-1] if len(b) else self.belief
        return b
