"""Studies of any localizer over many seeded episodes (issue 3's measurements; the Markov
and neural results in ``benchmarks/results`` are made with them).

* :func:`oneshot_study` — every localizer on the same held-out teleport poses
  (:func:`beliefloc_gym.evaluation.oneshot_episode`: ``GridLidarLoc-v0`` reset with
  ``seed`` = 2024, then ``n - 1`` steps, so any later study that uses the same call sees
  exactly the same 2,000 poses and scans).
* :func:`tracking_study` — seeded ``random_walk`` episodes with a silent kidnapping in the
  middle; for each phase (before / after the kidnapping) the number of scans until the
  filter is *localized*.
  It also records, per phase, upper bounds on the same episodes from the exact twins of
  the trajectory (:mod:`beliefloc_gym.evaluation.twins`: poses that the map's grid symmetry
  makes indistinguishable): ``twins`` for local localizers (models that look no farther
  than the sensor and one step of the walk, as every filter here), ``twins_walk``, which
  also requires the random walk's steering rule to agree, for any localizer; and the first
  scan with a return (``first_return``). The latter
  is *not* a strict bound: a run of empty scans also says where the robot is not (the
  default filter was localized before its first return in 1 of 200 episodes per phase on
  paper-10x10).
* :func:`plot_tracking` — the curves "fraction of episodes localized vs step" as a PNG.

"Localized" (per phase, steps counted from 1 = the phase's first scan): the argmax cell is
the true cell at step t and from then on to the end of the phase it is never more than one
cell away (Chebyshev). The tolerance is for cell boundaries: a robot 10 cm from a boundary
is in either cell for any estimator that is not exact, so ``strict`` (argmax equal to the
true cell at *every* later step) is reported too but mostly measures how often the robot
passes close to a boundary.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any, Callable, Iterable, Mapping, Sequence

import numpy as np

from ..checks import check_int
from ..metrics import TIE_RTOL, as_belief
from ..progress import progress_bar
from .episodes import Episode, check_kidnap_at, oneshot_episode, trajectory_episode
from .runner import build_localizers, run_all
from .twins import block_share, tie_keeper_distance, twin_cells, twin_ratio

__all__ = ["oneshot_study", "tracking_study", "TrackingResult", "plot_tracking", "localization_steps",
           "argmax_distance", "nonempty_ms", "tracking_phases", "first_returns", "twin_ratios",
           "bounds_result", "BOUNDS", "TIE_KEEPER", "RETURN_SEEN", "TRACKING_SEED0"]

#: Seed of a tracking study's first episode (episode i uses ``TRACKING_SEED0 + i``).
TRACKING_SEED0 = 10_000

#: The bounds a :class:`TrackingResult` can hold: name -> legend. ``twins`` holds for local
#: localizers (models that look no farther than the sensor and one step of the walk, as
#: every filter here), ``twins_walk`` for any localizer (:mod:`beliefloc_gym.evaluation.twins`).
BOUNDS = {
    "twins": "bound for local models: exact twins (scans, odometry)",
    "twins_walk": "bound for any localizer: exact twins, walk's steering too",
}
#: Reference lines that are *not* strict bounds (:meth:`TrackingResult.references`).
TIE_KEEPER = "a localizer keeping exact ties (not strict)"
RETURN_SEEN = "a return seen (not strict)"


def nonempty_ms(run: Any, episode: Episode) -> float:
    """Mean update time (ms) over the scans with at least one return (a localizer may
    cache the all -1 scan; those updates would make it look faster than it is)."""
    mask = np.any(episode.scans >= 0, axis=1)
    if not mask.any():
        return float("nan")
    return 1e3 * float(np.mean(run.update_seconds[mask]))


def oneshot_study(localizers: "Mapping[str, Any] | Iterable[Any]", map: Any = "paper-10x10", n: int = 2000,
                  seed: int = 2024, lidar: Any = None, progress: bool = True,
                  episode: Episode | None = None) -> tuple[Episode, dict[str, dict[str, float]]]:
    """Run ``localizers`` (label -> localizer, or spec strings such as
    ``"markov[mode=paper]"``) one-shot on the held-out poses; returns the episode and a
    summary per label (mean/median cell error, top-1/5, mean log-likelihood, ms/update,
    ``ms_nonempty``, and ``terms`` = table look-ups per update where the localizer tells)."""
    ep = episode if episode is not None else oneshot_episode(map, n=n, seed=seed, lidar=lidar)
    if not isinstance(localizers, Mapping):
        localizers = build_localizers(localizers)
    runs = run_all(localizers, ep, progress=progress)
    out: dict[str, dict[str, float]] = {}
    for label, run in runs.items():
        loc = localizers[label]
        summ = run.summary()
        summ["ms_nonempty"] = nonempty_ms(run, ep)
        model = getattr(loc, "model", None)
        if model is not None and hasattr(model, "terms_per_update"):
            summ["terms"] = float(model.terms_per_update)
        out[label] = summ
    return ep, out


def argmax_distance(belief: np.ndarray, cell: Sequence[int], rtol: float = TIE_RTOL) -> int:
    """Chebyshev distance (cells) from ``cell`` to the most probable cell; with ties
    (within a relative ``rtol`` of the peak, as top-k ties), to the *farthest* of the tied
    cells: a filter torn between the true place and a twin elsewhere in a self-similar map
    is not localized."""
    b = np.asarray(belief)
    top = np.argwhere(b >= (1.0 - rtol) * b.max())
    return int(np.abs(top - np.asarray(cell)).max())


def localization_steps(far: np.ndarray, start: int, stop: int) -> tuple[float, float]:
    """(converged, strict) scans until localized within ``far[start:stop]`` (Chebyshev
    distance in cells between argmax and true cell per step); ``inf`` when never."""
    seg = np.asarray(far[start:stop])
    ok = seg == 0
    near = seg <= 1
    bad = np.flatnonzero(~ok)
    strict = 0 if bad.size == 0 else int(bad[-1]) + 1
    strict_steps = float(strict + 1) if strict < seg.size else np.inf
    badn = np.flatnonzero(~near)
    first = 0 if badn.size == 0 else int(badn[-1]) + 1
    hits = np.flatnonzero(ok[first:])
    conv_steps = float(first + hits[0] + 1) if hits.size else np.inf
    return conv_steps, strict_steps


def _as_far(far: Any) -> np.ndarray:
    """``far`` as an array of shape (episodes, scans), or a ValueError."""
    arr = np.asarray(far)
    if arr.ndim != 2:
        raise ValueError(f"far must have shape (episodes, scans), got {arr.shape}")
    return arr


@dataclass
class TrackingResult:
    """Per-episode results of :func:`tracking_study`.

    ``far``: (E, T) Chebyshev distance (cells) argmax -> true cell; ``steps``: per phase
    name, (E,) scans until localized (``inf`` = never) for ``"converged"`` and ``"strict"``;
    ``first_return``: per phase, (E,) the first scan with a return (:func:`first_returns`);
    ``twins``: per kind (``"twins"``, ``"twins_walk"``) and phase, (E, L) the per-step
    share of the exact twins one 3 x 3 block holds, and under ``"tie_keeper"`` the argmax
    distance of a localizer that keeps exact ties (:func:`twin_ratios`). :meth:`bound`
    turns the shares into "no localizer is localized within n scans more often than this"
    (:data:`BOUNDS`); :meth:`references` gives two lines that are not strict bounds.
    """

    label: str
    far: np.ndarray
    phases: dict[str, tuple[int, int]]
    steps: dict[str, dict[str, np.ndarray]]
    ms_per_step: float
    meta: dict[str, Any] = field(default_factory=dict)
    first_return: dict[str, np.ndarray] | None = None
    twins: dict[str, dict[str, np.ndarray]] | None = None

    def __post_init__(self) -> None:
        n, scans = _as_far(self.far).shape
        # A phase past far's scans gave curves longer than the data, an empty one NaN shares.
        for name, ph in self.phases.items():
            a, b = (check_int(f"phase {name!r}'s bounds", v) for v in ph)
            if not 0 <= a < b <= scans:
                raise ValueError(f"phase {name!r} must be (start, stop) with 0 <= start < stop <= {scans} "
                                 f"(far's scans), got {tuple(ph)!r}")
        per_episode = {f"first_return[{ph!r}]": v for ph, v in (self.first_return or {}).items()}
        per_episode.update({f"twins[{k!r}][{ph!r}]": v for k, per in (self.twins or {}).items()
                            for ph, v in per.items()})
        for what, v in per_episode.items():
            if np.shape(v)[0] != n:
                raise ValueError(f"{what} holds {np.shape(v)[0]} episodes, far holds {n}: "
                                 "pass the rows of the same episodes")
        for k, per in (self.twins or {}).items():
            for ph, v in per.items():     # a bound of another length than its phase's curve
                if ph in self.phases and np.shape(v)[1:] != (self.phases[ph][1] - self.phases[ph][0],):
                    raise ValueError(f"twins[{k!r}][{ph!r}] must have shape ({n}, scans of the phase "
                                     f"{self.phases[ph][1] - self.phases[ph][0]}), got {np.shape(v)}")

    @classmethod
    def from_far(cls, label: str, far: np.ndarray, phases: dict[str, tuple[int, int]], ms_per_step: float,
                 **kwargs: Any) -> "TrackingResult":
        """Derive the per-phase localization steps from ``far``."""
        far = _as_far(far)
        steps: dict[str, dict[str, np.ndarray]] = {}
        for name, (a, b) in phases.items():
            pairs = np.array([localization_steps(f, a, b) for f in far]).reshape(-1, 2)
            steps[name] = {"converged": pairs[:, 0], "strict": pairs[:, 1]}
        return cls(label=label, far=far, phases=phases, steps=steps, ms_per_step=ms_per_step, **kwargs)

    def fraction_within(self, phase: str, n: int, kind: str = "converged") -> float:
        return float(np.mean(self.steps[phase][kind] <= n))

    def curve(self, phase: str, kind: str = "converged") -> np.ndarray:
        """Fraction of episodes localized within 1, 2, ... scans of the phase."""
        return self._share_within(phase, self.steps[phase][kind])

    def bound(self, phase: str, kind: str = "twins") -> np.ndarray | None:
        """Upper bound on the expected :meth:`curve` (``kind`` in :data:`BOUNDS`: for local
        localizers, or for any), or None when not recorded: localized within n scans implies
        within one cell at every
        later scan m of the phase, so the bound is the least mean twin ratio over m >= n."""
        if kind not in BOUNDS:
            raise ValueError(f"kind must be one of {sorted(BOUNDS)}, got {kind!r}")
        if self.twins is None or phase not in self.twins.get(kind, {}):
            return None
        return _suffix_min(np.mean(np.asarray(self.twins[kind][phase], dtype=float), axis=0))

    def references(self, phase: str) -> dict[str, np.ndarray]:
        """Lines to read the curves against that are *not* strict bounds, by legend:

        * :data:`TIE_KEEPER` (start phase): the share of episodes in which a localizer
          whose belief is uniform over the exact twins (:meth:`tie_keeper_steps`) is
          localized within n scans, by the rule the filters are scored by. A filter from a
          uniform prior gives twins (nearly) the same mass, so they tie; but a cell's mass
          also integrates nearby poses, whose scans can differ between twins, so a filter
          can break a tie (:meth:`lag_behind_tie_keeper` counts how often). After a
          kidnapping the belief carries the old place and breaks ties more often.
        * :data:`RETURN_SEEN`: the share of episodes with a return by scan n (a run of
          empty scans also says where the robot is not; see the module docstring).
        """
        out: dict[str, np.ndarray] = {}
        tie = self.tie_keeper_steps(phase)
        if tie is not None:
            out[TIE_KEEPER] = self._share_within(phase, tie)
        if self.first_return is not None and phase in self.first_return:
            out[RETURN_SEEN] = self._share_within(phase, self.first_return[phase])
        return out

    def _share_within(self, phase: str, steps: np.ndarray) -> np.ndarray:
        """Share of episodes whose ``steps`` (E,) (scans, ``inf`` = never) are at most 1, 2,
        ... up to the phase's length: the form of every curve and reference line."""
        a, b = self.phases[phase]
        s = np.asarray(steps, dtype=float)
        return np.mean(s[:, None] <= np.arange(1, b - a + 1)[None, :], axis=0)

    def tie_keeper_steps(self, phase: str = "start") -> np.ndarray | None:
        """(E,) per episode, the scans until a localizer that keeps exact ties and is
        otherwise perfect (its belief uniform over the exact twins) is localized in the
        ``start`` phase, by :func:`localization_steps` on its argmax distance (``inf``:
        never); None for other phases (it would carry the old place past a kidnapping) or
        when not recorded."""
        if phase != "start" or self.twins is None or phase not in self.twins.get("tie_keeper", {}):
            return None
        far = np.asarray(self.twins["tie_keeper"][phase])
        return np.array([localization_steps(row, 0, far.shape[1])[0] for row in far])

    def lag_behind_tie_keeper(self, n: int = 10) -> dict[str, float] | None:
        """This localizer against the tie-keeping one of :meth:`tie_keeper_steps`, episode by
        episode (start phase): the shares localized within ``n`` scans by each, by both, and
        by this one alone (it broke a tie); over the episodes both localize in the phase,
        the quantiles of the scans this one takes after the tie-keeping one (negative:
        before it); and the episodes the tie-keeper is localized in within ``n`` scans but
        this one is not, split by whether this one's argmax stayed within one cell of the
        true cell from the tie-keeper's scan to scan ``n`` (``missed_near``: it only had
        the neighbouring cell, a sub-cell question) or strayed farther (``missed_far``)."""
        tie = self.tie_keeper_steps("start")
        if tie is None:
            return None
        own = self.steps["start"]["converged"]
        both = np.isfinite(tie) & np.isfinite(own)
        lag = own[both] - tie[both]
        q = np.percentile(lag, [50, 90]) if lag.size else (np.nan, np.nan)
        a, b = self.phases["start"]
        missed = np.flatnonzero((tie <= n) & (own > n))
        # up to scan n of the phase, not past its end: the scans after a kidnapping are another
        # phase's (they made a filter within one cell all phase long "missed_far")
        stop = min(a + n, b)
        near = sum(bool(np.all(self.far[e, a + int(tie[e]) - 1: stop] <= 1)) for e in missed)
        return {"tie_within": float(np.mean(tie <= n)), "own_within": float(np.mean(own <= n)),
                "both_within": float(np.mean((tie <= n) & (own <= n))),
                "own_only_within": float(np.mean((tie > n) & (own <= n))),
                "lag_median": float(q[0]), "lag_p90": float(q[1]), "both_in_phase": int(both.sum()),
                "tie_never_localized": int(np.sum(np.isfinite(tie) & ~np.isfinite(own))),
                "tie_in_phase": int(np.isfinite(tie).sum()),
                "missed_near": int(near), "missed_far": int(missed.size - near)}

    def summary(self) -> dict[str, Any]:
        out: dict[str, Any] = {"episodes": int(self.far.shape[0]), "ms_per_step": self.ms_per_step}
        for phase in self.phases:
            for kind in ("converged", "strict"):
                s = self.steps[phase][kind]
                out[f"{phase}_{kind}_median"] = float(np.median(s))
                for n in (5, 10, 20):
                    out[f"{phase}_{kind}_within_{n}"] = float(np.mean(s <= n))
            a, b = self.phases[phase]
            out[f"{phase}_argmax_accuracy_last5"] = float(np.mean(self.far[:, max(a, b - 5):b] == 0))
            for kind in BOUNDS:
                bound = self.bound(phase, kind)
                if bound is not None:
                    for n in (5, 10, 20):
                        out[f"{phase}_bound_{kind}_within_{n}"] = float(bound[min(n, bound.size) - 1])
        return out


