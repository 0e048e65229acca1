"""The on-disk dataset format: ``.npz`` shards of (scan, pose, cell) samples and their maps.

A **shard** is one ``.npz`` file (written atomically, :mod:`beliefloc_gym.atomic`) holding

| key         | shape / dtype        | meaning                                                   |
|-------------|----------------------|-----------------------------------------------------------|
| `scans`     | (N, bins) float32    | binned scans, -1 = no return (DESIGN §3)                  |
| `poses`     | (N, 3) float64       | true robot pose (x, y, θ), world frame                    |
| `cells`     | (N, 2) int32         | true (row, col) of each pose                              |
| `map_index` | (N,) int32           | which of the shard's maps each sample was taken in        |
| `grids`     | (M, H, W) uint8      | the shard's occupancy grids (all of one shape)            |
| `origins`   | (M, 2) float64       | world origin (x0, y0) of each grid                        |
| `cell_size` | () float64           | cell size in metres (one for the whole dataset)           |
| `meta`      | () str               | JSON: format, version, LidarSpec, map names, seed, ...    |

A **dataset** is either one shard file (``data.npz``) or a folder of shards with a
``manifest.json`` naming them and their sample counts (the manifest is written last, so a
folder without one is an interrupted collection: resume it). :func:`load_dataset` validates
everything, the manifest's counts against the shards too, and raises a ``ValueError`` that
names the file and the problem.

This module needs only numpy (no torch).
"""

from __future__ import annotations

import json
import math
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from ..atomic import atomic_write, atomic_write_text  # atomic_write_text: re-exported
from ..checks import check_int
from ..lidar import LidarSpec
from ..maps import OccupancyMap

__all__ = [
    "FORMAT", "FORMAT_VERSION", "Dataset", "save_shard", "read_shard", "load_dataset",
    "validate_arrays", "write_manifest", "atomic_write_text", "MANIFEST",
]

FORMAT = "beliefloc-dataset"
FORMAT_VERSION = 1
MANIFEST = "manifest.json"
_KEYS = ("scans", "poses", "cells", "map_index", "grids", "origins", "cell_size", "meta")


# ---------------------------------------------------------------------------- writing
def save_shard(path: str | Path, *, scans: np.ndarray, poses: np.ndarray, cells: np.ndarray,
               grids: np.ndarray, map_index: np.ndarray | None = None,
               origins: np.ndarray | None = None, cell_size: float, spec: LidarSpec,
               meta: dict[str, Any] | None = None, compress: bool = False) -> Path:
    """Validate and write one shard atomically; returns its path."""
    path = Path(path)
    grids = np.asarray(grids)
    if grids.ndim == 2:
        grids = grids[None]
    n = int(np.shape(scans)[0]) if np.ndim(scans) >= 1 else 0
    if map_index is None:
        map_index = np.zeros(n, dtype=np.int32)
    if origins is None:
        origins = np.zeros((grids.shape[0], 2))
    m = dict(meta or {})
    m.update({"format": FORMAT, "version": FORMAT_VERSION, "lidar": spec.to_dict()})
    arrays = {
        "scans": np.ascontiguousarray(scans, dtype=np.float32),
        "poses": np.ascontiguousarray(poses, dtype=np.float64),
        "cells": np.ascontiguousarray(cells, dtype=np.int32),
        "map_index": np.ascontiguousarray(map_index, dtype=np.int32),
        "grids": np.ascontiguousarray(grids, dtype=np.uint8),
        "origins": np.ascontiguousarray(origins, dtype=np.float64),
        "cell_size": np.asarray(float(cell_size), dtype=np.float64),
        "meta": np.asarray(json.dumps(m, sort_keys=True)),
    }
    validate_arrays(arrays, spec, where=str(path))
    return atomic_write(path, lambda f: (np.savez_compressed if compress else np.savez)(f, **arrays))


def write_manifest(folder: str | Path, shards: Sequence[str], counts: Sequence[int],
                   meta: dict[str, Any]) -> Path:
    """Write ``folder/manifest.json`` (last step of a folder collection)."""
    folder = Path(folder)
    doc = {"format": FORMAT, "version": FORMAT_VERSION, "shards": list(shards),
           "counts": [int(c) for c in counts], "n": int(sum(counts)), **meta}
    atomic_write_text(folder / MANIFEST, json.dumps(doc, indent=1, sort_keys=True) + "\n")
    return folder / MANIFEST


