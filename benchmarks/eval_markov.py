"""Accuracy of the Markov localizer (issue 3): one-shot tables, dense reference, tracking.

    python benchmarks/eval_markov.py oneshot              # 3 maps, 2,000 poses each (~11 min)
    python benchmarks/eval_markov.py dense                # paper-10x10 dense reference (~40 min)
    python benchmarks/eval_markov.py tracking             # 200 episodes per map (~2.5 h; resumes)
    python benchmarks/eval_markov.py all --out DIR        # everything
    python benchmarks/eval_markov.py bounds               # add the exact-twin bounds to tracking.json
    python benchmarks/eval_markov.py replot               # redraw tracking.md and figures from the JSON
    python benchmarks/eval_markov.py variants             # filter variants vs the default (~25-35 min)
    python benchmarks/eval_markov.py oneshot --n 200      # quick look

Results (JSON + Markdown + PNG) go to ``--out`` (default ``benchmarks/results/markov``).
The held-out poses are ``oneshot_episode(map, n=2000, seed=2024)`` (see
:mod:`beliefloc_gym.evaluation.studies`); the parameters of the beam model's defaults were
chosen on seed 7, never on these.
"""

from __future__ import annotations

import argparse
import functools
import json
import math
from pathlib import Path
from typing import Any

import numpy as np

import localizers
from beliefloc_gym import LidarSpec, builtin_map
from beliefloc_gym.evaluation import oneshot_episode
from localizers.markov import MarkovLocalizer
from localizers.markov.beam import BeamModel, auto_sigma
from beliefloc_gym.atomic import atomic_write_text
from beliefloc_gym.evaluation.studies import (BOUNDS, TRACKING_SEED0, TrackingResult, bounds_result, oneshot_study,
                                        plot_tracking, tracking_phases, tracking_study)

SEED = 2024
COLUMNS = ("mean_cell_error", "median_cell_error", "top1", "top5", "mean_log_likelihood", "ms_per_update",
           "ms_nonempty", "terms")


def lse_arena():
    """The real ROS map coarsened to 0.25 m cells (any occupied source cell -> occupied)."""
    return builtin_map("lse-arena").resample(0.25)


MAPS: dict[str, tuple[Any, LidarSpec]] = {
    "paper-10x10": ("paper-10x10", LidarSpec()),
    "paper-50x50": ("paper-50x50", LidarSpec()),
    "lse-arena@0.25": (None, LidarSpec(max_range=3.0)),      # map built lazily
}


def oneshot_localizers(name: str) -> dict[str, Any]:
    plain = dict(heading_samples=1, subcell=1, beams=None)    # K headings, cell centres, all beams
    locs: dict[str, Any] = {
        "uniform": localizers.make("uniform"),
        "paper": MarkovLocalizer("paper"),
        "paper (original binning)": MarkovLocalizer("paper", original_binning=True),
    }
    for K in (8, 16, 36, 72):
        locs[f"beam K={K}, plain"] = MarkovLocalizer("beam", headings=K, **plain)
    for K in (8, 16, 36, 48, 72):
        locs[f"beam K={K}" + (" (default)" if K == 48 else "")] = MarkovLocalizer("beam", headings=K)
    return locs


def dense_reference(beam_weight: float | None = 0.1, subcell: int = 6, headings: int = 72,
                    heading_samples: int = 5) -> MarkovLocalizer:
    """The same beam model on a fine lattice: ``subcell``² points per cell × ``headings *
    heading_samples`` headings (360 = 1°) × all 720 beams; ``beam_weight`` 0.1 = the default's
    72 effective beams."""
    return MarkovLocalizer("beam", headings=headings, heading_samples=heading_samples, subcell=subcell,
                           beams=None, beam_weight=beam_weight)


def _table(rows: dict[str, dict[str, float]], title: str) -> str:
    head = "| localizer | mean cell err | median | top-1 | top-5 | mean log-lik | ms/update | ms (scans with returns) | look-ups/update |"
    out = [f"### {title}", "", head, "|" + "---|" * 9]
    for label, r in rows.items():
        terms = r.get("terms")
        out.append(f"| {label} | {r['mean_cell_error']:.3f} | {r['median_cell_error']:.2f} | {r['top1']:.3f} | "
                   f"{r['top5']:.3f} | {r['mean_log_likelihood']:.3f} | {r['ms_per_update']:.2f} | "
                   f"{r['ms_nonempty']:.2f} | {'' if terms is None else f'{terms / 1e6:.1f} M'} |")
    return "\n".join(out) + "\n"


