"""Dataset collection: random poses in a map (or a family of generated maps) and their scans.

Poses are drawn exactly as ``GridLidarLoc-v0`` kidnaps its robot: a uniformly drawn
feasible free cell, a uniform collision-free point in it for a robot of ``robot_radius``
(default 0.2 cell, the env's default; 2 m on ``paper-10x10`` keeps the paper's 2 m from
obstacle faces), heading uniform in (-π, π]. That is uniform per cell, so a uniform prior
over the free cells is the exact prior. The paper's data (DESIGN §6) were uniform over the
clear *area*, which weights a cell by its clear area (on paper-10x10 with a 2 m radius the
two differ by a total variation of 0.074, from the cells' clear areas on lattices of up to
400 x 400 points per cell, computed by the review of stop 19):
``pose_density="area"`` draws them so. Scans come from the exact grid ray-marcher, batched
per chunk.

Work is cut into *chunks* (one shard file each, written atomically). Chunk ``k`` draws
from its own random stream ``SeedSequence(seed, spawn_key=(k,))``, so the result depends
only on the seed and chunk size — not on the number of worker processes nor on how often
the collection was interrupted and resumed.

Output: ``*.npz`` gives one file (chunks are collected under ``<out>.parts/`` and merged
at the end); any other path is a folder of shards with a ``manifest.json``.
"""

from __future__ import annotations

import json
import multiprocessing as mp
import os
import re
import signal
import time
import zipfile
from dataclasses import MISSING, asdict, dataclass, field, fields
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

import numpy as np

from ..checks import check_int, check_real, check_rng
from ..lidar import GridRaycaster, LidarSensor, LidarSpec
from ..lidar.grid_cast import bin_ranges
from ..maps import OccupancyMap, generate_map
from ..progress import progress_bar
from ..world import World, check_pose_density, default_robot_radius
from .format import (MANIFEST, FORMAT, atomic_write_text, load_dataset, read_shard,
                     save_shard, write_manifest, Dataset)

__all__ = ["MapFamily", "simulate_scans", "sample_poses", "collect_samples", "collect",
           "CollectConfig", "default_robot_radius"]

CONFIG_FILE = "collect.json"


