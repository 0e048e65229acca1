"""Run folders of ``beliefloc evaluate`` and ``beliefloc reproduce``, and how ``--resume``
reads them back.

``<name>.json`` (:func:`~beliefloc_gym.evaluation.write_results`) holds the meta and every
localizer's per-step scores; the beliefs kept for figures do not fit in it, so they go to
``<name>_beliefs.npz`` beside it. A resumed run gets both back and can draw every
localizer, not only the ones it ran itself.
"""

from __future__ import annotations

import hashlib
import json
import zipfile
from pathlib import Path
from typing import Any, Iterable, Mapping

import numpy as np

__all__ = ["save_runs", "load_runs", "remove_runs", "meta_changes", "covers", "episode_fingerprint",
           "source_sha256"]


def _beliefs_path(out: Path, name: str) -> Path:
    return out / f"{name}_beliefs.npz"


def save_runs(out: "str | Path", name: str, runs: Mapping[str, Any], meta: Mapping[str, Any]) -> dict[str, Path]:
    """Write ``<name>.json``/``.md`` and ``<name>_beliefs.npz``, each atomically."""
    from ..atomic import atomic_write
    from ..evaluation import write_results

    out = Path(out)
    beliefs = {f"{label}|{i}": b for label, r in runs.items() for i, b in r.beliefs.items()}
    # Beliefs first: a kill between the two writes leaves beliefs of a run the json does not
    # list yet (ignored on load), never a stale file that still holds a replaced run's beliefs.
    atomic_write(_beliefs_path(out, name), lambda f: np.savez_compressed(f, **beliefs))
    return write_results(out, name, runs, meta)


def load_runs(out: "str | Path", name: str) -> "tuple[dict[str, Any], dict[str, Any]] | None":
    """``(meta, runs)`` saved by :func:`save_runs`, the kept beliefs put back into the runs;
    None when ``<name>.json`` does not exist. A damaged file raises ValueError."""
    from ..evaluation import LocalizerRun

    out = Path(out)
    path = out / f"{name}.json"
    if not path.exists():
        return None
    try:
        saved = json.loads(path.read_text(encoding="utf-8"))
        meta = dict(saved["meta"])
        runs = {k: LocalizerRun.from_json(v) for k, v in saved["results"].items()}
        # every run scores the meta's n steps (a shorter one passed for a run of the episode)
        short = {k: r.cell_error.size for k, r in runs.items() if "n" in meta and r.cell_error.size != meta["n"]}
        if short:
            raise ValueError(f"runs of other lengths than the {meta['n']} steps of the meta: {short}")
    except (OSError, UnicodeDecodeError, ValueError, KeyError, TypeError, AttributeError) as exc:
        raise ValueError(f"{path} is damaged ({type(exc).__name__}: {exc})") from None
    bpath = _beliefs_path(out, name)
    shape = tuple(meta["map_shape"]) if isinstance(meta.get("map_shape"), list) else None
    if bpath.exists():
        try:
            with np.load(bpath, allow_pickle=False) as z:
                for key in z.files:
                    label, _, i = key.rpartition("|")
                    if label in runs:
                        b = z[key]
                        # a figure draws it on the map: another shape was a traceback there
                        if (b.ndim != 2 or (shape is not None and b.shape != shape)
                                or not np.issubdtype(b.dtype, np.floating) or not np.isfinite(b).all()):
                            raise ValueError(f"belief {key!r} is not a finite float map {shape or ''}: "
                                             f"{b.dtype} {b.shape}")
                        runs[label].beliefs[int(i)] = b
        except (OSError, ValueError, EOFError, zipfile.BadZipFile) as exc:
            raise ValueError(f"{bpath} is damaged ({type(exc).__name__}: {exc})") from None
    return meta, runs


def remove_runs(out: "str | Path", name: str) -> None:
    """Delete what :func:`save_runs` wrote for ``name`` (``--overwrite``), where it exists."""
    out = Path(out)
    for path in (out / f"{name}.json", out / f"{name}.md", _beliefs_path(out, name)):
        path.unlink(missing_ok=True)


def meta_changes(stored: Mapping[str, Any], meta: Mapping[str, Any], ignore: Iterable[str] = ()) -> list[str]:
    """Keys of ``meta`` whose stored value differs, compared as JSON (as they are stored)."""
    new = json.loads(json.dumps(dict(meta)))
    skip = set(ignore)
    return sorted(k for k in set(stored) | set(new) if k not in skip and stored.get(k) != new.get(k))


def covers(run: Any, keep: Iterable[int]) -> bool:
    """A stored run can be kept: it has the beliefs of every step the figures draw."""
    return all(int(i) in run.beliefs for i in keep)


def episode_fingerprint(episode: Any) -> dict[str, Any]:
    """Everything an episode's scores depend on besides the localizers, for ``--resume`` to
    compare: the map (name, shape, cell size, origin and a digest of its grid), the LiDAR the
    scans were made with, and a digest of the scans, poses and odometry themselves (a
    simulator, map file or dataset changed under the same name must not keep old scores)."""
    m = episode.map
    digest = hashlib.sha256()
    for a in (episode.scans, episode.poses, episode.odometry):
        digest.update(np.ascontiguousarray(a).tobytes())
    return {"map": m.name, "map_shape": list(m.shape), "cell_size": m.cell_size, "origin": list(m.origin),
            "map_sha256": hashlib.sha256(m.grid.tobytes()).hexdigest(), "lidar": episode.spec.to_dict(),
            "episode_sha256": digest.hexdigest()}


def source_sha256(loc: object) -> str | None:
    """Digest of the file a localizer was built from (a neural checkpoint), or None: --resume
    must not keep the scores of a checkpoint replaced under the same path since."""
    path = getattr(loc, "checkpoint_path", None)
    if path is None or not Path(path).is_file():
        return None
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()