def _save(out: Path, name: str, data: dict, md: str, echo: bool = True) -> None:
    atomic_write_text(out / f"{name}.json", json.dumps(data, indent=1, default=float))
    atomic_write_text(out / f"{name}.md", md)
    if echo:
        print(md, flush=True)


def run_oneshot(out: Path, n: int, maps: list[str]) -> None:
    for name in maps:
        src, spec = MAPS[name]
        m = lse_arena() if src is None else builtin_map(src)
        ep = oneshot_episode(m, n=n, seed=SEED, lidar=spec)
        empty = float(np.mean(np.all(ep.scans < 0, axis=1)))
        _, rows = oneshot_study(oneshot_localizers(name), episode=ep, progress=True)
        md = _table(rows, f"One-shot, {name} ({m.shape[0]}x{m.shape[1]} cells of {m.cell_size} m, "
                          f"max range {spec.max_range} m), {n} poses, seed {SEED}; "
                          f"{100 * empty:.0f} % of scans have no return")
        _save(out, f"oneshot_{name}", {"map": name, "n": n, "seed": SEED, "empty_fraction": empty, "rows": rows}, md)


def run_dense(out: Path, n: int, n_fine: int) -> None:
    ep = oneshot_episode("paper-10x10", n=n, seed=SEED)
    locs = {
        "uniform": localizers.make("uniform"),
        "paper": MarkovLocalizer("paper"),
        "beam K=8": MarkovLocalizer("beam", headings=8),
        "beam K=48 (default)": MarkovLocalizer("beam"),
        "dense 6x6 pts x 360 headings, 720 beams, weight 0.1": dense_reference(0.1),
        "dense 6x6 x 360, weight 1 (untempered)": dense_reference(1.0),
    }
    _, rows = oneshot_study(locs, episode=ep, progress=True)
    md = _table(rows, f"paper-10x10 against the dense reference, {n} poses, seed {SEED}")
    data: dict[str, Any] = {"n": n, "rows": rows}
    if n_fine > 0:
        # Convergence of the reference: a finer lattice on the first n_fine poses.
        sub = oneshot_episode("paper-10x10", n=n_fine, seed=SEED)
        fine = {
            "beam K=48 (default)": MarkovLocalizer("beam"),
            "dense 6x6 x 360, weight 0.1": dense_reference(0.1),
            "dense 8x8 x 720, weight 0.1": dense_reference(0.1, subcell=8, headings=144, heading_samples=5),
        }
        _, rows_fine = oneshot_study(fine, episode=sub, progress=True)
        md += "\n" + _table(rows_fine, f"Convergence of the dense reference: first {n_fine} of the same poses")
        data["fine"] = {"n": n_fine, "rows": rows_fine}
    _save(out, "dense_paper-10x10", data, md)


# map label -> (map, LidarSpec or None for the default, steps, kidnap_at)
TRACKING = {
    "paper-10x10": ("paper-10x10", None, 80, 40),
    "paper-50x50": ("paper-50x50", None, 60, 30),
    # The same map with a 30 m LiDAR: shows what the 10 m range, not the filter, limits.
    "paper-50x50, 30 m LiDAR": ("paper-50x50", LidarSpec(max_range=30.0), 60, 30),
}