# ---------------------------------------------------------------------------- validation
def _check_version(where: str, name: str, version: object) -> None:
    """A shard's or manifest's format version: an integer this reader knows."""
    try:
        version = check_int(name, version)
    except TypeError as exc:                    # one kind of error for a bad file
        raise ValueError(f"{where}: {exc}") from None
    if version > FORMAT_VERSION:
        raise ValueError(f"{where}: format version {version} is newer than this reader ({FORMAT_VERSION})")


def _manifest_counts(man_path: Path, man: dict[str, Any]) -> list[int]:
    """The per-shard sample counts a manifest states, checked against its shard list and
    its total ``n``."""
    shards, counts = man["shards"], man.get("counts")
    if not isinstance(counts, list) or len(counts) != len(shards):
        raise ValueError(f"{man_path}: counts must be a list of one sample count per shard "
                         f"({len(shards)} shards), got {counts!r:.200}")
    try:
        counts = [check_int(f"counts[{k}] (samples in {shards[k]})", c, 0) for k, c in enumerate(counts)]
        n = check_int("n (total samples)", man.get("n"), 0)
    except (TypeError, ValueError) as exc:     # one kind of error for a bad file, naming it
        raise ValueError(f"{man_path}: {exc}") from None
    if n != sum(counts):
        raise ValueError(f"{man_path}: n is {n} but the shards' counts add up to {sum(counts)}")
    return counts


def validate_arrays(a: dict[str, np.ndarray], spec: LidarSpec | None = None, *,
                    where: str = "dataset", check_cells: bool = True) -> LidarSpec:
    """Check one shard's arrays; returns its LidarSpec. Raises ``ValueError`` naming
    ``where`` and the first problem found."""
    def bad(msg: str) -> ValueError:
        return ValueError(f"{where}: {msg}")

    missing = [k for k in _KEYS if k not in a]
    if missing:
        raise bad(f"not a beliefloc dataset shard: missing array(s) {missing}")
    try:
        meta = json.loads(str(a["meta"]))
    except (json.JSONDecodeError, TypeError) as exc:
        raise bad(f"metadata is not valid JSON ({exc})") from None
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        raise bad(f"metadata does not declare format {FORMAT!r}")
    _check_version(where, "metadata version", meta.get("version", -1))
    try:
        file_spec = LidarSpec.from_dict(meta["lidar"])
    except (KeyError, TypeError, ValueError) as exc:
        raise bad(f"metadata holds no valid LidarSpec ({exc})") from None
    if spec is not None and file_spec != spec:
        raise bad(f"LidarSpec {file_spec} differs from the expected {spec}")
    scans, poses, cells, mi = a["scans"], a["poses"], a["cells"], a["map_index"]
    grids, origins = a["grids"], a["origins"]
    # Kinds before values: a float map_index used to fail as an IndexError, text or complex
    # poses as a TypeError of numpy's, neither naming the file (nor caught by --resume).
    for name, arr, kinds, what in (("poses", poses, "fiu", "real numbers (float64)"),
                                   ("cells", cells, "iu", "integers (int32)"),
                                   ("map_index", mi, "iu", "integers (int32)"),
                                   ("origins", origins, "fiu", "real numbers (float64)"),
                                   ("cell_size", a["cell_size"], "fiu", "a real number (float64)")):
        if arr.dtype.kind not in kinds:
            raise bad(f"{name} must hold {what}, got dtype {arr.dtype}")
    if a["cell_size"].shape != ():
        raise bad(f"cell_size must be a single number (shape ()), got shape {a['cell_size'].shape}")
    if scans.ndim != 2 or scans.shape[1] != file_spec.bins:
        raise bad(f"scans must have shape (N, {file_spec.bins}) (LidarSpec.bins), got {scans.shape}")
    if scans.dtype != np.float32:
        raise bad(f"scans must be float32, got {scans.dtype}")
    n = scans.shape[0]
    for name, arr, shape in (("poses", poses, (n, 3)), ("cells", cells, (n, 2)), ("map_index", mi, (n,))):
        if arr.shape != shape:
            raise bad(f"{name} must have shape {shape} to match {n} scans, got {arr.shape}")
    if not np.all(np.isfinite(scans)):
        k = int(np.flatnonzero(~np.isfinite(scans).all(axis=1))[0])
        raise bad(f"scans contain NaN or inf (first in sample {k}); use -1 for no return")
    off = file_spec.invalid_values(scans)
    if np.any(off):
        raise bad(f"scan values must be -1 or ranges in [0, {file_spec.max_range}] m; "
                  f"found {scans[off][:3].tolist()}")
    if not np.all(np.isfinite(poses)):
        raise bad("poses contain NaN or inf")
    if grids.ndim != 3 or grids.shape[0] < 1 or grids.dtype != np.uint8:
        raise bad(f"grids must be a (M, H, W) uint8 array with M >= 1, got {grids.shape} {grids.dtype}")
    if np.any(grids > 1):
        raise bad("grids must hold only 0 (free) and 1 (occupied)")
    if origins.shape != (grids.shape[0], 2) or not np.all(np.isfinite(origins)):
        raise bad(f"origins must be finite with shape ({grids.shape[0]}, 2), got {origins.shape}")
    cs = float(a["cell_size"])
    if not (math.isfinite(cs) and cs > 0):
        raise bad(f"cell_size must be a positive number of metres, got {cs}")
    if n and (mi.min() < 0 or mi.max() >= grids.shape[0]):
        raise bad(f"map_index out of range [0, {grids.shape[0]})")
    if check_cells and n:
        o = origins[mi]
        rows = np.floor((poses[:, 1] - o[:, 1]) / cs).astype(np.int64)
        cols = np.floor((poses[:, 0] - o[:, 0]) / cs).astype(np.int64)
        if not (np.array_equal(rows, cells[:, 0]) and np.array_equal(cols, cells[:, 1])):
            k = int(np.flatnonzero((rows != cells[:, 0]) | (cols != cells[:, 1]))[0])
            raise bad(f"cells do not match poses (sample {k}: pose {poses[k].tolist()} lies in "
                      f"cell {(int(rows[k]), int(cols[k]))}, stored {cells[k].tolist()})")
        h, w = grids.shape[1:]
        inside = (rows >= 0) & (rows < h) & (cols >= 0) & (cols < w)
        if not inside.all():
            raise bad(f"{int((~inside).sum())} pose(s) lie outside their map")
        if np.any(grids[mi, rows, cols] != 0):
            raise bad("some poses lie in occupied cells")
    return file_spec