def tracking_phases(steps: int, kidnap_at: int | None) -> dict[str, tuple[int, int]]:
    """The phases of a tracking episode: ``start`` up to the kidnapping, then ``kidnap``."""
    kidnap_at = check_kidnap_at(kidnap_at, steps)
    return {"start": (0, steps)} if kidnap_at is None else {"start": (0, kidnap_at), "kidnap": (kidnap_at, steps)}


def first_returns(scans: np.ndarray, phases: Mapping[str, tuple[int, int]]) -> dict[str, float]:
    """Per phase, the first scan (1-based) with at least one return (``inf``: none). Until
    then every scan of the phase reads "nothing within max range", which many poses of an
    open map satisfy equally, so a localizer is rarely localized earlier; it can be where
    few poses are that far from every wall."""
    has = np.any(np.asarray(scans) >= 0, axis=1)
    out = {}
    for name, (a, b) in phases.items():
        hit = np.flatnonzero(has[a:b])
        out[name] = float(hit[0] + 1) if hit.size else np.inf
    return out


def _suffix_min(x: np.ndarray) -> np.ndarray:
    """``out[n] = min(x[n:])``: localized within n scans implies within a cell at every
    later scan of the phase, so a per-scan bound at any later scan bounds it."""
    return np.minimum.accumulate(np.asarray(x)[::-1])[::-1]


