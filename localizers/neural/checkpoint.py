"""Checkpoints: one file, ``torch.save`` of plain data, read back with ``weights_only=True``.

    {"format": "beliefloc-neural", "version": 1,
     "config": {...JSON-serializable...},      # architecture, map or map family, cell size,
                                                # LidarSpec, scan normalization, git version, training
     "state_dict": {name: tensor},             # float32 (or float16 for shipped weights)
     "train_state": {...} | absent}            # optimizer/scheduler/RNG/epoch: resumable runs

Shipped checkpoints live in ``localizers/neural/weights/<name>.pt`` and are addressed by
name (``"paper-10x10"``, ``"general"``, ...). Every problem — a missing, truncated or
foreign file, a config that does not parse or holds a value of the wrong type, weights that
are not tensors or do not fit the architecture, an architecture whose inputs disagree with the
config's LidarSpec or map-feature settings — is a ``ValueError`` (``FileNotFoundError``
for a path that does not exist) naming the file and saying what was expected; a checkpoint
that is neither a name nor a path is a ``TypeError``.
"""

from __future__ import annotations

import json
import os
import subprocess
from importlib import resources
from pathlib import Path
from typing import Any, Mapping

import numpy as np
import torch

from beliefloc_gym.atomic import atomic_write
from beliefloc_gym.checks import check_int, check_real, real_array
from beliefloc_gym.lidar import LidarSpec

from .features import POLAR_OFFSETS, check_scan_norm, polar_feature_size
from .models import PaperNet, PolarNet, build_model

__all__ = ["FORMAT", "VERSION", "save_checkpoint", "load_checkpoint", "load_model", "shipped_names",
           "resolve_checkpoint", "git_version"]

FORMAT = "beliefloc-neural"
VERSION = 1
_WEIGHTS = "localizers.neural"


def git_version() -> str:
    """``git describe`` of the source tree (or the package version outside a checkout)."""
    here = Path(__file__).resolve().parent
    try:
        out = subprocess.run(["git", "describe", "--always", "--dirty", "--tags"], cwd=here,
                             capture_output=True, text=True, timeout=5)
        if out.returncode == 0 and out.stdout.strip():
            return out.stdout.strip()
    except (OSError, subprocess.SubprocessError):
        pass
    try:
        from importlib.metadata import version

        return f"beliefloc-gym {version('beliefloc-gym')}"
    except Exception:
        return "unknown"


def shipped_names() -> list[str]:
    """Names of the checkpoints shipped with the package."""
    d = resources.files(_WEIGHTS).joinpath("weights")
    try:
        return sorted(p.name[:-3] for p in d.iterdir() if p.name.endswith(".pt"))
    except (FileNotFoundError, NotADirectoryError):
        return []


def resolve_checkpoint(checkpoint: str | os.PathLike) -> Path:
    """A shipped name or a file path -> the file's path."""
    if not isinstance(checkpoint, (str, os.PathLike)):
        raise TypeError(f"checkpoint must be a shipped name ({', '.join(shipped_names())}) or the path of a .pt "
                        f"file, got {type(checkpoint).__name__} {checkpoint!r}")
    p = Path(checkpoint)
    if isinstance(checkpoint, str) and p.suffix == "" and os.sep not in checkpoint and "/" not in checkpoint:
        ref = resources.files(_WEIGHTS).joinpath("weights", f"{checkpoint}.pt")
        if not ref.is_file():
            raise ValueError(f"no shipped checkpoint named {checkpoint!r}; shipped: {', '.join(shipped_names())} "
                             "(or give the path of a .pt file)")
        return Path(str(ref))
    if p.is_dir():
        raise ValueError(f"checkpoint {p} is a directory; give the path of a .pt file in it")
    if not p.is_file():
        raise FileNotFoundError(f"checkpoint {p} does not exist")
    return p


def save_checkpoint(path: str | os.PathLike, model: torch.nn.Module, config: Mapping[str, Any], *,
                    train_state: Mapping[str, Any] | None = None, half: bool = False) -> Path:
    """Write a checkpoint atomically. ``half`` stores the weights as float16 (shipping)."""
    path = Path(path)
    try:
        cfg = json.loads(json.dumps(config))
    except (TypeError, ValueError) as exc:
        raise ValueError(f"checkpoint config must be JSON-serializable: {exc}") from None
    sd = {k: v.detach().to("cpu").clone() for k, v in model.state_dict().items()}
    if half:
        sd = {k: v.half() if v.is_floating_point() else v for k, v in sd.items()}
    cfg["weights_dtype"] = "float16" if half else "float32"
    obj: dict[str, Any] = {"format": FORMAT, "version": VERSION, "config": cfg, "state_dict": sd}
    if train_state is not None:
        obj["train_state"] = dict(train_state)
    return atomic_write(path, lambda f: torch.save(obj, f))


