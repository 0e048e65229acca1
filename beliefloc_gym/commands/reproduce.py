"""``beliefloc reproduce``: the paper's comparison, re-run and extended, as a short report.

    beliefloc reproduce --quick          # shipped checkpoints, <= 10 min on 2 cores
    beliefloc reproduce                  # full sizes (2,000 poses per table), same shipped checkpoints

Neither retrains the networks: the commands that made the shipped checkpoints are in
``localizers/neural/weights/README.md``.

Stages (each saved to ``<out>/<stage>.json`` as soon as it is done; ``--resume`` keeps a
finished localizer of a stage when the stage's scans, poses, odometry, map, LiDAR, settings
and package version and the localizer's checkpoint file are those of the saved run; it
cannot see a change to a localizer's code, so start a new ``--out`` after editing one):

1. ``p10_trajectory`` — paper-10x10 in the paper's configuration (10 m cells, 10 m range,
   720 bins), one seeded random-walk trajectory, every localizer one-shot per step: the
   paper's Table 1 and Figure 9.
2. ``p10_oneshot`` — the same map, N independent teleport poses: the accuracy table and
   the belief panels of Figures 7 and 8.
3. ``p10_headings`` — ``markov`` beam mode against the number of headings K.
4. ``p50_oneshot`` — paper-50x50 (2 m cells), where heading and sub-cell resolution matter.
5. ``p50_traj_oneshot`` and 6. ``p50_tracking`` — one paper-50x50 trajectory, the same
   filter one-shot and tracking with odometry.

``report.md`` in the run folder reads as a short results section; figures are PNGs beside it.
"""

from __future__ import annotations

import argparse
import dataclasses
import platform
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["add_arguments", "run", "PLAN_QUICK", "PLAN_FULL", "Plan"]

PAPER_TABLE1 = {"Markov (paper baseline)": 5.20, "NN (paper)": 5.37}


@dataclass(frozen=True)
class Plan:
    """Sizes of one reproduce run."""

    p10_oneshot: int
    p10_trajectory: int
    p10_headings_n: int
    headings: tuple[int, ...]
    p50_oneshot: int
    p50_trajectory: int
    p10_localizers: tuple[str, ...] = (
        "uniform", "markov[mode=paper]", "markov[mode=beam,headings=8]", "neural",
    )
    p50_localizers: tuple[str, ...] = (
        "uniform", "markov[mode=paper]", "markov[mode=beam,headings=8]", "neural[checkpoint=general]",
    )
    p50_best: str = "markov[mode=beam,headings=72]"
    tracking_localizer: str = "markov[mode=beam,headings=36]"


PLAN_QUICK = Plan(p10_oneshot=1000, p10_trajectory=150, p10_headings_n=500, headings=(8, 16, 36, 72),
                  p50_oneshot=400, p50_trajectory=100)
PLAN_FULL = Plan(p10_oneshot=2000, p10_trajectory=300, p10_headings_n=2000, headings=(4, 8, 16, 36, 72),
                 p50_oneshot=2000, p50_trajectory=300)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--quick", action="store_true", help="reduced sizes (<= 10 min)")
    p.add_argument("--out", default="runs/reproduce", help="run folder (default runs/reproduce)")
    p.add_argument("--seed", type=int, default=2024, help="seed of poses and trajectories (default 2024)")
    p.add_argument("--resume", action="store_true", help="keep what the run folder already holds for the same scans, settings and checkpoints")
    p.add_argument("--scale", type=float, default=1.0, help=argparse.SUPPRESS)  # tests: shrink every size
    p.add_argument("--quiet", action="store_true", help="no progress bars")


def _scaled(plan: Plan, scale: float) -> Plan:
    if scale == 1.0:
        return plan
    s = lambda n: max(4, int(round(n * scale)))  # noqa: E731
    return dataclasses.replace(
        plan, p10_oneshot=s(plan.p10_oneshot), p10_trajectory=s(plan.p10_trajectory),
        p10_headings_n=s(plan.p10_headings_n), headings=plan.headings[:2], p50_oneshot=s(plan.p50_oneshot),
        p50_trajectory=s(plan.p50_trajectory), p50_best="markov[mode=beam,headings=16]",
        tracking_localizer="markov[mode=beam,headings=8]")