def twin_ratios(episode: Episode, phases: Mapping[str, tuple[int, int]]) -> dict[str, dict[str, np.ndarray]]:
    """Per phase, ``(L,)`` per scan: under each bound (``"twins"``: scans and odometry;
    ``"twins_walk"``: the walk's steering rule as well) the share of the exact twins of the
    phase's poses that one 3 x 3 block holds (:func:`~beliefloc_gym.evaluation.twins.twin_ratio`),
    and under ``"tie_keeper"`` the argmax distance of a localizer that keeps their ties
    (:func:`~beliefloc_gym.evaluation.twins.tie_keeper_distance`)."""
    walk = (episode.meta["step_length"], episode.meta["robot_radius"])
    out: dict[str, dict[str, np.ndarray]] = {"twins": {}, "twins_walk": {}, "tie_keeper": {}}
    for name, (a, b) in phases.items():
        poses = episode.poses[a:b]
        cells = twin_cells(episode.map, poses, episode.spec, walk)
        out["twins"][name] = np.array([block_share(c) for c in cells])
        out["tie_keeper"][name] = np.array([tie_keeper_distance(c, episode.cells[a + i]) for i, c in enumerate(cells)],
                                           dtype=np.int64)
        out["twins_walk"][name] = twin_ratio(episode.map, poses, episode.spec, walk, steering=True)
    return out


