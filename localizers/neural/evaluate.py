"""One-shot evaluation of localizers on many *held-out generated maps*.

    python -m localizers.neural.evaluate --maps 120 --poses 20 --seed 777 \\
        -l uniform -l "markov[mode=beam]" -l "neural[checkpoint=general]" --out runs/heldout

Each map is drawn from a :class:`~beliefloc_gym.data.MapFamily` with its own seed, and
its poses come from ``GridLidarLoc-v0`` in teleport mode (the same harness as
``beliefloc evaluate``), so every localizer sees the same scans. ``--exclude DATASET``
checks that none of the evaluation maps occurs in a training dataset. ``--paper`` instead
scores the default localizers on the paper maps' held-out poses (:func:`paper_tables`).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from beliefloc_gym.atomic import atomic_write_json, atomic_write_text
from beliefloc_gym.progress import progress_bar

__all__ = ["evaluate_heldout", "paper_tables", "main"]


def evaluate_heldout(specs: list[str], *, n_maps: int = 120, poses: int = 20, seed: int = 777,
                     family: dict | None = None, exclude: str | None = None, progress: bool = True) -> dict:
    """Summaries of the localizers ``specs`` on ``n_maps`` maps of ``family`` with ``poses``
    one-shot poses each; ``exclude`` counts the maps that also occur in that dataset."""
    from beliefloc_gym.data import MapFamily, load_dataset
    from beliefloc_gym.evaluation import build_localizers, oneshot_episode, run_localizer

    for name, v in (("n_maps", n_maps), ("poses", poses)):
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 1:
            raise ValueError(f"{name} must be an integer >= 1 (a mean over no scores is NaN), got {v!r}")
    seed = _check_seed(seed)
    fam = MapFamily.from_dict(family) if family else MapFamily(size=(16, 44), cell_size=2.0)
    # Build every localizer before reading a (large) training dataset: a typo fails at once.
    locs = list(build_localizers(specs).items())      # per-label scores: two of one label were pooled
    seen: set[bytes] = set()
    if exclude:
        ds = load_dataset(exclude)
        seen = {g.tobytes() + bytes(str(g.shape), "ascii") for g in ds.grids}
    per: dict[str, dict[str, list[float]]] = {lab: {"cell_error": [], "top1": [], "log_likelihood": [],
                                                    "ms_per_update": []} for lab, _ in locs}
    rng = np.random.default_rng(seed)
    overlap = 0
    for i in progress_bar(range(n_maps), enabled=progress, desc="held-out maps", unit="map"):
        m = fam.sample(rng)
        if m.grid.tobytes() + bytes(str(m.grid.shape), "ascii") in seen:
            overlap += 1
        ep = oneshot_episode(m, n=poses, seed=seed * 100_000 + i)
        for lab, loc in locs:
            r = run_localizer(loc, ep, label=lab, progress=False)
            per[lab]["cell_error"] += r.cell_error.tolist()
            per[lab]["top1"] += r.top1.tolist()
            per[lab]["log_likelihood"] += r.log_likelihood.tolist()
            per[lab]["ms_per_update"].append(r.summary()["ms_per_update"])
    summary = {lab: {"n": len(v["cell_error"]), "mean_cell_error": float(np.mean(v["cell_error"])),
                     "top1": float(np.mean(v["top1"])), "mean_log_likelihood": float(np.mean(v["log_likelihood"])),
                     "ms_per_update": float(np.mean(v["ms_per_update"]))} for lab, v in per.items()}
    return {"meta": {"n_maps": n_maps, "poses_per_map": poses, "seed": seed, "family": fam.to_dict(),
                     "maps_also_in_training_data": overlap if exclude else None, "exclude": exclude},
            "summary": summary}


def _check_seed(seed: object) -> int:
    """numpy's own errors named no argument (``--paper --seed -1``: "expected non-negative
    integer"), and True was seed 1 (recorded as ``true`` in the results' meta)."""
    from beliefloc_gym.checks import check_int

    try:
        return check_int("seed", seed, 0)
    except TypeError as exc:
        raise ValueError(str(exc)) from None


PAPER_SPECS = {
    "paper-10x10": ["uniform", "markov[mode=beam]", "markov[mode=beam,headings=16]", "neural",
                    "neural[checkpoint=general]", "neural[checkpoint=general-wide]"],
    "paper-50x50": ["uniform", "markov[mode=beam]", "markov[mode=beam,headings=72]",
                    "neural[checkpoint=paper-50x50]", "neural[checkpoint=general]",
                    "neural[checkpoint=general-wide]"],
}


def paper_tables(specs: dict[str, list[str]] | None = None, n: int = 2000, seed: int = 2024,
                 progress: bool = True) -> dict:
    """One-shot on the held-out teleport poses of the paper maps (``oneshot_episode(map,
    n=2000, seed=2024)``, the Markov issue's protocol); returns summaries per map."""
    from beliefloc_gym.evaluation.studies import oneshot_study

    seed = _check_seed(seed)
    keys = ("n", "mean_cell_error", "top1", "mean_log_likelihood", "ms_per_update")
    out = {}
    for map_name, sp in (specs or PAPER_SPECS).items():
        _, rows = oneshot_study(sp, map=map_name, n=n, seed=seed, progress=progress)
        out[map_name] = {"meta": {"n": n, "seed": seed},
                         "summary": {lab: {k: r[k] for k in keys} for lab, r in rows.items()}}
    return out