class _Stages:
    """Runs and caches stages: ``<out>/<name>.json`` holds the meta and every run, and
    ``<out>/<name>_beliefs.npz`` the beliefs kept for figures."""

    def __init__(self, out: Path, resume: bool, progress: bool) -> None:
        self.out, self.resume, self.progress = out, resume, progress
        self.reused: list[str] = []     # "stage: label" of the runs kept from an earlier run
        self.ran: list[str] = []

    def _load(self, name: str, meta: dict[str, Any]):
        from ._runs import load_runs, meta_changes

        if not self.resume:
            return {}, {}, {}
        try:
            stored = load_runs(self.out, name)
        except ValueError:
            return {}, {}, {}  # a damaged stage is simply recomputed
        if stored is None or meta_changes(stored[0], meta, ignore=("sources", "specs")):
            return {}, {}, {}
        return stored[1], dict(stored[0].get("sources", {})), dict(stored[0].get("specs", {}))

    def run(self, name: str, episode, specs, *, tracking: bool = False, keep=(), labels=None):
        from ..evaluation import build_localizer, run_localizer
        from ._runs import covers, episode_fingerprint, save_runs, source_sha256

        # Everything the stage's scores depend on: the scans, poses and odometry themselves (a
        # changed simulator or map gives other scans under the same seed), and per localizer
        # the digest of its checkpoint file. --resume cannot see a change to a localizer's code.
        meta = {"stage": name, **episode_fingerprint(episode), "n": len(episode), "protocol": episode.protocol,
                "episode": episode.meta, "tracking": tracking, "keep": [int(k) for k in keep],
                "version": _version()}
        runs, sources, built_from = self._load(name, meta)
        for i, spec in enumerate(specs):
            label = labels[i] if labels else spec
            _, loc = build_localizer(spec)
            source = source_sha256(loc)
            # A label need not be its spec ("one-shot"): a saved run must have been made with
            # this spec too (a stage saved without specs: a label is its spec unless labels
            # are given, and then the run is made again).
            saved_spec = built_from.get(label, None if labels else label)
            if (label in runs and covers(runs[label], keep) and sources.get(label) == source
                    and saved_spec == spec):
                print(f"{name}: {label} reused from the previous run")
                self.reused.append(f"{name}: {label}")
                continue
            self.ran.append(f"{name}: {label}")
            runs[label] = run_localizer(loc, episode, label=label, tracking=tracking, keep=keep,
                                        progress=self.progress)
            sources[label], built_from[label] = source, spec
            save_runs(self.out, name, runs, {**meta, "sources": {k: sources.get(k) for k in runs},
                                             "specs": {k: built_from.get(k) for k in runs}})
        return {label: runs[label] for label in (labels or specs)}


def _version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("beliefloc-gym")
    except PackageNotFoundError:    # run from a source tree that is not installed
        return "unknown"