def tracking_study(make: Callable[[], Any], map: Any = "paper-10x10", episodes: int = 200, steps: int = 80,
                   kidnap_at: int | None = 40, seed0: int = TRACKING_SEED0, lidar: Any = None, label: str = "",
                   progress: bool = True, bounds: bool = True, **env_kwargs: Any) -> TrackingResult:
    """``episodes`` seeded random walks (seeds ``seed0 + i``) of ``steps`` scans with
    odometry noise (the env default); ``kidnap_at`` silently teleports the robot before
    that scan. ``make()`` builds a fresh localizer per episode; it is fed
    ``update(scan, odometry)`` every step (zero odometry on the first scan and after the
    kidnapping, as the env reports). ``bounds=False`` skips the exact twins (about 0.1-1 s
    per episode on the paper maps, more on large open maps). ``ms_per_step`` times the
    updates only, after two untimed ones on the first episode's localizer (reset again)."""
    # 0 episodes divided the time by 0; 0 steps was reported as a bad kidnap_at
    episodes = check_int("episodes", episodes, 1)
    steps = check_int("steps", steps, 1)
    phases = tracking_phases(steps, kidnap_at)
    far = np.zeros((episodes, steps), dtype=np.int64)
    first: dict[str, list[float]] = {name: [] for name in phases}
    twins: dict[str, dict[str, list[np.ndarray]]] = {}
    total = 0.0
    for e in progress_bar(range(episodes), enabled=progress, desc=label or "tracking", unit="episode",
                          leave=False):
        ep = trajectory_episode(map, n=steps, seed=seed0 + e, lidar=lidar, kidnap_at=kidnap_at, **env_kwargs)
        for name, f in first_returns(ep.scans, phases).items():
            first[name].append(f)
        for kind, per_phase in (twin_ratios(ep, phases) if bounds else {}).items():
            for name, r in per_phase.items():
                twins.setdefault(kind, {}).setdefault(name, []).append(r)
        loc = make()
        if e == 0:
            # Untimed first calls, as the harness' warm-up: JIT compilation and lazy set-up
            # of the first one-shot and the first motion update (0.3 s and 0.7 s for the beam
            # filter on paper-10x10, against 14 ms a step) are no per-step cost; then reset.
            loc.reset(ep.map, ep.spec)
            for t in range(min(2, steps)):
                loc.update(ep.scans[t], ep.odometry[t])
        loc.reset(ep.map, ep.spec)
        for t in range(steps):
            t0 = time.perf_counter()
            belief = loc.update(ep.scans[t], ep.odometry[t])
            total += time.perf_counter() - t0
            # A duck-typed localizer's NaN belief had no argmax, and a wrongly shaped one a
            # meaningless one.
            belief = as_belief(belief, ep.map.shape, name=f"{label or 'the localizer'}'s belief at step {t}")
            far[e, t] = argmax_distance(belief, ep.cells[t])
    return TrackingResult.from_far(label, far, phases, 1e3 * total / (episodes * steps),
                                   meta={"map": str(map), "episodes": episodes, "steps": steps,
                                         "kidnap_at": kidnap_at, "seed0": seed0},
                                   first_return={k: np.asarray(v) for k, v in first.items()},
                                   twins=None if not bounds else {kind: {k: np.stack(v) for k, v in per.items()}
                                                                  for kind, per in twins.items()})


