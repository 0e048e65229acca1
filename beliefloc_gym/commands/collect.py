"""``beliefloc collect``: a dataset of (scan, pose, cell) samples for a map or a map family.

    beliefloc collect --map paper-10x10 --out data/paper10.npz          # the paper's 15,300 samples
    beliefloc collect --map paper-50x50 -n 100000 --out data/p50        # folder of shards
    beliefloc collect --family rooms,clutter,maze --family-size 16:44 --cell-size 2 \\
        -n 200000 --samples-per-map 64 --out data/family                # generated maps
    beliefloc collect ... --resume                                      # after an interruption

Poses are drawn as the paper (and ``GridLidarLoc-v0``) does; the result depends only on
the arguments and the seed, not on ``--workers`` or on interruptions. No torch needed.
"""

from __future__ import annotations

import argparse

__all__ = ["add_arguments", "run"]


def _size(text: str) -> tuple[int, int]:
    try:
        lo, _, hi = text.partition(":")
        return (int(lo), int(hi or lo))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected LO:HI cells, e.g. 16:44; got {text!r}") from None


# Options of generated maps and their defaults. They parse to None, so that one given with
# --map (where it would be ignored) is refused whatever its value.
_FAMILY_ONLY = {"family_size": (16, 44), "cell_size": 2.0, "samples_per_map": 64}


def add_arguments(p: argparse.ArgumentParser) -> None:
    src = p.add_argument_group("source (one of)")
    src.add_argument("--map", default=None, help="built-in name or map file (default: paper-10x10)")
    src.add_argument("--map-cell-size", type=float, default=None, help="resample the map to this cell size (m)")
    src.add_argument("--family", default=None, metavar="KINDS",
                     help="collect over generated maps instead: comma list of rooms,clutter,maze")
    src.add_argument("--family-size", type=_size, default=None, metavar="LO:HI",
                     help="side of the generated maps in cells (default 16:44)")
    src.add_argument("--cell-size", type=float, default=None, help="cell size (m) of generated maps (default 2)")
    src.add_argument("--samples-per-map", type=int, default=None, help="samples per generated map (default 64)")
    p.add_argument("-n", "--samples", type=int, default=15300, help="number of samples (default 15300, as the paper)")
    p.add_argument("--out", required=True, help="output: FILE.npz (one file) or a folder of shards")
    lid = p.add_argument_group("LiDAR (LidarSpec)")
    lid.add_argument("--bins", type=int, default=720)
    lid.add_argument("--rays", type=int, default=None, help="rays per scan (default: one per bin)")
    lid.add_argument("--max-range", type=float, default=10.0)
    lid.add_argument("--min-range", type=float, default=0.0)
    lid.add_argument("--noise-std", type=float, default=0.0)
    lid.add_argument("--dropout", type=float, default=0.0)
    lid.add_argument("--angle-jitter", type=float, default=0.0)
    p.add_argument("--robot-radius", type=float, default=None,
                   help="robot radius (m) for pose sampling (default 0.2 cell: the env's; 2 m on paper-10x10)")
    p.add_argument("--pose-density", choices=("cell", "area"), default="cell",
                   help="cell: every feasible cell equally likely, as the env draws (default); "
                        "area: uniform over the clear area, as the paper's data were drawn")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--workers", type=int, default=None, help="processes (default: all cores)")
    p.add_argument("--chunk-size", type=int, default=None,
                   help="samples per shard/atomic write (default 1024; a multiple of --samples-per-map for families)")
    p.add_argument("--resume", action="store_true", help="continue an interrupted collection")
    p.add_argument("--overwrite", action="store_true",
                   help="replace an existing output (a .npz only once the new one is complete; in a "
                        "folder only a collection's own files are deleted)")
    p.add_argument("--compress", action="store_true", help="zip-compress the shards (smaller, slower)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def run(args: argparse.Namespace) -> int:
    from ..checks import check_int
    from ..data.collect import CollectConfig, MapFamily, collect
    from ..data.format import load_dataset
    from ..lidar import LidarSpec
    from ..maps import load_map

    spec = LidarSpec(bins=args.bins, rays=args.rays, max_range=args.max_range, min_range=args.min_range,
                     noise_std=args.noise_std, dropout=args.dropout, angle_jitter=args.angle_jitter)
    if args.family is not None and args.map is not None:
        raise ValueError("give either --map or --family, not both")
    if args.family is not None and args.map_cell_size is not None:
        raise ValueError("--map-cell-size resamples --map; generated maps take --cell-size")
    given = ["--" + k.replace("_", "-") for k in _FAMILY_ONLY if getattr(args, k) is not None]
    if args.family is None and given:
        raise ValueError(f"{', '.join(given)} {'apply' if len(given) > 1 else 'applies'} to generated maps "
                         "(--family); --map takes --map-cell-size to resample it")
    for k, default in _FAMILY_ONLY.items():
        if getattr(args, k) is None:
            setattr(args, k, default)
    check_int("--seed", args.seed, 0)   # numpy's own error does not say which number
    if args.chunk_size is not None and args.chunk_size < 1:   # `or` below took 0 for the default
        raise ValueError(f"--chunk-size must be >= 1 (or left out for the default), got {args.chunk_size}")
    if args.family is not None:
        if args.samples_per_map < 1:
            raise ValueError(f"--samples-per-map must be >= 1, got {args.samples_per_map}")
        fam = MapFamily(kinds=tuple(k.strip() for k in args.family.split(",") if k.strip()),
                        size=args.family_size, cell_size=args.cell_size)
        chunk = args.chunk_size or max(args.samples_per_map, (1024 // args.samples_per_map) * args.samples_per_map)
        cfg = CollectConfig(n=args.samples, lidar=spec.to_dict(), seed=args.seed, chunk_size=chunk,
                            family=fam.to_dict(), samples_per_map=args.samples_per_map,
                            robot_radius=args.robot_radius, pose_density=args.pose_density)
        what = f"map family {fam.to_dict()}"
    else:
        m = load_map(args.map or "paper-10x10", args.map_cell_size)
        cfg = CollectConfig(n=args.samples, lidar=spec.to_dict(), seed=args.seed,
                            chunk_size=args.chunk_size or 1024,
                            map={"name": m.name, "grid": m.grid.tolist(), "cell_size": m.cell_size,
                                 "origin": list(m.origin)},
                            robot_radius=args.robot_radius, pose_density=args.pose_density)
        what = f"map {m.name!r} {m.shape}, {m.cell_size} m cells"
    print(f"collecting {args.samples} samples on {what} -> {args.out}")
    path = collect(args.out, cfg, workers=args.workers, resume=args.resume, overwrite=args.overwrite,
                   compress=args.compress, progress=not args.no_progress, log=print)
    ds = load_dataset(path)
    empty = float((ds.scans < 0).all(axis=1).mean())
    print(f"{path}: {len(ds)} samples ({ds.n_maps} map(s), {empty:.1%} scans without any return)")
    return 0