def load_checkpoint(checkpoint: str | os.PathLike) -> dict[str, Any]:
    """Read and check a checkpoint (weights_only=True); returns the dict. Its architecture is
    checked when :func:`load_model` builds the network."""
    path = resolve_checkpoint(checkpoint)
    try:
        obj = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:
        raise ValueError(f"{path}: not a readable neural-localizer checkpoint "
                         f"({type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''})") from None
    if not isinstance(obj, dict) or obj.get("format") != FORMAT:
        raise ValueError(f"{path}: not a {FORMAT} checkpoint (a bare state dict or another program's file?)")
    version = obj.get("version")
    if isinstance(version, bool) or not isinstance(version, int):
        raise ValueError(f"{path}: checkpoint version is {version!r}; expected an integer")
    if version > VERSION:
        raise ValueError(f"{path}: checkpoint version {version} is newer than this code ({VERSION})")
    if version < 1:     # every checkpoint this code wrote says 1 or more: none or 0 was read as current
        raise ValueError(f"{path}: checkpoint version {version} was never written by this program; "
                         f"expected 1 to {VERSION}")
    cfg, sd = obj.get("config"), obj.get("state_dict")
    if not isinstance(cfg, dict) or not isinstance(sd, dict):
        raise ValueError(f"{path}: checkpoint lacks its config or state_dict")
    _check_config(path, cfg)
    bad = sorted(str(k) for k, v in sd.items() if not isinstance(v, torch.Tensor))
    if bad:
        raise ValueError(f"{path}: state_dict entries {bad[:4]} are not tensors; expected {{name: tensor}}")
    obj["path"] = str(path)
    return obj


def _check_config(path: Path, cfg: dict[str, Any]) -> None:
    """The parts of a config the localizer reads besides the architecture, checked here so
    that a bad value is a ValueError naming the file, not an AttributeError (or a ValueError
    that does not say where it came from) in the localizer."""
    for key in ("architecture", "lidar", "scan_norm", "cell_size"):
        if key not in cfg:
            raise ValueError(f"{path}: checkpoint config lacks {key!r}")
    lidar = cfg["lidar"]
    if not isinstance(lidar, dict):
        raise ValueError(f"{path}: checkpoint config 'lidar' is {lidar!r}; expected a dict of LidarSpec fields")
    try:
        LidarSpec.from_dict(lidar)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{path}: checkpoint config 'lidar' is not a valid LidarSpec: {exc}") from None
    try:
        check_scan_norm(cfg["scan_norm"])
    except ValueError as exc:
        raise ValueError(f"{path}: checkpoint config 'scan_norm': {exc}") from None
    try:
        check_real("cell_size", cfg["cell_size"], 0.0, low_open=True)
    except (TypeError, ValueError):
        raise ValueError(f"{path}: checkpoint config 'cell_size' is {cfg['cell_size']!r}; "
                         f"expected a number of metres > 0") from None
    if "map" in cfg:
        _check_map(path, cfg["map"])
    arch = cfg["architecture"]
    # a malformed architecture is build_model's to describe (load_model names the file)
    if isinstance(arch, Mapping) and arch.get("kind") == "polar":
        feats = cfg.get("features")
        try:
            ok = isinstance(feats, dict) and all(check_int(k, feats.get(k), 1) for k in ("sectors", "sub"))
        except (TypeError, ValueError):
            ok = False
        if not ok or feats["sectors"] != arch.get("sectors"):
            raise ValueError(f"{path}: checkpoint config 'features' is {feats!r}; a polar network needs "
                             f"{{'sectors': {arch.get('sectors')!r} (as its architecture), 'sub': an integer >= 1}}")
        # The map features are computed at the sample points of features.POLAR_OFFSETS; a
        # network trained at other points would get features it never saw, without an error.
        stored = feats.get("offsets")
        if stored is not None and not _same_offsets(stored):
            raise ValueError(f"{path}: the network was trained on map features sampled at {stored!r}, this "
                             f"version samples them at {[list(o) for o in POLAR_OFFSETS]!r} "
                             "(features.POLAR_OFFSETS); use the version that made it or retrain")


