"""``beliefloc evaluate``: score localizers on a map under a protocol.

    beliefloc evaluate -l uniform -l "markov[mode=beam,headings=16]" --map paper-10x10 \\
        --protocol oneshot --n 2000 --seed 2024 --out runs/eval

Localizers are registry names, ``module:Class`` paths of user plugins, with keyword
arguments in brackets. Results go to the run folder as ``results.json`` (summaries and
per-step scores), ``results.md``, ``results_beliefs.npz`` (the beliefs the figure shows)
and figures; the table is printed. Each localizer's result is saved as soon as it is done.
A run folder that already holds results is refused unless ``--resume`` or ``--overwrite``
is given. ``--resume`` keeps those already saved, and draws them too, when every setting of
the run matches (it refuses otherwise); a kept localizer whose saved beliefs miss a pose of
the figure (another ``--figures``) is run again. ``--overwrite`` removes the earlier run's
results and figures first.
"""

from __future__ import annotations

import argparse
from pathlib import Path

__all__ = ["add_arguments", "run"]


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("-l", "--localizer", action="append", required=True, metavar="SPEC",
                   help="localizer spec, repeatable: NAME, NAME[key=value,...] or module:Class[...]")
    p.add_argument("--map", default="paper-10x10", help="built-in map name or map file (default: paper-10x10)")
    p.add_argument("--cell-size", type=float, default=None, help="resample the map to this cell size (m)")
    p.add_argument("--threshold", type=float, default=None,
                   help="with --cell-size: occupied fraction above which a coarse cell is a wall (default 0)")
    p.add_argument("--max-range", type=float, default=10.0, help="LiDAR max range in m (default 10)")
    p.add_argument("--bins", type=int, default=720, help="scan bins (default 720)")
    p.add_argument("--robot-radius", type=float, default=None, help="robot radius in m (default 0.2 cell)")
    p.add_argument("--protocol", choices=["oneshot", "trajectory", "dataset"], default="oneshot")
    # None = not given: a dataset has its own poses, so a given --n or --seed is refused there.
    p.add_argument("--n", type=int, default=None, help="number of poses / trajectory steps (default 500)")
    p.add_argument("--seed", type=int, default=None, help="seed of the poses / trajectory (default 2024)")
    p.add_argument("--tracking", action="store_true",
                   help="trajectory or dataset protocol: pass odometry to the localizers (default: one-shot)")
    p.add_argument("--dataset", default=None, help="dataset protocol: a dataset or point-cloud file")
    p.add_argument("--figures", type=int, default=4, help="number of belief panels to draw (default 4)")
    p.add_argument("--out", default="runs/evaluate", help="run folder (default runs/evaluate)")
    p.add_argument("--resume", action="store_true",
                   help="keep results already in the run folder (made with the same settings)")
    p.add_argument("--overwrite", action="store_true",
                   help="replace the results of an earlier run in the run folder (refused without it "
                        "or --resume)")
    p.add_argument("--quiet", action="store_true", help="no progress bars")


