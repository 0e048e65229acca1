"""Atomic file writes: write a temp file in the target folder, then rename over the target.
A crash never leaves a half-written result behind, and readers see the old or the new file.

This is the package's one temp-file + rename helper: dataset shards and manifests
(:mod:`beliefloc_gym.data.format`), checkpoints (``localizers.neural.checkpoint``), reports,
figures and result tables all go through :func:`atomic_write`."""

from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path
from typing import Any, Callable

__all__ = ["atomic_write", "atomic_write_text", "atomic_write_json"]


def _umask() -> int:
    old = os.umask(0)
    os.umask(old)
    return old


# What open() would give a new file; mkstemp creates it 0600, which would make results,
# shards and checkpoints unreadable to other users after the rename.
_MODE = 0o666 & ~_umask()


def atomic_write(path: "str | Path", write: Callable[[Any], None], mode: str = "wb") -> Path:
    """Call ``write(fileobj)`` on a temp file next to ``path``, then rename it to ``path``.

    ``mode`` is ``"wb"`` (binary; e.g. ``lambda f: np.savez(f, ...)`` or ``torch.save(obj, f)``)
    or ``"w"`` (UTF-8 text). The parent folder is created if needed; on any error the temp
    file is removed and ``path`` is left as it was."""
    if mode not in ("wb", "w"):
        raise ValueError(f"atomic_write mode must be 'wb' or 'w', got {mode!r}")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, mode, **({"encoding": "utf-8"} if mode == "w" else {})) as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, _MODE)
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise
    return path


def atomic_write_text(path: "str | Path", text: str) -> Path:
    """Write ``text`` (UTF-8) to ``path`` atomically."""
    if not isinstance(text, str):
        raise TypeError(f"atomic_write_text needs a str, got {type(text).__name__}")
    return atomic_write(path, lambda f: f.write(text), mode="w")


def atomic_write_json(path: "str | Path", obj: Any, *, indent: int = 2) -> Path:
    """Write ``obj`` as JSON (numpy scalars/arrays and paths converted) atomically."""
    return atomic_write_text(path, json.dumps(obj, indent=indent, sort_keys=False, default=_default) + "\n")


def _default(o: Any) -> Any:
    import numpy as np

    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, Path):
        return str(o)
    raise TypeError(f"not JSON-serializable: {type(o).__name__}")