def _same_offsets(stored: Any) -> bool:
    try:
        return np.array_equal(np.asarray(stored, dtype=np.float64), np.asarray(POLAR_OFFSETS, dtype=np.float64))
    except (TypeError, ValueError):
        return False


def _check_map(path: Path, m: Any) -> None:
    """A paper network's training map, which the localizer compares with the map it gets: a
    dict whose ``grid`` (if any) is a 2-D 0/1 grid (whether it fits the network is the
    architecture's and the weights' to say)."""
    expected = "a dict whose 'grid' is a 2-D list of 0 (free) and 1 (occupied)"
    if not isinstance(m, dict):
        raise ValueError(f"{path}: checkpoint config 'map' is {type(m).__name__} {repr(m)[:60]}; expected {expected}")
    if m.get("grid") is None:       # none stored: nothing to compare
        return
    try:
        grid = real_array(m["grid"], "grid")
    except (TypeError, ValueError):
        grid = None
    if grid is None or grid.ndim != 2:
        got = f"{type(m['grid']).__name__} {repr(m['grid'])[:60]}"
    elif not np.isin(grid, (0, 1)).all():
        got = f"a {grid.shape[0]}x{grid.shape[1]} grid with values other than 0 and 1"
    else:
        return
    raise ValueError(f"{path}: checkpoint config 'map' 'grid' is {got}; expected {expected}")


def load_model(checkpoint: str | os.PathLike | Mapping[str, Any]) -> tuple[torch.nn.Module, dict[str, Any]]:
    """Build the network of a checkpoint (a name, a path, or the dict :func:`load_checkpoint`
    returned) and load its weights (float32, eval mode)."""
    obj = checkpoint if isinstance(checkpoint, Mapping) else load_checkpoint(checkpoint)
    where = obj.get("path", "checkpoint")
    cfg = obj["config"]
    try:
        model = build_model(cfg["architecture"])
    except ValueError as exc:
        raise ValueError(f"{where}: checkpoint config 'architecture': {exc}") from None
    sd = {k: (v.float() if v.is_floating_point() else v) for k, v in obj["state_dict"].items()}
    own = model.state_dict()
    missing = sorted(set(own) - set(sd))
    extra = sorted(set(sd) - set(own))
    wrong = sorted(k for k in set(own) & set(sd) if tuple(own[k].shape) != tuple(sd[k].shape))
    if missing or extra or wrong:
        detail = "; ".join(x for x in (
            f"missing {missing[:4]}" if missing else "",
            f"unexpected {extra[:4]}" if extra else "",
            "shape mismatch " + ", ".join(f"{k} {tuple(sd[k].shape)} vs {tuple(own[k].shape)}" for k in wrong[:4])
            if wrong else "") if x)
        raise ValueError(f"{where}: weights do not fit the {cfg['architecture'].get('kind')} architecture "
                         f"in its config ({detail})")
    _check_inputs(where, model, cfg)
    model.load_state_dict(sd)
    model.eval()
    return model, cfg


def _check_inputs(where: Any, model: torch.nn.Module, cfg: Mapping[str, Any]) -> None:
    """The network's input sizes against what the localizer will feed it: the config's
    LidarSpec bins (both networks) and, for a polar network, its map features' ``sub``. A
    config that disagrees with its own architecture failed only at ``reset`` or the first
    update, with torch's shape error or numpy's reshape error and no file name."""
    bins = LidarSpec.from_dict(cfg["lidar"]).bins
    arch = cfg["architecture"]
    if isinstance(model, PaperNet):
        if model.bins != bins:
            raise ValueError(f"{where}: the network takes {model.bins}-bin scans (config 'architecture' 'bins') "
                             f"but its config 'lidar' has {bins} bins; expected the same number")
    elif isinstance(model, PolarNet):
        a, sub = model.sectors, cfg["features"]["sub"]
        want = 2 * bins // a if bins % a == 0 else None
        if arch.get("scan_features") != want:
            raise ValueError(f"{where}: the network takes {arch.get('scan_features')!r} values per scan sector "
                             f"(config 'architecture' 'scan_features'); {a} sectors of its config 'lidar' "
                             f"{bins} bins give " + (f"{want}" if want else "no whole number of bins a sector"))
        if arch.get("map_features") != polar_feature_size(sub):
            raise ValueError(f"{where}: the network takes {arch.get('map_features')!r} map features per cell and "
                             f"sector (config 'architecture' 'map_features'); its config 'features' 'sub' {sub} "
                             f"gives {polar_feature_size(sub)} (features.polar_feature_size)")
