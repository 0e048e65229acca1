"""``beliefloc evaluate``: score localizers on a map under a protocol.

    beliefloc evaluate -l uniform -l "markov[mode=beam,headings=16]" --map paper-10x10 \\
        --protocol oneshot --n 2000 --seed 2024 --out runs/eval

Localizers are registry names, ``module:Class`` paths of user plugins, with keyword
arguments in brackets. Results go to the run folder as ``results.json`` (summaries and
per-step scores), ``results.md`` and figures; the table is printed. Each localizer's
result is saved as soon as it is done, and ``--resume`` skips those already saved.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

__all__ = ["add_arguments", "run"]


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("-l", "--localizer", action="append", required=True, metavar="SPEC",
                   help="localizer spec, repeatable: NAME, NAME[key=value,...] or module:Class[...]")
    p.add_argument("--map", default="paper-10x10", help="built-in map name or map file (default: paper-10x10)")
    p.add_argument("--cell-size", type=float, default=None, help="resample the map to this cell size (m)")
    p.add_argument("--threshold", type=float, default=0.0,
                   help="resampling: occupied fraction above which a coarse cell is a wall (default 0)")
    p.add_argument("--max-range", type=float, default=10.0, help="LiDAR max range in m (default 10)")
    p.add_argument("--bins", type=int, default=720, help="scan bins (default 720)")
    p.add_argument("--robot-radius", type=float, default=None, help="robot radius in m (default 0.2 cell)")
    p.add_argument("--protocol", choices=["oneshot", "trajectory", "dataset"], default="oneshot")
    p.add_argument("--n", type=int, default=500, help="number of poses / trajectory steps (default 500)")
    p.add_argument("--seed", type=int, default=2024, help="seed of the poses / trajectory (default 2024)")
    p.add_argument("--tracking", action="store_true",
                   help="trajectory protocol: pass odometry to the localizers (default: one-shot)")
    p.add_argument("--dataset", default=None, help="dataset protocol: a dataset or point-cloud file")
    p.add_argument("--figures", type=int, default=4, help="number of belief panels to draw (default 4)")
    p.add_argument("--out", default="runs/evaluate", help="run folder (default runs/evaluate)")
    p.add_argument("--resume", action="store_true", help="keep results already in the run folder")
    p.add_argument("--quiet", action="store_true", help="no progress bars")


def run(args: argparse.Namespace) -> int:
    import numpy as np

    from ..evaluation import (LocalizerRun, build_localizer, markdown_table, oneshot_episode,
                              run_localizer, summaries, trajectory_episode, write_results)
    from ..evaluation.figures import belief_panels, error_over_time
    from ..lidar import LidarSpec
    from ..maps import load_map

    if args.n < 1:
        raise ValueError(f"--n must be >= 1, got {args.n}")
    out = Path(args.out)
    # Build every localizer first: a typo fails before any time is spent.
    locs = [build_localizer(s) for s in args.localizer]
    spec = LidarSpec(bins=args.bins, max_range=args.max_range)
    env_kwargs = {} if args.robot_radius is None else {"robot_radius": args.robot_radius}
    if args.protocol == "dataset":
        if not args.dataset:
            raise ValueError("--protocol dataset needs --dataset FILE")
        from ..evaluation.external import load_episode

        m = load_map(args.map, args.cell_size, threshold=args.threshold)
        episode = load_episode(args.dataset, occupancy_map=m, spec=spec)
    else:
        m = load_map(args.map, args.cell_size, threshold=args.threshold)
        make = oneshot_episode if args.protocol == "oneshot" else trajectory_episode
        episode = make(m, n=args.n, seed=args.seed, lidar=spec, **env_kwargs)
    tracking = bool(args.tracking and args.protocol != "oneshot")

    meta = {"map": m.name, "map_shape": list(m.shape), "cell_size": m.cell_size, "lidar": spec.to_dict(),
            "protocol": args.protocol, "n": len(episode), "seed": args.seed, "tracking": tracking,
            "localizers": list(args.localizer)}
    runs: dict[str, LocalizerRun] = {}
    saved = out / "results.json"
    if args.resume and saved.exists():
        try:
            prev = json.loads(saved.read_text())
        except json.JSONDecodeError as exc:
            raise ValueError(f"{saved} is corrupt ({exc}); remove it or drop --resume") from None
        if prev.get("meta", {}).get("n") != len(episode) or prev["meta"].get("map") != m.name:
            raise ValueError(f"{saved} was made for another map/episode; use a new --out or drop --resume")
        runs = {k: LocalizerRun.from_json(v) for k, v in prev["results"].items()}
    n_fig = min(args.figures, len(episode))
    keep = [int(i) for i in np.linspace(0, len(episode) - 1, n_fig).round()] if n_fig else []
    kept: dict[str, LocalizerRun] = {}
    for label, loc in locs:
        if label in runs:
            print(f"{label}: kept from the previous run")
            continue
        r = run_localizer(loc, episode, label=label, tracking=tracking, keep=keep, progress=not args.quiet)
        runs[label] = kept[label] = r
        write_results(out, "results", runs, meta)  # partial results survive an interruption
    files = write_results(out, "results", runs, meta)
    if kept and keep:
        belief_panels(episode, kept, keep, out / "beliefs.png")
    if args.protocol != "oneshot":
        error_over_time(runs, out / "error_over_time.png",
                        title=f"{m.name}: {'tracking' if tracking else 'one-shot'} along a trajectory")
    print(f"{args.protocol} on {m.name} {m.shape}, {len(episode)} scans, seed {args.seed}"
          f"{', tracking' if tracking else ''}")
    print(markdown_table(summaries(runs)))
    print(f"results: {files['json'].resolve()}  (also results.md and figures in {out.resolve()})")
    return 0
