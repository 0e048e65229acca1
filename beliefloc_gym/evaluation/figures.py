"""Figures (matplotlib, PNG) for evaluation runs: the paper's Figures 7-9 and more.

* :func:`belief_panels` — beliefs for chosen poses, one panel per localizer, with the true
  pose, heading and LiDAR returns drawn on the map (paper Figs. 7 and 8);
* :func:`error_over_time` — cell error along a trajectory per localizer, against steps and
  against the localizer's own wall-clock time (paper Fig. 9);
* :func:`metric_vs_parameter` — e.g. accuracy of ``markov`` against the number of headings.

Every function writes its PNG atomically and returns the path.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

from ..atomic import atomic_write
from .episodes import Episode
from .runner import LocalizerRun

__all__ = ["belief_panels", "error_over_time", "metric_vs_parameter", "pyplot", "save_figure"]


def pyplot():
    """``matplotlib.pyplot`` on the headless Agg backend, unless ``MPLBACKEND`` names another."""
    import matplotlib

    if os.environ.get("MPLBACKEND") is None and matplotlib.get_backend().lower() not in ("agg",):
        matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def save_figure(fig, path: "str | Path", dpi: int = 130) -> Path:
    """Save ``fig`` to ``path`` atomically (temp file + rename) and close it."""
    path = Path(path)
    atomic_write(path, lambda f: fig.savefig(f, dpi=dpi, bbox_inches="tight",
                                             format=path.suffix.lstrip(".") or "png"))
    pyplot().close(fig)
    return path


def _draw_belief(ax, episode: Episode, belief: np.ndarray, i: int) -> None:
    m = episode.map
    x0, x1, y0, y1 = m.extent
    peak = float(belief.max())
    # Scaled by the peak, whatever its size (a floor of 1e-300 drew a 1e-320 belief black).
    b = np.ma.masked_where(m.grid == 1, belief / peak if peak > 0 else belief)
    cmap = pyplot().get_cmap("magma").with_extremes(bad="#2d2d37")
    ax.imshow(b, origin="lower", extent=(x0, x1, y0, y1), cmap=cmap, vmin=0, vmax=1,
              interpolation="nearest")
    x, y, th = episode.poses[i]
    scan = episode.scans[i]
    valid = scan >= 0
    ang = th + episode.spec.bin_centers()[valid]
    ax.scatter(x + scan[valid] * np.cos(ang), y + scan[valid] * np.sin(ang), s=1.5, c="#4fc3f7",
               linewidths=0)
    ax.plot([x], [y], "o", color="#00e676", ms=6, mec="black", mew=0.8)
    L = 0.6 * m.cell_size
    ax.annotate("", xy=(x + L * np.cos(th), y + L * np.sin(th)), xytext=(x, y),
                arrowprops={"arrowstyle": "->", "color": "#00e676", "lw": 1.6})
    r, c = episode.cells[i]
    ax.add_patch(pyplot().Rectangle((x0 + c * m.cell_size, y0 + r * m.cell_size), m.cell_size,
                                  m.cell_size, fill=False, ec="#00e676", lw=1.2))
    ax.set_xticks([])
    ax.set_yticks([])


def belief_panels(episode: Episode, runs: Mapping[str, LocalizerRun], indices: Sequence[int],
                  path: "str | Path", titles: Sequence[str] | None = None) -> Path:
    """Grid of beliefs: one row per pose index (kept in the runs), one column per localizer.
    Brighter = more probable; green = true pose, heading and cell; blue = LiDAR returns."""
    if titles is not None and len(titles) != len(indices):      # an IndexError midway through the figure
        raise ValueError(f"{len(titles)} titles for {len(indices)} pose indices; give one per index")
    plt = pyplot()
    labels = list(runs)
    nr, nc = len(indices), len(labels)
    fig, axes = plt.subplots(nr, nc, figsize=(2.8 * nc, 2.8 * nr), squeeze=False)
    for a, i in enumerate(indices):
        for b, label in enumerate(labels):
            run = runs[label]
            ax = axes[a, b]
            if i not in run.beliefs:
                raise ValueError(f"belief {i} of {label!r} was not kept; pass keep=[...] to run_localizer")
            _draw_belief(ax, episode, run.beliefs[i], i)
            ax.set_title(f"{label}\nerr {run.cell_error[i]:.1f} cells, p={np.exp(run.log_likelihood[i]):.2f}",
                         fontsize=8)
            if b == 0 and titles is not None:
                ax.set_ylabel(titles[a], fontsize=8)
    fig.suptitle(f"Beliefs on {episode.map.name} ({episode.protocol})", fontsize=10)
    return save_figure(fig, path)


def error_over_time(runs: Mapping[str, LocalizerRun], path: "str | Path", title: str = "") -> Path:
    """Cell error along the episode per localizer: left against step, right against each
    localizer's cumulative update time (a faster localizer draws more points per second)."""
    plt = pyplot()
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(11, 3.6))
    for label, run in runs.items():
        a1.plot(np.arange(run.cell_error.size), run.cell_error, lw=1.0, label=label)
        a2.plot(np.cumsum(run.update_seconds), run.cell_error, ".-", lw=0.6, ms=2.5, label=label)
    a1.set_xlabel("step")
    a2.set_xlabel("localizer wall-clock time (s)")
    a2.set_xscale("log")
    for ax in (a1, a2):
        ax.set_ylabel("cell error (cells)")
        ax.grid(alpha=0.3)
    a1.legend(fontsize=8)
    fig.suptitle(title or "Cell error over the trajectory", fontsize=10)
    return save_figure(fig, path)


def metric_vs_parameter(values: Sequence[float], series: Mapping[str, Sequence[float]], path: "str | Path",
                        xlabel: str, title: str = "",
                        reference: Mapping[str, Mapping[str, float]] | None = None) -> Path:
    """One panel per metric in ``series`` against a parameter (e.g. headings K), on a log axis
    when every value is positive; ``reference[metric]`` maps labels to values drawn as
    dashed lines (e.g. uniform)."""
    plt = pyplot()
    fig, axes = plt.subplots(1, len(series), figsize=(4.2 * len(series), 3.4), squeeze=False)
    for ax, (name, ys) in zip(axes[0], series.items()):
        ax.plot(values, ys, "o-")
        for rlabel, rv in (reference or {}).get(name, {}).items():
            ax.axhline(rv, ls="--", lw=1, color="gray")
            ax.annotate(rlabel, (values[0], rv), fontsize=7, color="gray")
        if min(values) > 0:     # a log axis has no 0 (p_rand = 0): the other points were drawn as one
            ax.set_xscale("log")
        ax.set_xticks(list(values))
        ax.set_xticklabels([str(v) for v in values])
        ax.set_xlabel(xlabel)
        ax.set_ylabel(name)
        ax.grid(alpha=0.3)
    fig.suptitle(title, fontsize=10)
    return save_figure(fig, path)
