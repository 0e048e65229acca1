"""``weights/manifest.json``: the shipped checkpoints' configs, summarized machine-readably.

    python -m localizers.neural.manifest            # rewrite weights/manifest.json (atomically)
    python -m localizers.neural.manifest --check    # exit 1 if it is out of date

The manifest is derived from the checkpoints only (their configs and file sizes), so it
cannot say anything the ``.pt`` files do not; ``tests/test_neural.py`` checks that the
shipped one is up to date. Nothing in the package reads it: it is for people and tools
that want the list without loading torch.
"""

from __future__ import annotations

import argparse
import json
from importlib import resources
from pathlib import Path
from typing import Any

from beliefloc_gym.atomic import atomic_write_text

from .checkpoint import _WEIGHTS, load_checkpoint, shipped_names

__all__ = ["MANIFEST", "manifest_entry", "build_manifest", "manifest_text", "main"]

MANIFEST = "manifest.json"


def manifest_entry(checkpoint: str | Path) -> dict[str, Any]:
    """One checkpoint's manifest entry (file, size, architecture, data, command, metrics)."""
    obj = load_checkpoint(checkpoint)
    cfg, path = obj["config"], Path(obj["path"])
    training = cfg.get("training", {})
    trained_on = cfg["map"].get("name") if isinstance(cfg.get("map"), dict) else cfg.get("family")
    return {"file": path.name, "bytes": path.stat().st_size, "weights_dtype": cfg.get("weights_dtype"),
            "architecture": cfg["architecture"], "cell_size": cfg["cell_size"], "lidar": cfg["lidar"],
            "trained_on": trained_on, "command": training.get("command"), "note": training.get("note"),
            "validation": cfg.get("metrics"), "git": cfg.get("git")}


def build_manifest(names: list[str] | None = None) -> dict[str, dict[str, Any]]:
    """The manifest of the shipped checkpoints (or of ``names``), keyed by name."""
    return {n: manifest_entry(n) for n in (shipped_names() if names is None else names)}


def manifest_text(manifest: dict[str, Any]) -> str:
    return json.dumps(manifest, indent=1) + "\n"


def _manifest_path() -> Path:
    return Path(str(resources.files(_WEIGHTS).joinpath("weights", MANIFEST)))


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m localizers.neural.manifest", description=__doc__.split("\n\n")[0])
    p.add_argument("--check", action="store_true", help="only check that the shipped manifest is up to date")
    a = p.parse_args(argv)
    path, text = _manifest_path(), manifest_text(build_manifest())
    if a.check:
        ok = path.is_file() and path.read_text(encoding="utf-8") == text
        print(f"{path}: {'up to date' if ok else 'OUT OF DATE (run python -m localizers.neural.manifest)'}")
        return 0 if ok else 1
    atomic_write_text(path, text)
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