# ---------------------------------------------------------------------------- reading
def read_shard(path: str | Path, spec: LidarSpec | None = None) -> dict[str, Any]:
    """Load and validate one shard; returns its arrays plus ``spec`` and parsed ``meta``."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"dataset shard {path} does not exist")
    if not zipfile.is_zipfile(path):     # numpy took a text file for pickled data and said so
        raise ValueError(f"{path}: not an .npz archive; expected a dataset of `beliefloc collect` or a "
                         "point-cloud .npz (beliefloc_gym.evaluation.external.save_point_clouds)")
    try:
        with np.load(path, allow_pickle=False) as z:
            a = {k: z[k] for k in z.files}
    except Exception as exc:  # BadZipFile, truncated files, pickled object arrays, ...
        raise ValueError(f"{path}: not a readable .npz file ({type(exc).__name__}: {exc})") from None
    a["spec"] = validate_arrays(a, spec, where=str(path))
    a["meta"] = json.loads(str(a["meta"]))
    return a


@dataclass
class Dataset:
    """A validated dataset in memory (all shards concatenated).

    ``grids`` is a list of ``(H, W)`` uint8 arrays (maps may differ in shape across
    shards); ``map_index[i]`` says which of them sample ``i`` was taken in.
    """

    scans: np.ndarray
    poses: np.ndarray
    cells: np.ndarray
    map_index: np.ndarray
    grids: list[np.ndarray]
    origins: np.ndarray
    cell_size: float
    spec: LidarSpec
    meta: dict[str, Any] = field(default_factory=dict)
    map_names: list[str] = field(default_factory=list)

    def __len__(self) -> int:
        return int(self.scans.shape[0])

    @property
    def n_maps(self) -> int:
        return len(self.grids)

    def occupancy_map(self, k: int) -> OccupancyMap:
        name = self.map_names[k] if k < len(self.map_names) else f"map{k}"
        return OccupancyMap(self.grids[k], self.cell_size, tuple(self.origins[k]), name=name)

    @property
    def single_map(self) -> bool:
        """True when every sample was taken in the same map."""
        return self.n_maps == 1

    @property
    def map(self) -> OccupancyMap:
        """The one map of a single-map dataset (ValueError for a map family)."""
        if not self.single_map:
            raise ValueError(f"this dataset holds {self.n_maps} different maps (a map family); "
                             "use occupancy_map(k) / map_index")
        return self.occupancy_map(0)

    def subset(self, idx: np.ndarray) -> "Dataset":
        idx = np.asarray(idx)
        return Dataset(self.scans[idx], self.poses[idx], self.cells[idx], self.map_index[idx],
                       self.grids, self.origins, self.cell_size, self.spec, self.meta, self.map_names)

    def save(self, path: str | Path, compress: bool = False) -> Path:
        """Write as one shard file (all maps must share a shape)."""
        shapes = {g.shape for g in self.grids}
        if len(shapes) != 1:
            raise ValueError(f"maps of different shapes {sorted(shapes)} cannot share one shard")
        meta = {**self.meta, "map_names": self.map_names}
        return save_shard(path, scans=self.scans, poses=self.poses, cells=self.cells,
                          grids=np.stack(self.grids), map_index=self.map_index, origins=self.origins,
                          cell_size=self.cell_size, spec=self.spec, meta=meta, compress=compress)


def _shard_names(meta: dict[str, Any], m: int) -> list[str]:
    names = meta.get("map_names")
    if isinstance(names, list) and len(names) == m:
        return [str(x) for x in names]
    return [str(meta.get("map_name", "map"))] * m


def load_dataset(path: str | Path, spec: LidarSpec | None = None) -> Dataset:
    """Load and validate a dataset: one ``.npz`` shard or a folder with ``manifest.json``."""
    path = Path(path)
    if path.is_dir():
        man_path = path / MANIFEST
        if not man_path.is_file():
            raise ValueError(f"{path}: no {MANIFEST}: the collection did not finish; "
                             "run the same `beliefloc collect` command with --resume")
        try:
            man = json.loads(man_path.read_text(encoding="utf-8"))
        except json.JSONDecodeError as exc:
            raise ValueError(f"{man_path}: not valid JSON ({exc})") from None
        if not isinstance(man, dict) or man.get("format") != FORMAT or not isinstance(man.get("shards"), list):
            raise ValueError(f"{man_path}: not a {FORMAT} manifest")
        if not all(isinstance(s, str) for s in man["shards"]):
            raise ValueError(f"{man_path}: shards must be a list of file names, got {man['shards']!r:.200}")
        _check_version(str(man_path), "manifest version", man.get("version", -1))
        counts: list[int] | None = _manifest_counts(man_path, man)
        files: Sequence[Path] = [path / s for s in man["shards"]]
    elif path.is_file():
        counts, files = None, [path]
    else:
        raise FileNotFoundError(f"dataset {path} does not exist")
    parts = [read_shard(f, spec) for f in files]
    if not parts:
        raise ValueError(f"{path}: the dataset has no shards")
    if counts is not None:
        # A shard replaced after the manifest was written (or a manifest edited) loaded as a
        # dataset of another size than the one the manifest states.
        for name, p, c in zip(man["shards"], parts, counts):
            if p["scans"].shape[0] != c:
                raise ValueError(f"{man_path}: states {c} samples for {name}, which holds "
                                 f"{p['scans'].shape[0]}; rerun the same `beliefloc collect` command "
                                 "with --resume to repair it")
    spec0 = parts[0]["spec"]
    cs0 = float(parts[0]["cell_size"])
    for f, p in zip(files, parts):
        if p["spec"] != spec0:
            raise ValueError(f"{f}: LidarSpec differs from the first shard's ({p['spec']} vs {spec0})")
        if float(p["cell_size"]) != cs0:
            raise ValueError(f"{f}: cell size {float(p['cell_size'])} differs from the first shard's {cs0}")
    # Identical maps (the same map repeated in every shard) are stored once.
    grids: list[np.ndarray] = []
    names: list[str] = []
    origins: list[np.ndarray] = []
    seen: dict[tuple, int] = {}
    mis = []
    for p in parts:
        local = np.empty(p["grids"].shape[0], dtype=np.int64)
        for j, (g, o, nm) in enumerate(zip(p["grids"], p["origins"], _shard_names(p["meta"], p["grids"].shape[0]))):
            key = (g.shape, g.tobytes(), float(o[0]), float(o[1]))
            if key not in seen:
                seen[key] = len(grids)
                grids.append(g)
                origins.append(o)
                names.append(nm)
            local[j] = seen[key]
        mis.append(local[p["map_index"]])
    cat = (lambda k: np.concatenate([p[k] for p in parts])) if len(parts) > 1 else (lambda k: parts[0][k])
    meta = dict(parts[0]["meta"])
    meta.pop("map_names", None)
    ds = Dataset(scans=cat("scans"), poses=cat("poses"), cells=cat("cells").astype(np.int64),
                 map_index=np.concatenate(mis), grids=grids, origins=np.asarray(origins, dtype=np.float64),
                 cell_size=cs0, spec=spec0, meta=meta, map_names=names)
    return ds
