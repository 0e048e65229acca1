"""Evaluation harness: fixed episodes, localizer runs, scores, tables and figures."""

from .episodes import Episode, oneshot_episode, trajectory_episode
from .report import markdown_table, summaries, write_results
from .runner import (LL_FLOOR, LocalizerRun, build_localizer, build_localizers, parse_localizer_spec, run_all,
                     run_localizer)

__all__ = [
    "Episode", "oneshot_episode", "trajectory_episode", "LocalizerRun", "run_localizer", "run_all",
    "build_localizer", "build_localizers", "parse_localizer_spec", "markdown_table", "summaries", "write_results", "LL_FLOOR",
]