def _pick_figure_poses(episode) -> list[int]:
    """Four poses like the paper's Figs. 7-8: two corners, one blind spot (all -1), and the
    most feature-rich pose."""
    seen = (episode.scans >= 0).mean(axis=1)
    order = np.argsort(seen)
    blind = int(order[0])
    rich = int(order[-1])
    # corners: poses that see about a quarter to a half of the circle
    mid = [int(i) for i in np.flatnonzero((seen > 0.25) & (seen < 0.5)) if i not in (blind, rich)]
    corners = mid[:2] if len(mid) >= 2 else [int(order[len(order) // 2]), int(order[len(order) // 3])]
    return corners + [blind, rich]


def run(args: argparse.Namespace) -> int:
    from ..evaluation import markdown_table, oneshot_episode, summaries, trajectory_episode
    from ..evaluation.figures import belief_panels, error_over_time, metric_vs_parameter
    from ..atomic import atomic_write_text

    plan = _scaled(PLAN_QUICK if args.quick else PLAN_FULL, args.scale)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    stages = _Stages(out, args.resume, progress=not args.quiet)
    t0 = time.perf_counter()
    seed = args.seed
    report: list[str] = []

    def log(msg: str) -> None:
        print(f"[{time.perf_counter() - t0:6.0f} s] {msg}", flush=True)

    # 1. paper-10x10 trajectory, one-shot: Table 1 + Figure 9
    log(f"paper-10x10 trajectory ({plan.p10_trajectory} steps), one-shot")
    traj = trajectory_episode("paper-10x10", n=plan.p10_trajectory, seed=seed)
    t_runs = stages.run("p10_trajectory", traj, plan.p10_localizers)
    error_over_time(t_runs, out / "fig9_error_over_time.png",
                    title="paper-10x10: one-shot cell error along one trajectory (paper Fig. 9)")

    # 2. paper-10x10 one-shot poses + Figures 7-8
    log(f"paper-10x10 one-shot ({plan.p10_oneshot} poses)")
    ones = oneshot_episode("paper-10x10", n=plan.p10_oneshot, seed=seed)
    picks = _pick_figure_poses(ones)
    o_runs = stages.run("p10_oneshot", ones, plan.p10_localizers, keep=picks)
    belief_panels(ones, o_runs, picks, out / "fig7_8_beliefs.png",
                  titles=["corner", "corner", "no return", "most returns"])

    # 3. headings sweep
    log(f"markov beam vs headings {plan.headings}")
    sweep_ep = oneshot_episode("paper-10x10", n=plan.p10_headings_n, seed=seed)
    sweep_specs = [f"markov[mode=beam,headings={k}]" for k in plan.headings]
    s_runs = stages.run("p10_headings", sweep_ep, ["uniform"] + sweep_specs)
    sums = summaries(s_runs)
    ks = list(plan.headings)
    metric_vs_parameter(
        ks, {"mean cell error": [sums[s]["mean_cell_error"] for s in sweep_specs],
             "top-1": [sums[s]["top1"] for s in sweep_specs],
             "mean log-likelihood": [sums[s]["mean_log_likelihood"] for s in sweep_specs]},
        out / "headings.png", xlabel="headings K",
        title="markov (beam) on paper-10x10 against the number of headings",
        reference={"mean cell error": {"uniform": sums["uniform"]["mean_cell_error"]},
                   "top-1": {"uniform": sums["uniform"]["top1"]},
                   "mean log-likelihood": {"uniform": sums["uniform"]["mean_log_likelihood"]}})

    # 4. paper-50x50 one-shot
    log(f"paper-50x50 one-shot ({plan.p50_oneshot} poses)")
    ones50 = oneshot_episode("paper-50x50", n=plan.p50_oneshot, seed=seed)
    picks50 = _pick_figure_poses(ones50)
    p50_specs = list(plan.p50_localizers) + [plan.p50_best]
    o50_runs = stages.run("p50_oneshot", ones50, p50_specs, keep=picks50)
    belief_panels(ones50, o50_runs, picks50, out / "beliefs_50x50.png",
                  titles=["corner", "corner", "no return", "most returns"])

    # 5. paper-50x50 tracking
    log(f"paper-50x50 trajectory ({plan.p50_trajectory} steps): one-shot vs tracking")
    traj50 = trajectory_episode("paper-50x50", n=plan.p50_trajectory, seed=seed)
    one = stages.run("p50_traj_oneshot", traj50, [plan.tracking_localizer], labels=["one-shot"])
    trk = stages.run("p50_tracking", traj50, [plan.tracking_localizer], tracking=True, labels=["tracking"])
    error_over_time({**one, **trk}, out / "tracking_50x50.png",
                    title=f"paper-50x50: {plan.tracking_localizer}, one-shot vs tracking")

    # report
    t_sum, o_sum, o50_sum = summaries(t_runs), summaries(o_runs), summaries(o50_runs)
    trk_sum = {**summaries(one), **summaries(trk)}
    markov8 = "markov[mode=beam,headings=8]"
    best_k = min(sweep_specs, key=lambda s: sums[s]["mean_cell_error"])
    report += [
        "# Reproducing *Belief-Based Localization using Deep Neural Networks*",
        "",
        f"Run: `beliefloc reproduce{' --quick' if args.quick else ''} --seed {seed}` "
        f"({time.perf_counter() - t0:.0f} s on {platform.processor() or platform.machine()}, "
        f"{platform.python_version()}"
        # a resumed run's time is this session's: the reused runs' scores and speeds are from before
        + (f"; this session with `--resume`, which reused {len(stages.reused)} of "
           f"{len(stages.reused) + len(stages.ran)} localizer runs from an earlier run in the folder, "
           "their scores and ms / update as measured then" if stages.reused else "")
        + "). Setting of the paper: `paper-10x10` (12x12 cells with the "
        "border, 10 m cells), 360° LiDAR with 720 bins and 10 m range, continuous poses (any "
        "position in a free cell at >= 2 m from walls, any heading). Cell error is the paper's "
        "eq. 5 (cell of the expected position vs true cell, in cells).",
        "",
        "## Table 1: one trajectory, one-shot beliefs",
        "",
        f"Each localizer sees the same {len(traj)} scans of one seeded random-walk trajectory and "
        "answers from each scan alone, as in the paper (its trajectory was a different one, in AirSim).",
        "",
        "| method | paper's mean error | ours: mean cell error | top-1 | ms / update |",
        "|---|---|---|---|---|",
    ]
    paper_rows = {"markov[mode=paper]": PAPER_TABLE1["Markov (paper baseline)"], "neural": PAPER_TABLE1["NN (paper)"]}
    for label, s in t_sum.items():
        pv = paper_rows.get(label)
        report.append(f"| `{label}` | {'—' if pv is None else f'{pv:.2f}'} | {s['mean_cell_error']:.2f} | "
                      f"{s['top1']:.3f} | {s['ms_per_update']:.3f} |")
    report += [
        "",
        "![error over time](fig9_error_over_time.png)",
        "",
        f"## One-shot accuracy on {len(ones)} seeded poses (paper-10x10)",
        "",
        markdown_table(o_sum),
        "",
        "This setting is nearly uninformative: "
        f"{(ones.scans.max(axis=1) < 0).mean():.0%} of the poses see no return at all within 10 m, "
        "so even the exact posterior is far from a cell-level fix.",
        "",
        "![beliefs](fig7_8_beliefs.png)",
        "",
        f"## Heading resolution (markov beam, {len(sweep_ep)} poses)",
        "",
        markdown_table(sums),
        "",
        f"Best K by mean cell error: `{best_k}`.",
        "",
        "![headings](headings.png)",
        "",
        f"## paper-50x50 (56x56 cells of 2 m), {len(ones50)} one-shot poses",
        "",
        markdown_table(o50_sum),
        "",
        "![beliefs 50x50](beliefs_50x50.png)",
        "",
        f"## Tracking on paper-50x50 ({len(traj50)} steps, odometry with noise)",
        "",
        markdown_table(trk_sum),
        "",
        "![tracking](tracking_50x50.png)",
        "",
        "## Speed",
        "",
        "| localizer | map | ms / update | updates/s |",
        "|---|---|---|---|",
    ]
    for mname, ss in (("paper-10x10", o_sum), ("paper-50x50", o50_sum)):
        for label, s in ss.items():
            report.append(f"| `{label}` | {mname} | {s['ms_per_update']:.3f} | {s['updates_per_second']:,.0f} |")
    if markov8 in o_sum and "neural" in o_sum:
        ratio = o_sum[markov8]["ms_per_update"] / max(o_sum["neural"]["ms_per_update"], 1e-12)
        verdict = f"{ratio:.1f}x faster than" if ratio >= 1 else f"{1 / ratio:.1f}x slower than"
        report += ["", f"On paper-10x10 one network update (batch 1) is {verdict} one `{markov8}` update "
                       "(the paper: \"much faster\"); batched inference is faster still "
                       "(`python benchmarks/bench_neural.py`)."]
    atomic_write_text(out / "report.md", "\n".join(report) + "\n")
    log(f"report: {(out / 'report.md').resolve()}")
    print(markdown_table(o_sum))
    return 0