def run(args: argparse.Namespace) -> int:
    import numpy as np

    from ..evaluation import (LocalizerRun, build_localizers, markdown_table, oneshot_episode,
                              run_localizer, summaries, trajectory_episode)
    from ..evaluation.figures import belief_panels, error_over_time
    from ..lidar import LidarSpec
    from ..maps import load_map
    from ._runs import (covers, episode_fingerprint, load_runs, meta_changes, remove_runs, save_runs,
                        source_sha256)

    _check(args)
    out = Path(args.out)
    # Build every localizer first: a typo fails before any time is spent.
    locs = list(build_localizers(args.localizer).items())
    spec = LidarSpec(bins=args.bins, max_range=args.max_range)
    env_kwargs = {} if args.robot_radius is None else {"robot_radius": args.robot_radius}
    m = load_map(args.map, args.cell_size, threshold=0.0 if args.threshold is None else args.threshold)
    if args.protocol == "dataset":
        from ..evaluation.external import load_episode

        episode = load_episode(args.dataset, occupancy_map=m, spec=spec)
    else:
        make = oneshot_episode if args.protocol == "oneshot" else trajectory_episode
        episode = make(m, n=args.n, seed=args.seed, lidar=spec, **env_kwargs)
    tracking = bool(args.tracking)
    if tracking and args.protocol == "dataset" and len(episode) > 1 and not np.any(episode.odometry):
        raise ValueError(f"{args.dataset} has no odometry (independent poses, as `beliefloc collect` makes): "
                         "--tracking needs a trajectory")
    seed = None if args.protocol == "dataset" else args.seed  # a dataset's poses are not drawn

    if episode.spec != spec:
        print(f"using the dataset's LiDAR {episode.spec.to_dict()} (--bins and --max-range apply to "
              "point-cloud files)")
    # --resume keeps results only if everything they depend on matches (episode_fingerprint).
    meta = {**episode_fingerprint(episode),
            "protocol": args.protocol, "n": len(episode), "seed": seed, "tracking": tracking,
            "episode": episode.meta, "localizers": []}
    runs: dict[str, LocalizerRun] = {}
    saved = out / "results.json"
    if not (args.resume or args.overwrite) and saved.exists():
        # as train and collect do: an earlier run's results are not replaced without a word
        # (checked once the arguments and the data have been, so their errors come first)
        raise ValueError(f"{saved} holds the results of an earlier run; pass --resume to keep them (and "
                         "add localizers) or --overwrite to replace them, or choose another --out")
    if args.overwrite:
        remove_runs(out, "results")
        # a figure this run does not draw (one-shot after a trajectory, --figures 0) must not stay
        for figure in ("beliefs.png", "error_over_time.png"):
            (out / figure).unlink(missing_ok=True)
    stored = None
    if args.resume:
        try:
            stored = load_runs(out, "results")
        except ValueError as exc:
            raise ValueError(f"{exc}; remove it or drop --resume") from None
    sources = {label: source_sha256(loc) for label, loc in locs}
    stored_sources: dict[str, str | None] = {}
    if stored is not None:
        stored_sources = dict(stored[0].get("sources", {}))
        # Results saved before the episode hash was recorded are compared on the rest.
        legacy = () if "episode_sha256" in stored[0] else ("episode_sha256",)
        changed = meta_changes(stored[0], meta, ignore=("localizers", "sources", *legacy))
        if changed:
            raise ValueError(f"{saved} was made with other settings (differs in: {', '.join(changed)}); "
                             "use a new --out or drop --resume")
        runs = stored[1]
    n_fig = min(args.figures, len(episode))
    keep = [int(i) for i in np.linspace(0, len(episode) - 1, n_fig).round()] if n_fig else []

    def save() -> dict[str, Path]:
        meta["localizers"] = list(runs)  # what the results hold, kept ones included
        meta["sources"] = {label: sources.get(label, stored_sources.get(label)) for label in runs}
        return save_runs(out, "results", runs, meta)

    for label, loc in locs:
        if label in runs:
            if stored_sources.get(label) != sources[label]:
                print(f"{label}: run again: its checkpoint file changed since the saved run")
            elif covers(runs[label], keep):
                print(f"{label}: kept from the previous run")
                continue
            else:
                print(f"{label}: run again: its saved beliefs miss poses of the figure")
        runs[label] = run_localizer(loc, episode, label=label, tracking=tracking, keep=keep,
                                    progress=not args.quiet)
        save()  # partial results survive an interruption
    files = save()
    if keep:
        drawn = {label: r for label, r in runs.items() if covers(r, keep)}
        if len(drawn) < len(runs):
            print(f"beliefs.png leaves out {', '.join(sorted(set(runs) - set(drawn)))}: saved without "
                  "the beliefs of these poses (pass them with -l to run them again)")
        if drawn:
            belief_panels(episode, drawn, keep, out / "beliefs.png")
    if args.protocol != "oneshot":
        error_over_time(runs, out / "error_over_time.png",
                        title=f"{m.name}: {'tracking' if tracking else 'one-shot'} along a trajectory")
    print(f"{args.protocol} on {m.name} {m.shape}, {len(episode)} scans"
          f"{'' if seed is None else f', seed {seed}'}{', tracking' if tracking else ''}")
    print(markdown_table(summaries(runs)))
    print(f"results: {files['json'].resolve()}  (also results.md and figures in {out.resolve()})")
    return 0


def _check(args: argparse.Namespace) -> None:
    """Reject values and combinations that would fail late or be silently ignored."""
    if args.resume and args.overwrite:
        raise ValueError("--resume keeps the run folder's results and --overwrite replaces them: give one")
    if args.protocol == "dataset":
        given = [flag for flag, v in (("--n", args.n), ("--seed", args.seed), ("--robot-radius", args.robot_radius))
                 if v is not None]
        if given:
            raise ValueError(f"{' and '.join(given)} {'apply' if len(given) > 1 else 'applies'} to drawn poses; "
                             "--protocol dataset scores every sample of the dataset")
    args.n = 500 if args.n is None else args.n
    args.seed = 2024 if args.seed is None else args.seed
    if args.n < 1:
        raise ValueError(f"--n must be >= 1, got {args.n}")
    if args.figures < 0:
        raise ValueError(f"--figures (number of belief panels) must be >= 0, got {args.figures}")
    if args.threshold is not None and args.cell_size is None:
        raise ValueError("--threshold applies only when resampling the map: give --cell-size too")
    if args.tracking and args.protocol == "oneshot":
        raise ValueError("--tracking needs --protocol trajectory or dataset: one-shot poses have no odometry")
    if args.protocol == "dataset" and not args.dataset:
        raise ValueError("--protocol dataset needs --dataset FILE")
    if args.dataset and args.protocol != "dataset":
        raise ValueError(f"--dataset is read only with --protocol dataset (got --protocol {args.protocol})")