def bounds_result(results: Sequence[TrackingResult]) -> TrackingResult:
    """The result whose bounds and reference lines stand for ``results`` (runs of the same
    episodes): the one over the most episodes, the first such."""
    return max(results, key=lambda r: r.far.shape[0])


def plot_tracking(results: Sequence[TrackingResult], path: str, title: str = "") -> str:
    """Fraction of episodes localized vs scans, per phase (solid: localized, i.e.
    converged, within that many scans; dashed: argmax exactly the true cell at that scan),
    one colour per result, and the twin bounds (black) and reference lines (grey) from the
    result over the most episodes, the first such (all results are meant to share their
    episodes, a shorter run the first of them); saved as a PNG at ``path`` (atomically)."""
    from .figures import pyplot, save_figure

    if not results:
        raise ValueError("plot_tracking needs at least one TrackingResult, got none")
    # Not results[0]: a run over fewer episodes stored first (eval_markov's paper mode, a
    # quarter of them) drew the bounds of its episodes only.
    ref = bounds_result(results)
    plt = pyplot()
    phases = list(results[0].phases)
    fig, axes = plt.subplots(1, len(phases), figsize=(5.2 * len(phases), 4.6), squeeze=False)
    for ax, phase in zip(axes[0], phases):
        for i, res in enumerate(results):
            c = f"C{i}"
            conv = res.curve(phase, "converged")
            x = np.arange(1, conv.size + 1)
            ax.plot(x, conv, color=c, label=f"{res.label}")
            a, b = res.phases[phase]
            ax.plot(x, np.mean(res.far[:, a:b] == 0, axis=0), color=c, ls="--", lw=0.9)
        for kind, ls in zip(BOUNDS, ("-.", ":")):
            bound = ref.bound(phase, kind)
            if bound is not None:
                ax.plot(np.arange(1, bound.size + 1), bound, color="k", ls=ls, lw=1.1, label=BOUNDS[kind])
        for legend, line in ref.references(phase).items():
            ax.plot(np.arange(1, line.size + 1), line, color="0.55", lw=1.0,
                    ls="-." if legend == TIE_KEEPER else ":", label=legend)
        ax.set_xlabel("scans since " + ("start" if phase == "start" else "kidnapping"))
        ax.set_ylabel("fraction of episodes localized")
        ax.set_ylim(0, 1.02)
        ax.grid(alpha=0.3)
        ax.set_title(f"{title} — {phase}" if title else phase)
    handles, labels = axes[0][0].get_legend_handles_labels()
    fig.legend(handles, labels, fontsize=8, loc="lower center", ncol=3, bbox_to_anchor=(0.5, 0.04), frameon=False)
    fig.text(0.01, 0.01, "solid: localized within n scans (argmax = true cell, then never > 1 cell off); "
             "dashed: argmax = true cell at scan n", fontsize=7)
    fig.tight_layout(rect=(0, 0.05 + 0.035 * math.ceil(len(labels) / 3), 1, 1))
    save_figure(fig, path, dpi=120)
    return path
