"""Tables and files for evaluation results: Markdown, JSON and a terminal summary."""

from __future__ import annotations

import numbers
import re
from pathlib import Path
from typing import Any, Mapping, Sequence

from ..atomic import atomic_write_json, atomic_write_text
from .runner import LocalizerRun

__all__ = ["COLUMNS", "markdown_table", "summaries", "write_results"]

# (summary key, header, format)
COLUMNS: list[tuple[str, str, str]] = [
    ("mean_cell_error", "mean cell error", "{:.3f}"),
    ("median_cell_error", "median", "{:.2f}"),
    ("top1", "top-1", "{:.3f}"),
    ("top5", "top-5", "{:.3f}"),
    ("mean_log_likelihood", "mean log-lik", "{:.3f}"),
    ("mean_entropy", "entropy (nats)", "{:.2f}"),
    ("ms_per_update", "ms / update", "{:.3f}"),
    ("updates_per_second", "updates/s", "{:,.0f}"),
]


def summaries(runs: Mapping[str, LocalizerRun]) -> dict[str, dict[str, float]]:
    return {label: run.summary() for label, run in runs.items()}


def markdown_table(rows: Mapping[str, Mapping[str, Any]], columns: Sequence[tuple[str, str, str]] = COLUMNS,
                   first: str = "localizer") -> str:
    """A GitHub-Markdown table: one row per label, one column per summary key present."""
    cols = [c for c in columns if any(c[0] in r for r in rows.values())]
    lines = ["| " + " | ".join([first] + [h for _, h, _ in cols]) + " |",
             "|" + "---|" * (len(cols) + 1)]
    for label, r in rows.items():
        # numbers.Real: numpy's float32 and int64 too (a float32 mean was written 0.21666665)
        cells = [fmt.format(r[k]) if isinstance(r.get(k), numbers.Real) else str(r.get(k, "")) for k, _, fmt in cols]
        lines.append("| " + " | ".join([_code_span(str(label))] + cells) + " |")
    return "\n".join(lines)


def _code_span(label: str) -> str:
    """``label`` as a Markdown code span in a table cell."""
    # A run of as many backticks as the fence ends the span (CommonMark): the fence is one
    # longer than the label's longest run, padded off a backtick at either end.
    fence = "`" * (1 + max(map(len, re.findall("`+", label)), default=0))
    pad = " " if label[:1] == "`" or label[-1:] == "`" else ""
    # A "|" in a label (a -l spec may hold one) would end the cell: escaped, as GFM asks.
    return f"{fence}{pad}{label}{pad}{fence}".replace("|", "\\|")


def write_results(out_dir: "str | Path", name: str, runs: Mapping[str, LocalizerRun],
                  meta: Mapping[str, Any] | None = None) -> dict[str, Path]:
    """``<name>.json`` (summaries, per-step scores, meta) and ``<name>.md`` (the table)."""
    out = Path(out_dir)
    payload = {"meta": dict(meta or {}), "results": {k: r.to_json() for k, r in runs.items()}}
    j = atomic_write_json(out / f"{name}.json", payload)
    m = atomic_write_text(out / f"{name}.md", markdown_table(summaries(runs)) + "\n")
    return {"json": j, "markdown": m}
