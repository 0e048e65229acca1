"""Progress bars for long work: one helper, so every bar behaves the same way."""

from __future__ import annotations

import sys
from typing import Any, Iterable, TextIO

#: In a log (not a terminal): seconds before a bar first shows, and between its lines.
LOG_INTERVAL_S = 30.0


class _Lines:
    """A stream for tqdm that turns each carriage-return redraw into one plain line."""

    def __init__(self, stream: TextIO) -> None:
        self.stream = stream
        self.last = ""

    def write(self, text: str) -> None:
        line = text.replace("\r", "").strip()
        if line and line != self.last:  # closing redraws the last state once more
            self.stream.write(line + "\n")
            self.last = line

    def flush(self) -> None:
        self.stream.flush()


def _is_terminal(stream: Any) -> bool:
    try:
        return bool(stream.isatty())
    except (AttributeError, ValueError):  # no isatty, or a closed stream
        return False


def progress_bar(iterable: Iterable[Any] | None = None, *, enabled: bool = True, **kwargs: Any) -> Any:
    """A :class:`tqdm.tqdm` bar (``kwargs`` are tqdm's); ``enabled=False`` turns it off.

    On a terminal it is tqdm's usual bar. In a log (CI, ``> run.log``, ``nohup``) a bar's
    carriage-return redraws would pile up into one unreadable line, so there a bar writes
    plain lines instead, and only for long work: the first after :data:`LOG_INTERVAL_S`
    seconds, then one per interval (pass ``delay`` / ``mininterval`` to change that)."""
    from tqdm import tqdm

    if not enabled:
        return tqdm(iterable, disable=True, **kwargs)
    stream = kwargs.pop("file", None) or sys.stderr
    if _is_terminal(stream):
        return tqdm(iterable, file=stream, **kwargs)
    kwargs.setdefault("delay", LOG_INTERVAL_S)
    kwargs.setdefault("mininterval", LOG_INTERVAL_S)
    # tqdm's monitor thread also redraws a stalled bar every maxinterval (10 s): one line per interval
    kwargs.setdefault("maxinterval", max(kwargs["mininterval"], LOG_INTERVAL_S))
    kwargs.pop("dynamic_ncols", None)
    total = kwargs.get("total", len(iterable) if hasattr(iterable, "__len__") else None)  # type: ignore[arg-type]
    if total is not None:  # a log line needs no bar graphic
        kwargs.setdefault("bar_format", "{l_bar}{n_fmt}/{total_fmt} [{elapsed}<{remaining}, {rate_fmt}{postfix}]")
    return tqdm(iterable, file=_Lines(stream), **kwargs)