# ---------------------------------------------------------------------------- map families
@dataclass(frozen=True)
class MapFamily:
    """A distribution over generated maps at one cell size.

    ``kinds``: generators to mix (``rooms``, ``clutter``, ``maze``), drawn uniformly;
    ``size``: inclusive range of the map side in cells (each map is h x w with h, w drawn
    independently); generator parameters (room size, door width, clutter density and box
    size, maze corridor width and loops) are drawn per map as well.
    """

    kinds: tuple[str, ...] = ("rooms", "clutter", "maze")
    size: tuple[int, int] = (16, 40)
    cell_size: float = 2.0

    def __post_init__(self) -> None:
        kinds = tuple(self.kinds)
        bad = [k for k in kinds if k not in ("rooms", "clutter", "maze")]
        if not kinds or bad:
            raise ValueError(f"map family kinds must be among rooms, clutter, maze; got {list(kinds)}")
        size = self.size
        if isinstance(size, (str, bytes)) or not hasattr(size, "__len__") or len(size) != 2:
            raise ValueError(f"map family size must be (lo, hi) with 12 <= lo <= hi, got {size!r}")
        lo, hi = (check_int(f"map family size[{i}]", v) for i, v in enumerate(size))  # 12.7 was 12
        if lo < 12 or hi < lo:
            raise ValueError(f"map family size must be (lo, hi) with 12 <= lo <= hi, got {self.size}")
        # "2" was 2.0, True 1.0
        cs = check_real("map family cell_size", self.cell_size, 0.0, low_open=True, unit="metres")
        object.__setattr__(self, "kinds", kinds)
        object.__setattr__(self, "size", (lo, hi))
        object.__setattr__(self, "cell_size", cs)

    def sample(self, rng: np.random.Generator, shape: tuple[int, int] | None = None) -> OccupancyMap:
        """One map; ``shape`` fixes its (h, w) (a maze is cropped/padded to it)."""
        lo, hi = self.size
        h, w = shape if shape is not None else (int(rng.integers(lo, hi + 1)), int(rng.integers(lo, hi + 1)))
        kind = self.kinds[int(rng.integers(len(self.kinds)))]
        cs = self.cell_size
        if kind == "rooms":
            min_room = int(rng.integers(3, 1 + max(3, min(8, (min(h, w) - 3) // 2))))
            m = generate_map("rooms", seed=rng, shape=(h, w), min_room=min_room,
                             door=int(rng.integers(1, 4)), cell_size=cs)
        elif kind == "clutter":
            m = generate_map("clutter", seed=rng, shape=(h, w), density=float(rng.uniform(0.03, 0.3)),
                             max_box=int(rng.integers(1, 9)), cell_size=cs)
        else:
            corridor = int(rng.integers(1, 4))
            ch, cw = max(1, (h // corridor - 1) // 2), max(1, (w // corridor - 1) // 2)
            m = generate_map("maze", seed=rng, cells=(ch, cw), corridor=corridor,
                             loops=float(rng.uniform(0.0, 0.6)), cell_size=cs)
            g = np.ones((h, w), dtype=np.uint8)
            mh, mw = min(h, m.shape[0]), min(w, m.shape[1])
            g[:mh, :mw] = m.grid[:mh, :mw]
            g[0, :] = g[-1, :] = g[:, 0] = g[:, -1] = 1
            m = OccupancyMap(g, cell_size=cs, name="maze")
        return OccupancyMap(m.grid, cell_size=cs, origin=(0.0, 0.0), name=f"{kind}")

    def to_dict(self) -> dict[str, Any]:
        return {"kinds": list(self.kinds), "size": list(self.size), "cell_size": self.cell_size}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "MapFamily":
        missing = [k for k in ("kinds", "size", "cell_size") if not isinstance(d, Mapping) or k not in d]
        if missing:      # was a bare KeyError (evaluate_heldout(family=...))
            raise ValueError(f"a map family is a mapping with the keys kinds, size and cell_size; "
                             f"{d!r:.200} lacks {', '.join(missing)}")
        return cls(kinds=tuple(d["kinds"]), size=tuple(d["size"]), cell_size=d["cell_size"])


# ---------------------------------------------------------------------------- sampling
def sample_poses(world: World, n: int, rng: np.random.Generator) -> np.ndarray:
    """``(n, 3)`` poses drawn like the env's kidnapping (:meth:`World.sample_pose`)."""
    return np.array([world.sample_pose(rng) for _ in range(n)], dtype=np.float64).reshape(n, 3)


def simulate_scans(caster: GridRaycaster, poses: np.ndarray, spec: LidarSpec,
                   rng: np.random.Generator | None = None) -> np.ndarray:
    """``(N, bins)`` float32 scans at ``poses``; identical to ``LidarSensor.scan`` pose by
    pose (noise-free specs are batched through one compiled call)."""
    poses = np.ascontiguousarray(np.atleast_2d(poses), dtype=np.float64)
    n = poses.shape[0]
    out = np.empty((n, spec.bins), dtype=np.float32)
    if spec.noise_std == 0.0 and spec.dropout == 0.0 and spec.angle_jitter == 0.0:
        rel = spec.ray_angles()
        idx = np.ascontiguousarray(spec.ray_bins())
        ranges = caster.cast_poses(poses, rel, spec.max_range)
        for i in range(n):
            bin_ranges(ranges[i], idx, spec.bins, spec.min_range, spec.max_range, out[i])
        return out
    sensor = LidarSensor(spec, caster)
    for i in range(n):
        out[i] = sensor.scan(tuple(poses[i]), rng)
    return out


def collect_samples(occupancy_map: OccupancyMap, n: int, spec: LidarSpec | None = None,
                    seed: int | np.random.Generator | None = 0, robot_radius: float | None = None,
                    pose_density: str = "cell") -> Dataset:
    """Collect ``n`` samples in memory (no files); handy for tests and quick experiments.
    ``seed``: a non-negative int, a Generator, SeedSequence or BitGenerator, or None;
    ``robot_radius`` in metres (> 0)."""
    # numpy's own errors named no argument ("negative dimensions are not allowed" for n=-5),
    # and seed=True or robot_radius="2" passed
    n = check_int("n (number of samples)", n, 0)
    spec = LidarSpec.coerce(spec)
    rng = check_rng(seed)
    rr = (default_robot_radius(occupancy_map.cell_size) if robot_radius is None
          else check_real("robot_radius", robot_radius, 0.0, low_open=True, unit="metres"))
    world = World(occupancy_map, rr, pose_density=pose_density)
    poses = sample_poses(world, n, rng)
    scans = simulate_scans(GridRaycaster(occupancy_map), poses, spec, rng)
    cells = occupancy_map.cells_of(poses[:, :2]) if n else np.zeros((0, 2), np.int64)
    return Dataset(scans=scans, poses=poses, cells=cells.astype(np.int64),
                   map_index=np.zeros(n, np.int64), grids=[occupancy_map.grid.copy()],
                   origins=np.asarray([occupancy_map.origin], dtype=np.float64),
                   cell_size=occupancy_map.cell_size, spec=spec,
                   meta={"map_name": occupancy_map.name, "robot_radius": rr}, map_names=[occupancy_map.name])


# ---------------------------------------------------------------------------- config
@dataclass
class CollectConfig:
    """Everything that determines a collection's content (saved as ``collect.json``)."""

    n: int
    lidar: dict[str, Any]
    seed: int = 0
    chunk_size: int = 1024
    map: dict[str, Any] | None = None           # {"name", "grid" (list), "cell_size", "origin"}
    family: dict[str, Any] | None = None        # MapFamily.to_dict()
    samples_per_map: int = 64                   # family only
    robot_radius: float | None = None           # None: 0.2 cell
    pose_density: str = "cell"                  # World.pose_density: "cell" or "area"
    extra: dict[str, Any] = field(default_factory=dict)

    def validate(self) -> None:
        if (self.map is None) == (self.family is None):
            raise ValueError("give exactly one of a map or a map family")
        try:
            check_int("n (number of samples)", self.n, 1)
            check_int("seed", self.seed, 0)     # numpy's own error did not say which number
            check_int("chunk_size", self.chunk_size, 1)
            check_int("samples_per_map", self.samples_per_map, 1)
            if self.robot_radius is not None:
                check_real("robot_radius", self.robot_radius, 0.0, low_open=True, unit="metres")
            check_pose_density(self.pose_density)
        except TypeError as exc:                # read back from collect.json too: one kind of error
            raise ValueError(str(exc)) from None
        if self.family is not None:
            if self.chunk_size % self.samples_per_map:
                raise ValueError(f"chunk size ({self.chunk_size}) must be a multiple of samples "
                                 f"per map ({self.samples_per_map}): each shard holds whole maps")
        LidarSpec.from_dict(self.lidar)
        # The map or family too, before the output folder exists: a bad one failed in the
        # first chunk (a KeyError for a missing key), after collect.json was written, so the
        # corrected command was refused as a resume "with different settings".
        what, d = ("map", self.map) if self.map is not None else ("family", self.family)
        keys = ("grid", "cell_size", "origin") if what == "map" else ("kinds", "size", "cell_size")
        if not isinstance(d, Mapping) or any(k not in d for k in keys):
            raise ValueError(f"the collection's {what} must be a mapping with the keys {list(keys)}, got {d!r:.200}")
        try:
            _map_from_cfg(d) if what == "map" else MapFamily.from_dict(d)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"the collection's {what}: {exc}") from None

    def to_json(self) -> str:
        return json.dumps(asdict(self), sort_keys=True)

    @property
    def n_chunks(self) -> int:
        return -(-self.n // self.chunk_size)

    def chunk_len(self, k: int) -> int:
        return min(self.chunk_size, self.n - k * self.chunk_size)


def _map_from_cfg(d: Mapping[str, Any]) -> OccupancyMap:
    # No uint8 cast here: it turned 1.7 into 1 and -1 into an OverflowError; OccupancyMap
    # checks the values (and the cell size: float() took "0.5" and True).
    return OccupancyMap(np.asarray(d["grid"]), d["cell_size"], tuple(d["origin"]),
                        name=str(d.get("name", "map")))


# ---------------------------------------------------------------------------- one chunk
_WORLD_CACHE: dict[str, tuple[OccupancyMap, World, GridRaycaster]] = {}


def _chunk_rngs(seed: int, k: int) -> tuple[np.random.Generator, np.random.Generator]:
    ss = np.random.SeedSequence(seed, spawn_key=(k,))
    maps_ss, poses_ss = ss.spawn(2)
    return np.random.default_rng(maps_ss), np.random.default_rng(poses_ss)


def _run_chunk(cfg_json: str, k: int, path: str, compress: bool) -> int:
    """Collect chunk ``k`` of the collection and write it to ``path``; returns its size."""
    cfg = CollectConfig(**json.loads(cfg_json))
    spec = LidarSpec.from_dict(cfg.lidar)
    n = cfg.chunk_len(k)
    map_rng, pose_rng = _chunk_rngs(cfg.seed, k)
    meta: dict[str, Any] = {"seed": cfg.seed, "chunk": k}
    if cfg.map is not None:
        key = cfg_json
        if key not in _WORLD_CACHE:
            m = _map_from_cfg(cfg.map)
            rr = default_robot_radius(m.cell_size) if cfg.robot_radius is None else cfg.robot_radius
            _WORLD_CACHE.clear()
            _WORLD_CACHE[key] = (m, World(m, rr, pose_density=cfg.pose_density), GridRaycaster(m))
        m, world, caster = _WORLD_CACHE[key]
        poses = sample_poses(world, n, pose_rng)
        scans = simulate_scans(caster, poses, spec, pose_rng)
        grids, origins, mi, names = m.grid[None], np.asarray([m.origin]), np.zeros(n, np.int32), [m.name]
        cs = m.cell_size
        meta["robot_radius"] = world.robot_radius
    else:
        fam = MapFamily.from_dict(cfg.family)
        s = cfg.samples_per_map
        n_maps = -(-n // s)
        lo, hi = fam.size
        shape = (int(map_rng.integers(lo, hi + 1)), int(map_rng.integers(lo, hi + 1)))
        maps = [fam.sample(map_rng, shape) for _ in range(n_maps)]
        poses_l, scans_l = [], []
        for j, m in enumerate(maps):
            cnt = min(s, n - j * s)
            rr = default_robot_radius(m.cell_size) if cfg.robot_radius is None else cfg.robot_radius
            p = sample_poses(World(m, rr, pose_density=cfg.pose_density), cnt, pose_rng)
            poses_l.append(p)
            scans_l.append(simulate_scans(GridRaycaster(m), p, spec, pose_rng))
        poses, scans = np.concatenate(poses_l), np.concatenate(scans_l)
        mi = np.repeat(np.arange(n_maps, dtype=np.int32), s)[:n]
        grids = np.stack([m.grid for m in maps])
        origins = np.zeros((n_maps, 2))
        names = [m.name for m in maps]
        cs = fam.cell_size
        meta["family"] = cfg.family
    o = origins[mi]
    cells = np.stack([np.floor((poses[:, 1] - o[:, 1]) / cs), np.floor((poses[:, 0] - o[:, 0]) / cs)], -1)
    meta["map_names"] = names
    save_shard(path, scans=scans, poses=poses, cells=cells.astype(np.int32), grids=grids,
               map_index=mi, origins=origins, cell_size=cs, spec=spec, meta=meta, compress=compress)
    return n


# ---------------------------------------------------------------------------- driver
# What a collection writes in its folder. --overwrite and the clean-up after a single-file
# collection delete only these, so files of the user's in that folder survive.
# Shards are shard_NNNNNN.npz in a folder collection, part_NNNNNN.npz in the .parts folder
# of a single-file one.
_OWN_FILE = {single: re.compile(rf"{'part' if single else 'shard'}_\d{{6}}\.npz|{re.escape(CONFIG_FILE)}|"
                                rf"{re.escape(MANIFEST)}") for single in (False, True)}


def _own_file(path: Path, single: bool) -> bool:
    name = path.name
    if name.startswith(".") and name.endswith(".tmp"):
        name = name[1:].rsplit(".", 2)[0]  # an interrupted atomic write: .<name>.<random>.tmp
    return path.is_file() and _OWN_FILE[single].fullmatch(name) is not None


def _is_collection(folder: Path) -> bool:
    """``folder`` holds a collection: its config, or a manifest in this package's format (a
    ``manifest.json`` of something else is not one)."""
    if (folder / CONFIG_FILE).is_file():
        return True
    try:
        return json.loads((folder / MANIFEST).read_text(encoding="utf-8")).get("format") == FORMAT
    except (OSError, ValueError, AttributeError):
        return False


def _remove_collection(folder: Path, single: bool) -> None:
    """Delete the collection's own files in ``folder``, and the folder once it is empty."""
    for p in folder.iterdir():
        if _own_file(p, single):
            p.unlink()
    try:
        folder.rmdir()
    except OSError:
        pass  # other files are in it: they are not ours to delete


def _config_diff(old: Mapping[str, Any], cfg: CollectConfig) -> list[str]:
    """Settings in which a stored config differs from ``cfg``; a setting the stored one
    lacks (written before it existed) counts as its default."""
    new = json.loads(cfg.to_json())
    defaults = {f.name: f.default for f in fields(CollectConfig) if f.default is not MISSING}
    return sorted(k for k in set(old) | set(new) if old.get(k, defaults.get(k)) != new.get(k))


def _read_config(path: Path) -> dict[str, Any] | None:
    """A collection folder's ``collect.json``; None when it is missing or unreadable."""
    try:
        config = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError):
        return None
    return config if isinstance(config, dict) else None


def _stored_config(path: Path) -> dict[str, Any] | None:
    """The collect config saved in a single-file dataset's meta; None if it has none."""
    try:
        with np.load(path, allow_pickle=False) as z:  # lazy: reads only the meta entry
            config = json.loads(str(z["meta"])).get("config")
    except (OSError, ValueError, KeyError, EOFError, AttributeError, zipfile.BadZipFile):
        return None
    return config if isinstance(config, dict) else None


def _shard_ok(path: Path, n: int, spec: LidarSpec) -> bool:
    if not path.is_file():
        return False
    try:
        a = read_shard(path, spec)
    except (ValueError, OSError):
        return False
    return int(a["scans"].shape[0]) == n


def _worker(cfg_json: str, jobs: list[tuple[int, str]], compress: bool, done: Any) -> None:
    """A collect worker: its share of the chunks, each size (or its exception) to ``done``.
    Ctrl-C is the main process's to handle (it terminates the workers)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        for k, path in jobs:
            done.put(_run_chunk(cfg_json, k, path, compress))
    except Exception as exc:                      # re-raised in the main process
        done.put(exc)


def _run_workers(ctx: Any, workers: int, cfg_json: str, jobs: list[tuple[int, str]], compress: bool,
                 report: Callable[[int], Any] | None) -> None:
    """Collect ``jobs`` (chunk, path) in ``workers`` processes, every ``workers``-th job each.

    Plain processes rather than a pool: on Ctrl-C (the workers ignore it) or any error they
    are terminated at once, and a worker that dies (OOM killer, a crash) is an error. A
    ProcessPoolExecutor interrupted this way could hang at interpreter exit, and a
    multiprocessing.Pool drops a dead worker's task and waits forever. Each chunk is saved
    whole or not at all, so --resume continues from what finished."""
    import queue

    done = ctx.Queue()
    procs = [ctx.Process(target=_worker, args=(cfg_json, jobs[i::workers], compress, done), daemon=True)
             for i in range(workers)]
    try:
        for proc in procs:
            proc.start()
        left = len(jobs)
        while left:
            try:
                item = done.get(timeout=0.2)
            except queue.Empty:
                dead = [proc.exitcode for proc in procs if proc.exitcode not in (None, 0)]
                if dead:
                    raise ChildProcessError(f"a collect worker died (exit code {dead[0]}); what finished is saved: "
                                       "rerun with --resume") from None
                continue
            if isinstance(item, BaseException):
                raise item
            left -= 1
            if report is not None:
                report(item)
    finally:
        for proc in procs:
            if proc.is_alive():
                proc.terminate()
        for proc in procs:
            if proc.pid is not None:   # one that failed to start cannot be joined: keep its error
                proc.join()


def collect(out: str | Path, cfg: CollectConfig, *, workers: int | None = None,
            resume: bool = False, overwrite: bool = False, compress: bool = False,
            progress: bool = True, log: Callable[[str], None] | None = None) -> Path:
    """Run (or resume) a collection; returns the dataset path (``.npz`` file or folder).

    ``overwrite`` replaces an existing output: a ``.npz`` only when the new one is saved (an
    interrupted run leaves the old file), a folder only if it holds a collection, deleting
    only the collection's own files. ``resume`` on a finished ``.npz`` made with the same
    settings returns it as it is. ``workers``: processes, None = one per core."""
    cfg.validate()
    if workers is not None:   # 0 and negative counts silently meant the default / one before
        workers = check_int("workers (processes)", workers, 1)
    spec = LidarSpec.from_dict(cfg.lidar)
    out = Path(out)
    single = out.suffix == ".npz"
    work = out.with_name(out.name + ".parts") if single else out
    say = log or (lambda s: None)
    if single and cfg.family is not None and cfg.n_chunks > 1:
        lo, hi = MapFamily.from_dict(cfg.family).size
        if lo != hi:
            # Every chunk draws its maps' shape; one .npz holds maps of one shape only (the
            # merge at the end would fail after the whole collection).
            raise ValueError(f"a map family collected in {cfg.n_chunks} chunks has maps of several shapes "
                             f"(sides {lo}..{hi}), which one .npz cannot hold: give a folder as --out, or "
                             f"one map size (--family-size {lo}:{lo})")

    if single and out.exists():
        if not out.is_file():
            raise ValueError(f"{out} exists and is not a file; choose another --out")
        stored = _stored_config(out) if resume and not overwrite else None
        if stored is not None:
            diff = _config_diff(stored, cfg)
            if not diff:
                # Killed after the final save but before the parts were removed: it is done.
                if work.is_dir():
                    _remove_collection(work, single)
                say(f"{out} is already complete; nothing to resume")
                return out
            raise ValueError(f"{out} is a complete dataset made with different settings (differs in: "
                             f"{', '.join(diff)}); pass --overwrite to replace it (with --resume to keep what an "
                             "interrupted replacement already collected) or choose another --out")
        if not overwrite:
            raise ValueError(f"{out} already exists; pass --overwrite to replace it")
        # No unlink here: the final save replaces the old file atomically, so an interrupted
        # --overwrite run still leaves the old dataset in place.
    if work.exists():
        if not work.is_dir():
            raise ValueError(f"{work} exists and is not a folder; choose another --out")
        if any(work.iterdir()):
            cfg_path = work / CONFIG_FILE
            if not _is_collection(work):
                raise ValueError(f"{work} is not empty and holds no collection (no {CONFIG_FILE} or "
                                 f"{MANIFEST} of a {FORMAT} dataset); refusing to use it: choose another --out")
            stored = _read_config(cfg_path)
            diff = None if stored is None else _config_diff(stored, cfg)
            if overwrite and not (resume and diff == []):
                if resume:
                    say(f"{work} holds a collection with other settings; starting again")
                _remove_collection(work, single)
            elif not resume:
                raise ValueError(f"{work} already holds a (partial) collection; pass --resume to "
                                 "continue it or --overwrite to start again")
            elif diff is None:
                raise ValueError(f"{work} has no readable {CONFIG_FILE}; refusing to resume (pass "
                                 "--overwrite to start again)")
            elif diff:
                raise ValueError(f"--resume with different settings than the interrupted collection "
                                 f"in {work} (differs in: {', '.join(diff)})")
    work.mkdir(parents=True, exist_ok=True)
    # A worker terminated mid-write (Ctrl-C terminates them; the OOM killer, SIGKILL) cannot
    # remove its temp file: clear those of an interrupted run before going on.
    for p in work.iterdir():
        if p.name.startswith(".") and p.name.endswith(".tmp") and _own_file(p, single):
            p.unlink()
    atomic_write_text(work / CONFIG_FILE, cfg.to_json())

    prefix = "part" if single else "shard"
    names = [f"{prefix}_{k:06d}.npz" for k in range(cfg.n_chunks)]
    todo = [k for k in range(cfg.n_chunks) if not (resume and _shard_ok(work / names[k], cfg.chunk_len(k), spec))]
    done_n = cfg.n - sum(cfg.chunk_len(k) for k in todo)
    if done_n:
        say(f"resuming: {cfg.n_chunks - len(todo)} of {cfg.n_chunks} chunks ({done_n} samples) already done")
    workers = max(1, min(workers or os.cpu_count() or 1, len(todo)))
    cfg_json = cfg.to_json()

    bar = None
    if progress:
        bar = progress_bar(total=cfg.n, initial=done_n, unit="sample", desc="collect", smoothing=0.1)
    t_start = time.perf_counter()
    try:
        if workers == 1:
            for k in todo:
                n = _run_chunk(cfg_json, k, str(work / names[k]), compress)
                if bar is not None:
                    bar.update(n)
        elif todo:
            ctx = mp.get_context("fork" if "fork" in mp.get_all_start_methods() else "spawn")
            _run_workers(ctx, workers, cfg_json, [(k, str(work / names[k])) for k in todo], compress,
                         bar.update if bar is not None else None)
    finally:
        if bar is not None:
            bar.close()
    dt = time.perf_counter() - t_start
    # The rate of this run's samples only: counting the resumed ones gave 184,826 samples/s.
    say(f"collected {cfg.n - done_n} samples in {dt:.1f} s ({(cfg.n - done_n) / max(dt, 1e-9):.0f} samples/s)")

    meta = {"seed": cfg.seed, "config": json.loads(cfg_json)}
    counts = [cfg.chunk_len(k) for k in range(cfg.n_chunks)]
    if single:
        ds = load_dataset_parts(work, names, counts)
        ds.meta = {**ds.meta, **meta}
        ds.meta.pop("chunk", None)
        ds.save(out, compress=compress)
        _remove_collection(work, single)
        return out
    write_manifest(work, names, counts, meta)
    return work


def load_dataset_parts(folder: Path, names: Sequence[str], counts: Sequence[int]) -> Dataset:
    """Concatenate the part files of a single-file collection (validating each, and that
    part ``k`` holds ``counts[k]`` samples)."""
    # temporary, lets load_dataset read them (with the true counts: it checks them)
    write_manifest(folder, names, counts, {})
    try:
        return load_dataset(folder)
    finally:
        # also when a part is refused: the temporary manifest stayed beside the parts, a
        # folder that then loaded as a dataset (one without the collection's config)
        (folder / MANIFEST).unlink()