def markdown(res: dict) -> str:
    rows = ["| localizer | n | mean cell error | top-1 | mean log-lik | ms/update |", "|---|---|---|---|---|---|"]
    for lab, s in res["summary"].items():
        rows.append(f"| {lab} | {s['n']} | {s['mean_cell_error']:.3f} | {s['top1']:.3f} | "
                    f"{s['mean_log_likelihood']:.3f} | {s['ms_per_update']:.3f} |")
    return "\n".join(rows)


def _positive_int(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        v = 0
    if v < 1:
        raise argparse.ArgumentTypeError(f"expected an integer >= 1, got {text!r}")
    return v


def main(argv: list[str] | None = None) -> int:
    """The command line; a bad argument or input is one line on stderr and exit code 2."""
    from beliefloc_gym.commands.collect import _size

    p = argparse.ArgumentParser(prog="python -m localizers.neural.evaluate", description=__doc__.split("\n\n")[0])
    p.add_argument("-l", "--localizer", action="append", default=None,
                   help="a localizer spec (repeatable); with --paper it replaces the default ones on both maps")
    p.add_argument("--paper", action="store_true",
                   help="instead: the paper maps' 2,000 held-out poses (seed 2024) with the default localizers")
    p.add_argument("--n", type=_positive_int, default=None, help="--paper: poses per map (default 2000)")
    p.add_argument("--maps", type=_positive_int, default=None, help="held-out maps (default 120)")
    p.add_argument("--poses", type=_positive_int, default=None, help="poses per held-out map (default 20)")
    p.add_argument("--seed", type=int, default=None, help="default 777 (held-out maps) / 2024 (--paper)")
    p.add_argument("--family-size", type=_size, default=None, metavar="LO:HI", help="map sizes (default 16:44)")
    p.add_argument("--cell-size", type=float, default=None, help="held-out maps' cell size, m (default 2)")
    p.add_argument("--exclude", default=None, help="training dataset whose maps must not be evaluated on")
    p.add_argument("--out", default=None, help="folder for results.json / results.md")
    p.add_argument("--threads", type=_positive_int, default=None)
    a = p.parse_args(argv)
    if not a.paper and not a.localizer:
        p.error("give -l/--localizer (repeatable) or --paper")
    # Options of the other mode were accepted and silently dropped.
    other = (("--n", a.n),) if not a.paper else (
        ("--maps", a.maps), ("--poses", a.poses), ("--family-size", a.family_size),
        ("--cell-size", a.cell_size), ("--exclude", a.exclude))
    given = [flag for flag, value in other if value is not None]
    if given:
        p.error(f"{', '.join(given)} {'apply' if len(given) > 1 else 'applies'} only "
                f"{'without' if a.paper else 'with'} --paper")
    try:
        return _run(a)
    except (ValueError, TypeError, ImportError, FileNotFoundError) as exc:
        # the same contract as the ``beliefloc`` commands (beliefloc_gym.cli)
        print(f"{p.prog}: error: {exc}", file=sys.stderr)
        return 2


def _run(a: argparse.Namespace) -> int:
    if a.threads:
        # for this run only: main() called from Python left the caller's torch on --threads
        from .localizer import torch_threads

        with torch_threads(a.threads):
            return _run_all(a)
    return _run_all(a)


def _run_all(a: argparse.Namespace) -> int:
    if a.paper:
        specs = None if a.localizer is None else {name: list(a.localizer) for name in PAPER_SPECS}
        res = paper_tables(specs, n=2000 if a.n is None else a.n, seed=2024 if a.seed is None else a.seed)
        text = "\n\n".join(f"### {k} (one-shot, {v['meta']['n']} poses, seed {v['meta']['seed']})\n\n" + markdown(v)
                           for k, v in res.items())
        print(text)
        if a.out:
            atomic_write_json(Path(a.out) / "paper.json", res, indent=1)
            atomic_write_text(Path(a.out) / "paper.md", text + "\n")
        return 0
    fam = {"kinds": ["rooms", "clutter", "maze"], "size": list(a.family_size or (16, 44)),
           "cell_size": 2.0 if a.cell_size is None else a.cell_size}
    res = evaluate_heldout(a.localizer, n_maps=a.maps or 120, poses=a.poses or 20,
                           seed=777 if a.seed is None else a.seed, family=fam, exclude=a.exclude)
    print(json.dumps(res["meta"]))
    print(markdown(res))
    if a.out:
        atomic_write_json(Path(a.out) / "results.json", res, indent=1)
        atomic_write_text(Path(a.out) / "results.md", markdown(res) + "\n")
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
