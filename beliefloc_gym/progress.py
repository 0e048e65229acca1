"""Progress bars for long work: one helper, so every bar behaves the same way."""

from __future__ import annotations

from typing import Any, Iterable


def progress_bar(iterable: Iterable[Any] | None = None, *, enabled: bool = True, **kwargs: Any) -> Any:
    """A :class:`tqdm.tqdm` bar, drawn only when its stream is a terminal.

    ``enabled=False`` turns it off. In a redirected log (CI, ``> run.log``, ``nohup``) a bar's
    carriage-return redraws pile up into one unreadable line, so there it stays silent
    (tqdm's ``disable=None``); the iteration itself is unchanged."""
    from tqdm import tqdm

    return tqdm(iterable, disable=None if enabled else True, **kwargs)
