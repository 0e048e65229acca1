"""Run localizers over an :class:`Episode` and score every belief.

Each localizer is reset on the episode's map and LiDAR spec, then fed the scans in
order: **one-shot** (``tracking=False``) calls ``update(scan)`` so each belief comes from
its scan alone; **tracking** passes the episode's odometry from the second scan on. Only
the ``update`` call is timed, so "updates per second" is the localizer's own speed and
the harness' overhead can be measured separately (``overhead_fraction``).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any, Callable, Iterable, Mapping

import numpy as np

from ..checks import check_int, real_array, yaml_number
from ..metrics import _score_in_place
from ..progress import progress_bar
from .episodes import Episode

__all__ = ["LocalizerRun", "run_localizer", "parse_localizer_spec", "build_localizer", "build_localizers",
           "LL_FLOOR"]

CHUNK_BYTES = 1 << 20
"""Bytes of beliefs scored at once by default: a chunk and the scoring's temporaries stay in
a core's cache. In one measurement with a do-nothing localizer (stop 19, machine busy), on
paper-50x50 (56x56 cells) 256 beliefs (6.4 MB) took 31.7 us per step of harness time and 32
to 64 took 20-21; on paper-10x10 (12x12) fewer than 128 cost more in per-call overhead.
``benchmarks/bench_evaluation.py`` measures the result (README: harness overhead)."""

LL_FLOOR = 1e-12
"""Probability floor for the mean log-likelihood, so one zero-mass answer cannot make the
mean -inf (it contributes log(1e-12) ≈ -27.6 instead)."""


@dataclass
class LocalizerRun:
    """Per-step scores of one localizer on one episode."""

    label: str
    cell_error: np.ndarray
    top1: np.ndarray
    top5: np.ndarray
    log_likelihood: np.ndarray
    entropy: np.ndarray
    update_seconds: np.ndarray
    wall_seconds: float
    tracking: bool
    beliefs: dict[int, np.ndarray] = field(default_factory=dict)

    def summary(self) -> dict[str, float]:
        """Aggregates: mean/median cell error, top-1/top-5, mean log-likelihood, entropy,
        updates per second and the harness overhead, ``overhead_fraction`` = (wall time -
        update time) / update time: the harness' time as a share of the localizer's own."""
        upd = float(self.update_seconds.sum())
        return {
            "n": int(self.cell_error.size),
            "mean_cell_error": float(self.cell_error.mean()),
            "median_cell_error": float(np.median(self.cell_error)),
            "top1": float(self.top1.mean()),
            "top5": float(self.top5.mean()),
            "mean_log_likelihood": float(self.log_likelihood.mean()),
            "mean_entropy": float(self.entropy.mean()),
            "updates_per_second": float(self.cell_error.size / upd) if upd > 0 else float("inf"),
            "ms_per_update": 1e3 * upd / max(1, self.cell_error.size),
            "overhead_fraction": max(0.0, (self.wall_seconds - upd) / upd) if upd > 0 else 0.0,
        }

    PER_STEP = ("cell_error", "top1", "top5", "log_likelihood", "entropy", "update_seconds")

    def to_json(self) -> dict[str, Any]:
        return {"label": self.label, "tracking": self.tracking, "wall_seconds": self.wall_seconds,
                "summary": self.summary(),
                "per_step": {k: getattr(self, k).tolist() for k in self.PER_STEP}}

    @classmethod
    def from_json(cls, d: Mapping[str, Any]) -> "LocalizerRun":
        """Inverse of :meth:`to_json` (kept beliefs are not stored)."""
        try:
            per = d["per_step"]
            run = cls(label=str(d["label"]), tracking=bool(d["tracking"]),
                      wall_seconds=float(d["wall_seconds"]),
                      **{k: np.asarray(per[k], dtype=np.float64) for k in cls.PER_STEP})
        except (KeyError, TypeError) as exc:
            raise ValueError(f"not a saved LocalizerRun (missing {exc})") from None
        # An edited or mangled file: per-step lists of other lengths gave a summary over fewer
        # steps than the run had, and a NaN a NaN mean, both saved again as results.
        lengths = {k: getattr(run, k).shape for k in cls.PER_STEP}
        if len(set(lengths.values())) != 1 or run.cell_error.ndim != 1:
            raise ValueError(f"saved LocalizerRun {run.label!r}: per-step scores of different lengths or shapes "
                             f"({', '.join(f'{k} {v}' for k, v in lengths.items())})")
        for k in cls.PER_STEP:
            v = getattr(run, k)
            if np.isnan(v).any() or (k != "log_likelihood" and not np.isfinite(v).all()):
                raise ValueError(f"saved LocalizerRun {run.label!r}: {k} holds NaN or inf")
        if not (math.isfinite(run.wall_seconds) and run.wall_seconds >= 0.0):
            raise ValueError(f"saved LocalizerRun {run.label!r}: wall_seconds is {run.wall_seconds}")
        return run


def _as_map_belief(belief: Any, shape: tuple[int, ...], label: str, step: int) -> np.ndarray:
    """``belief`` as a float64 array of the map's ``shape``, or a clear error: assigning it into
    the chunk would drop a complex belief's imaginary part, parse text, or broadcast a scalar
    or a row."""
    belief = real_array(belief, f"{label}: update must return a numeric belief (at step {step})")
    if belief.shape != shape:
        raise ValueError(f"{label}: update returned a belief of shape {belief.shape} at step {step}; "
                         f"expected the map's {shape}")
    return belief


def _score(beliefs: np.ndarray, cells: np.ndarray, out: dict[str, np.ndarray], sl: slice,
           scratch: np.ndarray) -> None:
    """Vectorized scores of a chunk of beliefs ``(n, H, W)`` against true ``cells`` ``(n, 2)``,
    checked and normalized once, in place (the chunk buffer is the harness' own) and with a
    reused work buffer: the harness' cost per step is mostly this."""
    for key, values in _score_in_place(beliefs, cells, floor=LL_FLOOR, top=(1, 5), with_entropy=True,
                                      scratch=scratch).items():
        out[key][sl] = values


def run_localizer(localizer: Any, episode: Episode, *, label: str | None = None, tracking: bool = False,
                  keep: Iterable[int] = (), progress: bool = True, chunk: int | None = None,
                  warmup: bool = True) -> LocalizerRun:
    """Feed ``episode`` to ``localizer`` and score each belief against the true cell.
    ``keep`` lists step indices whose beliefs are kept (for figures). Beliefs are scored in
    vectorized chunks of ``chunk`` (default: :data:`CHUNK_BYTES` worth, 16 to 512 beliefs) so
    the harness stays out of the localizer's way.
    ``warmup`` runs one untimed update first (JIT compilation, lazy initialisation), then
    resets the localizer, so the timings are steady-state costs."""
    label = label or getattr(localizer, "name", type(localizer).__name__)
    n = len(episode)
    # A typo (a negative index, a float) must not leave a figure without its beliefs.
    keep = {check_int(f"keep index (a step of the {n}-step episode)", k, 0, n - 1) for k in keep}
    out = {k: np.empty(n) for k in LocalizerRun.PER_STEP}
    beliefs: dict[int, np.ndarray] = {}
    shape = tuple(episode.map.shape)
    if chunk is None:
        chunk = max(16, min(512, CHUNK_BYTES // (8 * max(1, math.prod(shape)))))
    chunk = check_int("chunk (beliefs scored at once)", chunk, 1)
    buf = np.empty((max(1, min(chunk, n)),) + shape)
    scratch = np.empty_like(buf)
    if warmup and n:
        localizer.reset(episode.map, episode.spec)
        localizer.update(episode.scans[0])
    # First calls that are no per-scan cost, made before the clock starts: the scoring kernels
    # are compiled or loaded from numba's cache (0.6 s cold), and the bar imports tqdm (both
    # made a first run's harness time 10x its second's on paper-10x10).
    _score_in_place(np.ones((1, 1, 1)), np.zeros((1, 2), dtype=np.int64), top=(1,), with_entropy=True)
    localizer.reset(episode.map, episode.spec)  # precomputation is not per-scan cost
    steps = progress_bar(range(n), enabled=progress, desc=label, unit="scan", leave=False)
    t_start = time.perf_counter()
    clock = time.perf_counter
    update, scans, odometry, seconds = localizer.update, episode.scans, episode.odometry, out["update_seconds"]
    start = 0
    for i in steps:
        odom = odometry[i] if (tracking and i > 0) else None
        t0 = clock()
        belief = update(scans[i], odom)
        seconds[i] = clock() - t0
        if type(belief) is not np.ndarray or belief.dtype != np.float64 or belief.shape != shape:
            belief = _as_map_belief(belief, shape, label, i)    # the common case skips this call
        buf[i - start] = belief
        if i in keep:
            beliefs[i] = np.array(belief, dtype=np.float64)
        if i - start + 1 == buf.shape[0] or i + 1 == n:
            try:
                _score(buf[: i - start + 1], episode.cells[start:i + 1], out, slice(start, i + 1), scratch)
            except ValueError as exc:   # a plugin without the Localizer base class's checks
                raise ValueError(f"{label}: a belief of steps {start}..{i} cannot be scored: {exc}") from None
            start = i + 1
    wall = time.perf_counter() - t_start
    return LocalizerRun(label=label, wall_seconds=wall, tracking=tracking, beliefs=beliefs, **out)


def _parse_value(text: str) -> Any:
    import yaml

    try:
        value = yaml.safe_load(text)
    except yaml.YAMLError:
        return text
    if isinstance(value, str):      # "1e-3" is a string to PyYAML: a number is a number
        number = yaml_number(value)
        return value if number is None else number
    return value


def parse_localizer_spec(spec: str) -> tuple[str, dict[str, Any]]:
    """``"markov[mode=beam,headings=16]"`` -> ``("markov", {"mode": "beam", "headings": 16})``.

    The name may be a registry name or a ``module:Class`` path; values are parsed as YAML
    scalars (numbers, booleans, strings), and a string that reads as a finite number
    (``1e-3``, which YAML 1.1 leaves a string) is that number."""
    spec = spec.strip()
    if not spec:
        raise ValueError("empty localizer spec")
    name, kwargs = spec, {}
    if spec.endswith("]"):
        if "[" not in spec:
            raise ValueError(f"localizer spec {spec!r}: ']' without '['")
        name, _, args = spec[:-1].partition("[")
        for item in filter(None, (a.strip() for a in args.split(","))):
            key, eq, value = item.partition("=")
            if not eq or not key.strip():
                raise ValueError(f"localizer spec {spec!r}: expected key=value, got {item!r}")
            if key.strip() in kwargs:      # the last one silently won
                raise ValueError(f"localizer spec {spec!r}: {key.strip()!r} given twice")
            kwargs[key.strip()] = _parse_value(value.strip())
    elif "[" in spec:
        raise ValueError(f"localizer spec {spec!r}: '[' without a closing ']'")
    return name.strip(), kwargs


def build_localizer(spec: "str | Any", make: Callable[..., Any] | None = None) -> tuple[str, Any]:
    """A ``(label, localizer)`` pair from a spec string (see :func:`parse_localizer_spec`)
    or an already-built localizer."""
    if not isinstance(spec, str):
        return getattr(spec, "name", type(spec).__name__), spec
    if make is None:
        import localizers

        make = localizers.make
    name, kwargs = parse_localizer_spec(spec)
    return spec, make(name, **kwargs)


def build_localizers(specs: Iterable[Any], make: Callable[..., Any] | None = None) -> dict[str, Any]:
    """``label -> localizer`` for spec strings or built localizers (:func:`build_localizer`),
    or a ValueError when two share a label: results are keyed by it, so the second one's
    replaced the first one's (two "uniform" specs; two markov of other headings, both named
    "markov-beam"). One spec string is one localizer (it was read as its letters: "unknown
    localizer 'u'")."""
    items = [build_localizer(s, make) for s in ([specs] if isinstance(specs, str) else specs)]
    labels = [label for label, _ in items]
    twice = sorted({label for label in labels if labels.count(label) > 1})
    if twice:
        raise ValueError(f"more than one localizer labelled {', '.join(map(repr, twice))}: results are kept "
                         "by label, so each needs its own (pass a label -> localizer mapping to name them)")
    return dict(items)


def run_all(localizers: "Mapping[str, Any] | Iterable[Any]", episode: Episode, *, tracking: bool = False,
            keep: Iterable[int] = (), progress: bool = True,
            on_done: Callable[[LocalizerRun], None] | None = None) -> dict[str, LocalizerRun]:
    """:func:`run_localizer` for several localizers (a label -> localizer mapping, or specs);
    ``on_done`` is called after each one (e.g. to save partial results)."""
    items = list((localizers if isinstance(localizers, Mapping) else build_localizers(localizers)).items())
    runs: dict[str, LocalizerRun] = {}
    keep = list(keep)
    for label, loc in items:
        run = run_localizer(loc, episode, label=label, tracking=tracking, keep=keep, progress=progress)
        runs[label] = run
        if on_done is not None:
            on_done(run)
    return runs