def tracking_configs(name: str, episodes: int) -> list[tuple[str, Any, int]]:
    """(label, localizer factory, episodes) of the tracking runs on map ``name`` (of
    :data:`TRACKING`)."""
    src, spec, _, _ = TRACKING[name]
    # paper mode is slow to converge and not the point here
    configs = [("beam K=48 (default)", lambda: MarkovLocalizer("beam"), episodes)]
    if spec is None:
        configs += [("beam K=72", lambda: MarkovLocalizer("beam", headings=72), episodes),
                    # integrates each 7.5 deg heading state over 5 samples (1.5 deg apart)
                    ("beam K=48, 5 heading samples per state", lambda: MarkovLocalizer("beam", heading_samples=5), episodes),
                    # a lattice twice as fine per axis (4x the points; 12 per 10 m cell, 4 per 2 m cell)
                    ("beam K=48, twice the points per cell axis",
                     lambda: MarkovLocalizer("beam", subcell=2 * default_beam_model(src).lattice.n), episodes),
                    ("paper", lambda: MarkovLocalizer("paper"), max(1, episodes // 4))]
    return configs


def run_tracking(out: Path, episodes: int, maps: list[str], only: list[str] | None = None,
                 fresh: bool = False) -> None:
    """Tracking tables and curves (``tracking.json``/``.md`` and figures in ``out``), saved
    after every localizer's run. Runs already stored in ``out`` are kept and not run again,
    so an interrupted run resumes (``fresh``: start over); a stored run over another number
    of episodes or scans is refused rather than overwritten. ``only``: localizer labels to run
    (default: all). The twin bounds come from the first run's episodes (the
    default's, all ``episodes`` of them, unless ``only`` leaves it out)."""
    unknown = sorted(set(maps) - set(TRACKING))
    if unknown:
        raise SystemExit(f"unknown tracking map(s) {', '.join(map(repr, unknown))}; expected some of "
                         f"{', '.join(map(repr, TRACKING))}")
    labels = {label for name in maps for label, _, _ in tracking_configs(name, 1)}
    missing = sorted(set(only or ()) - labels)
    if missing:        # a mistyped label ran nothing, silently
        raise SystemExit(f"--only: no tracking run labelled {', '.join(map(repr, missing))} on "
                         f"{', '.join(map(repr, maps))}; expected some of {', '.join(map(repr, sorted(labels)))}")
    path = out / "tracking.json"
    data: dict[str, Any] = {} if fresh or not path.exists() else json.loads(path.read_text())
    for name in maps:
        src, spec, steps, kidnap = TRACKING[name]
        configs = tracking_configs(name, episodes)
        for label, make, eps_ in configs:
            key = f"{name}/{label}"
            if only and label not in only:
                continue
            if key in data:
                far = data[key]["far"]
                # scans too: a run of another TRACKING length was kept and scored on this one's phases
                if (len(far), len(far[0])) != (eps_, steps):
                    raise SystemExit(f"{path} holds {len(far)} episodes of {len(far[0])} scans of {key!r}, this run "
                                     f"asks for {eps_} of {steps}: pass another --out, or --fresh to replace the "
                                     "stored runs")
                print(f"{key}: stored in {path}, kept", flush=True)
                continue
            # The bounds depend only on the episodes: the first run's serve them all (a
            # later run over more episodes, the default after `--only paper`, replaces them).
            stored = data.get(f"{name}/twins")
            first = stored is None or len(stored["twins"]["start"]) < eps_
            res = tracking_study(make, src, episodes=eps_, steps=steps, kidnap_at=kidnap, label=label,
                                 lidar=spec, progress=True, bounds=first)
            data[key] = {"summary": res.summary(), "far": res.far.tolist()}
            if first:
                data[f"{name}/ceiling"] = {ph: v.tolist() for ph, v in res.first_return.items()}
                data[f"{name}/twins"] = {kind: {ph: v.tolist() for ph, v in per.items()}
                                         for kind, per in res.twins.items()}
            render_tracking(out, data)
            print(name, label, {k: round(v, 3) for k, v in data[key]["summary"].items() if "within_10" in k},
                  flush=True)


def run_bounds(out: Path) -> None:
    """Add the exact-twin bounds to an existing ``tracking.json`` without re-running the
    localizers: the episodes are rebuilt from their seeds (checked against the stored
    first returns), then the tables and figures are redrawn."""
    from beliefloc_gym.evaluation import trajectory_episode
    from beliefloc_gym.evaluation.studies import first_returns, twin_ratios

    data = json.loads((out / "tracking.json").read_text())
    for name in [k.split("/", 1)[0] for k in data if k.endswith("/ceiling")]:
        src, spec, steps, kidnap = TRACKING[name]
        phases = tracking_phases(steps, kidnap)
        stored = data[f"{name}/ceiling"]
        twins: dict[str, dict[str, list]] = {}
        for e in range(len(next(iter(stored.values())))):
            ep = trajectory_episode(src, n=steps, seed=TRACKING_SEED0 + e, lidar=spec, kidnap_at=kidnap)
            for ph, f in first_returns(ep.scans, phases).items():
                if f != float(stored[ph][e]):
                    raise RuntimeError(f"{name} episode {e}: rebuilt episode differs from the stored one "
                                       f"(first return {f} vs {stored[ph][e]}); re-run `tracking` instead")
            for kind, per in twin_ratios(ep, phases).items():
                for ph, r in per.items():
                    twins.setdefault(kind, {}).setdefault(ph, []).append(r.tolist())
        data[f"{name}/twins"] = twins
        print(name, "twin bounds for", len(twins["twins"]["start"]), "episodes", flush=True)
        render_tracking(out, data)


def _result(data: dict[str, Any], key: str) -> TrackingResult:
    name, label = key.split("/", 1)
    _, _, steps, kidnap = TRACKING[name]
    val = data[key]
    far = np.array(val["far"])
    n = far.shape[0]         # a run over fewer episodes (paper mode) ran the first n of them
    first = data.get(f"{name}/ceiling")
    twins = data.get(f"{name}/twins")
    return TrackingResult.from_far(
        label, far, tracking_phases(steps, kidnap), val["summary"]["ms_per_step"],
        first_return=None if first is None else {ph: np.asarray(v[:n], dtype=float) for ph, v in first.items()},
        twins=None if twins is None else {k: {ph: np.asarray(v[:n], dtype=float) for ph, v in per.items()}
                                          for k, per in twins.items()})


def _lag_table(by_map: dict[str, list[TrackingResult]], n: int = 10) -> list[str]:
    """Markdown: each beam filter against a localizer that keeps exact ties and is otherwise
    perfect (:meth:`TrackingResult.lag_behind_tie_keeper`), start phase."""
    md = [f"### The filters against a tie-keeping localizer, episode by episode (start phase, within {n} scans)", "",
          "| map | localizer | episodes | tie-keeper localized | filter localized | both | filter only "
          "(broke a tie) | lag in scans, median / 90th pct | tie-keeper localized in the phase, filter never | "
          "tie-keeper only: filter within a cell / farther |",
          "|" + "---|" * 10]
    for name, results in by_map.items():
        for res in results:
            lag = res.lag_behind_tie_keeper(n)
            if lag is None:
                continue
            md.append(f"| {name} | {res.label} | {res.far.shape[0]} | {lag['tie_within']:.3f} | "
                      f"{lag['own_within']:.3f} | {lag['both_within']:.3f} | {lag['own_only_within']:.3f} | "
                      f"{lag['lag_median']:.0f} / {lag['lag_p90']:.0f} | "
                      f"{lag['tie_never_localized']} of {lag['tie_in_phase']} | "
                      f"{lag['missed_near']} / {lag['missed_far']} |")
    md += ["", "The tie-keeper: a localizer whose belief is uniform over the episode's exact twins (it keeps "
           "every exact tie and is otherwise perfect), scored by the filters' rule: its argmax is the cell "
           "holding the most twins, a tie counted at the farthest tied cell (the reference line "
           "of the table above). The lag is over the episodes both localize in the phase. \"Tie-keeper "
           "only\" counts the episodes the tie-keeper is localized in within the scans and the filter is not: "
           "\"within a cell\" if the filter's argmax stayed within one cell of the true cell from the "
           "tie-keeper's scan on (it had the neighbouring cell: where in the block, not which twin), "
           "\"farther\" if it strayed. Exact twins "
           "are bit-identical views only: where views differ a little (a straight wall seen along its "
           "length, walls just inside or just beyond max range) a filter on a lattice can still be misled, "
           "so the tie-keeping localizer is a reference, not a bound."]
    return md


def render_tracking(out: Path, data: dict[str, Any]) -> None:
    """``tracking.md`` and the figures from the tracking ``data``, saved as JSON with every
    stored run's summary recomputed from its episodes and the map's twins (so each has the
    bound columns, whichever run computed the twins)."""
    md = ["### Tracking (random_walk, odometry noise = env default; silent kidnapping mid-episode)", "",
          "| map | localizer | episodes | phase | median scans (converged) | within 5 | within 10 | "
          "within 20 | strict within 10 | strict within 20 | argmax exact, last 5 scans | ms/step |",
          "|" + "---|" * 12]
    by_map: dict[str, list[TrackingResult]] = {}
    for key, val in data.items():
        if "far" in val:
            res = _result(data, key)
            val["summary"] = res.summary()
            by_map.setdefault(key.split("/", 1)[0], []).append(res)
    for name, results in by_map.items():
        for res in results:
            summ = data[f"{name}/{res.label}"]["summary"]
            for phase in res.phases:
                md.append(f"| {name} | {res.label} | {res.far.shape[0]} | {phase} | "
                          f"{summ[f'{phase}_converged_median']:.0f} | {summ[f'{phase}_converged_within_5']:.3f} | "
                          f"{summ[f'{phase}_converged_within_10']:.3f} | {summ[f'{phase}_converged_within_20']:.3f} | "
                          f"{summ[f'{phase}_strict_within_10']:.3f} | {summ[f'{phase}_strict_within_20']:.3f} | "
                          f"{summ[f'{phase}_argmax_accuracy_last5']:.3f} | {res.ms_per_step:.1f} |")
        ref = bounds_result(results)     # not results[0]: a paper run stored first has 1/4 of the episodes
        for phase in ref.phases:
            lines = {legend: ref.bound(phase, kind) for kind, legend in BOUNDS.items()}
            lines.update(ref.references(phase))
            for legend, c in lines.items():
                if c is not None:
                    cells = " | ".join(f"{c[min(n, c.size) - 1]:.3f}" for n in (5, 10, 20))
                    md.append(f"| {name} | *{legend}* | {ref.far.shape[0]} | {phase} | | {cells} | | | | |")
        plot_tracking(results, str(out / f"tracking_{_slug(name)}.png"), title=name)
    md += ["", *_lag_table(by_map)]
    episodes = " / ".join(str(n) for n in sorted({bounds_result(rs).far.shape[0] for rs in by_map.values()}))
    md += ["", "The bounds (`beliefloc_gym.evaluation.twins`; "
           f"means over the {episodes} episodes, standard error 0.031 at most; they bound the expected share of "
           "episodes, not the share in one sample): \"for local models\" — poses that a quarter turn plus a "
           "whole-cell shift of the map maps onto each other and that get bit-identical scans, and the same "
           "odometry under every rule of the walk that looks no farther than one step, so a localizer whose "
           "models look no farther (every filter here) cannot tell them apart and at most the share of them "
           "that one 3 x 3 block of cells holds can be localized; \"for any localizer\" — twins that also make "
           "the same escape choice wherever the walk could be blocked (the walk's steering rule looks beyond "
           "the sensor's range, so a localizer that models it can tell the other twins apart by their "
           "odometry). Not strict, for reading the curves: \"a localizer "
           "keeping exact ties\" (start phase) — the share of episodes the tie-keeper of the table above is localized in "
           "within n scans; a filter's cell mass also integrates "
           "nearby poses, which can break a tie; \"a return seen\" — the share with a "
           "return by then (a run of empty scans also tells where the robot is not)."]
    _save(out, "tracking", data, "\n".join(md) + "\n", echo=False)


@functools.lru_cache(maxsize=None)
@functools.lru_cache(maxsize=None)     # tracking builds its localizers once per episode
def default_beam_model(name: str) -> BeamModel:
    """The default beam model on built-in map ``name`` with the default LiDAR: the variants
    and the tracking rows derive their settings (lattice, sigma) from it."""
    loc = MarkovLocalizer("beam")
    loc.reset(builtin_map(name), LidarSpec())
    assert isinstance(loc.model, BeamModel)
    return loc.model


def tracking_variants() -> dict[str, Any]:
    """Label -> function (map name -> MarkovLocalizer kwargs) of the filter variants that
    :func:`run_variants` compares with the default."""
    from dataclasses import asdict

    from beliefloc_gym import OdometryNoise

    def default_sigma(name: str) -> float:
        return default_beam_model(name).sigma

    def range_grown_sigma(name: str) -> dict[str, float]:
        # auto_sigma's heading term taken at each beam's expected range instead of at a
        # quarter of the max range: sigma(zhat)^2 = sigma(0)^2 + (zhat * step / sqrt(12))^2
        model = default_beam_model(name)
        step = 2.0 * math.pi / (model.K * model.J)
        return dict(sigma=auto_sigma(model.lattice.spacing, 0.0, model.spec.max_range, model.spec.noise_std),
                    sigma_slope=step / math.sqrt(12.0))

    return {
        "beam K=48 (default)": lambda name: {},
        "K=72, twice the points per cell axis": lambda name: dict(
            headings=72, subcell=2 * default_beam_model(name).lattice.n),
        "the simulator's own odometry noise": lambda name: dict(motion=asdict(OdometryNoise())),
        "range sigma halved": lambda name: dict(sigma=0.5 * default_sigma(name)),
        "range sigma x1.5": lambda name: dict(sigma=1.5 * default_sigma(name)),
        "range sigma growing with the expected range": range_grown_sigma,
        "120 beams (twice the default)": lambda name: dict(beams=120),
        "robust: p_rand 0.2, beam weight 0.4": lambda name: dict(p_rand=0.2, beam_weight=0.4),
    }


VARIANT_EPISODES = {"paper-10x10": 100, "paper-50x50": 40}


def run_variants(out: Path, scale: float = 1.0) -> None:
    """Start-phase tracking (20 scans, no kidnapping) of the filter variants on the first
    episodes of the tracking study, against the tie-keeping localizer's line of the same
    episodes; ``variants.md``/``.json`` in ``out``."""
    steps = 20
    md = ["### Filter variants, tracking from the start (20 scans, first episodes of the tracking study)", "",
          "| map | variant | episodes | within 5 | within 10 | within 20 | ms/step |", "|" + "---|" * 7]
    data: dict[str, Any] = {}
    for name, n in VARIANT_EPISODES.items():
        n = max(1, int(round(n * scale)))
        ref = None
        for label, kwargs in tracking_variants().items():
            kw = kwargs(name)
            res = tracking_study(lambda: MarkovLocalizer("beam", **kw), name, episodes=n, steps=steps,
                                 kidnap_at=None, label=label, progress=True, bounds=ref is None)
            ref = ref or res
            c = res.curve("start")
            data[f"{name}/{label}"] = {"kwargs": {k: str(v) for k, v in kw.items()}, "curve": c.tolist(),
                                       "ms_per_step": res.ms_per_step}
            md.append(f"| {name} | {label} | {n} | {c[4]:.3f} | {c[9]:.3f} | {c[19]:.3f} | {res.ms_per_step:.1f} |")
            print(md[-1], flush=True)
        for legend, c in {BOUNDS["twins"]: ref.bound("start", "twins"), **ref.references("start")}.items():
            md.append(f"| {name} | *{legend}* | {n} | {c[4]:.3f} | {c[9]:.3f} | {c[19]:.3f} | |")
        _save(out, "variants", data, "\n".join(md) + "\n", echo=False)
    print("\n".join(md))


def _slug(name: str) -> str:
    return name.replace(", ", "_").replace(" ", "")


def replot(out: Path) -> None:
    """Redraw the tracking tables and figures from ``tracking.json`` (no re-running)."""
    render_tracking(out, json.loads((out / "tracking.json").read_text()))


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("what", choices=["oneshot", "dense", "tracking", "all", "replot", "bounds", "variants"])
    ap.add_argument("--out", default="benchmarks/results/markov")
    ap.add_argument("--n", type=int, default=2000, help="one-shot poses")
    ap.add_argument("--n-fine", type=int, default=200, help="poses for the finer dense check (0: skip)")
    ap.add_argument("--episodes", type=int, default=200)
    ap.add_argument("--maps", nargs="*", default=None)
    ap.add_argument("--only", nargs="*", default=None, help="tracking: localizer labels to run")
    ap.add_argument("--fresh", action="store_true",
                    help="tracking: replace the runs stored in --out instead of resuming")
    ap.add_argument("--scale", type=float, default=1.0, help="variants: fraction of the episodes to run")
    args = ap.parse_args(argv)
    # Checked before any study starts: `all` ran the one-shot and dense studies (~50 min)
    # before a bad value stopped it with a KeyError or ZeroDivisionError.
    if args.episodes < 1:
        ap.error(f"--episodes must be an integer >= 1, got {args.episodes}")
    if not (math.isfinite(args.scale) and args.scale > 0):
        ap.error(f"--scale must be a fraction > 0, got {args.scale}")
    for study, what, known in (("one-shot", ("oneshot", "all"), MAPS), ("tracking", ("tracking", "all"), TRACKING)):
        unknown = [m for m in args.maps or () if m not in known]
        if args.what in what and unknown:
            ap.error(f"--maps: no {study} map {', '.join(map(repr, unknown))}; expected some of "
                     f"{', '.join(map(repr, known))}")
    out = Path(args.out)
    if args.what == "replot":
        replot(out)
    if args.what == "bounds":
        run_bounds(out)
    if args.what == "variants":
        run_variants(out, args.scale)
    if args.what in ("oneshot", "all"):
        run_oneshot(out, args.n, args.maps or list(MAPS))
    if args.what in ("dense", "all"):
        run_dense(out, args.n, args.n_fine)
    if args.what in ("tracking", "all"):
        run_tracking(out, args.episodes, args.maps or list(TRACKING), args.only, args.fresh)


if __name__ == "__main__":
    main()
