"""Training the neural localizers: seeded, resumable, with early stopping and an LR schedule.

* :func:`train_paper` — the paper network on a single-map dataset. Losses: ``"mse"`` on the
  softmax vs. a smoothed one-hot label (the paper's default), ``"kl"`` (KL divergence to the
  same smoothed label, i.e. cross-entropy on log-probabilities) and ``"ce"`` (cross-entropy
  with the hard label).
* :func:`train_polar` — the generalizing network on a map-family dataset: negative
  log-likelihood of the true cell; validation on held-out *maps* (on held-out samples when
  the dataset has one map).

Both split off a validation set, keep the checkpoint with the best validation loss at
``out`` and the full training state (model, optimizer, scheduler, RNG states, history)
at ``<out>.last.pt`` after every epoch, so ``resume=True`` continues an interrupted run
exactly. Early stopping: ``patience`` epochs without a validation improvement;
``ReduceLROnPlateau`` halves the learning rate after ``lr_patience`` such epochs.
"""

from __future__ import annotations

import functools
import hashlib
import math
import time
import warnings
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Callable, Mapping

import numpy as np
import torch
from torch.nn import functional as F

from beliefloc_gym.checks import check_bool, check_int, check_real
from beliefloc_gym.data.format import Dataset
from beliefloc_gym.metrics import cell_error
from beliefloc_gym.progress import progress_bar

from .checkpoint import git_version, load_checkpoint, save_checkpoint
from .features import (dequantize_map_features, normalize_scans, polar_map_features, quantize_map_features,
                       scan_norm_config, scan_sector_features)
from .models import PaperNet, PolarNet

__all__ = ["TrainOptions", "train_paper", "train_polar", "paper_map_tensor", "smoothed_labels",
           "TrainResult", "last_path"]


def _held_out(n: int, val_fraction: float) -> int:
    """Samples of ``n`` held out for validation: ``val_fraction`` of them, at least one when
    the fraction is not 0, and never all (a ValueError)."""
    n_val = int(round(val_fraction * n))
    if val_fraction > 0 and n_val == 0:
        n_val = 1
    if n_val >= n:
        raise ValueError(f"no training samples left after a {val_fraction} validation split of {n}")
    return n_val


def _validation_note(held_out: str | None) -> str:
    """What the ``val_*`` metrics of a run were computed on, for its config; without a
    held-out set (``val_fraction=0``) a warning, as they are then training metrics."""
    if held_out is not None:
        return held_out
    warnings.warn("training without a held-out set (val_fraction=0): the val_* metrics, early stopping, the "
                  "learning-rate schedule and the kept best checkpoint are computed on the training data",
                  stacklevel=4)     # _validation_note < train_* < its torch-state wrapper < the caller
    return "the training data (no held-out set)"


@dataclass
class TrainOptions:
    epochs: int = 2000
    batch_size: int = 64
    lr: float = 1e-3
    weight_decay: float = 0.0
    val_fraction: float = 0.1
    patience: int = 60
    lr_patience: int = 20
    lr_factor: float = 0.5
    min_lr: float = 1e-5
    seed: int = 0
    max_minutes: float | None = None
    threads: int | None = None
    progress: bool = True

    def __post_init__(self) -> None:
        self.check()

    def check(self) -> None:
        try:
            for name, low in (("epochs", 1), ("batch_size", 1), ("patience", 1), ("lr_patience", 0)):
                check_int(name, getattr(self, name), low)
            if self.threads is not None:
                check_int("threads", self.threads, 1)   # None: torch's own setting
            check_int("seed", self.seed, 0, 2**64 - 1)  # what numpy and torch both take
            # ReduceLROnPlateau multiplies the LR by lr_factor: 0 or less would zero or negate it
            check_real("lr_factor", self.lr_factor, 0.0, 1.0, low_open=True, high_open=True)
            check_real("min_lr", self.min_lr, 0.0)
            check_real("weight_decay", self.weight_decay, 0.0)
            if self.max_minutes is not None:
                check_real("max_minutes", self.max_minutes, 0.0, low_open=True, unit="minutes")
            # compared with bare operators, "0.1" and None were TypeErrors naming neither field
            # ("'<=' not supported between instances of 'float' and 'str'") and lr=True was 1.0
            check_real("val_fraction", self.val_fraction, 0.0, 1.0, high_open=True)
            check_real("lr", self.lr, 0.0, low_open=True)
        except TypeError as exc:        # options come from the CLI too: one kind of error
            raise ValueError(str(exc)) from None


@dataclass
class TrainResult:
    best_path: Path
    best_epoch: int
    best_val: float
    epochs_run: int
    stopped: str
    history: list[dict[str, float]] = field(default_factory=list)


def last_path(out: str | Path) -> Path:
    out = Path(out)
    return out.with_name(out.stem + ".last.pt")


def _fingerprint(ds: Dataset) -> dict[str, Any]:
    """What a run trains on, for ``resume`` to compare: every array of the dataset (it hashed
    the poses and the first 64 maps only, so a dataset with other scans resumed)."""
    h = hashlib.sha256()
    for a in (ds.scans, ds.poses, ds.cells, ds.map_index, ds.origins, *ds.grids):
        h.update(np.ascontiguousarray(a).tobytes())
    h.update(repr((float(ds.cell_size), ds.spec.to_dict())).encode())
    return {"n": len(ds), "n_maps": ds.n_maps, "sha256": h.hexdigest()[:16]}


def paper_map_tensor(grid: np.ndarray) -> torch.Tensor:
    """The map as the paper network sees it: the grid itself (1 = occupied, row 0 = lowest y).

    The original code fed a scrambled copy of the map; this is the fix, used by training and
    by :class:`~localizers.neural.NeuralLocalizer` alike."""
    return torch.from_numpy(np.array(grid, dtype=np.float32))


def smoothed_labels(cells_flat: torch.Tensor, free: torch.Tensor, eps: float) -> torch.Tensor:
    """``(N, H*W)``: ``1 - eps`` on the true cell plus ``eps`` spread uniformly over free cells."""
    n, hw = cells_flat.shape[0], free.shape[0]
    y = torch.zeros(n, hw)
    y[torch.arange(n), cells_flat] = 1.0 - eps
    return y + eps * (free.float() / free.float().sum())[None, :]


# ---------------------------------------------------------------------------- generic loop
class _Loop:
    """Epoch loop with validation, ReduceLROnPlateau, early stopping and resumable state."""

    def __init__(self, model: torch.nn.Module, config: dict[str, Any], opts: TrainOptions, out: Path,
                 resume: bool, lr: float) -> None:
        self.model, self.config, self.opts, self.out = model, config, opts, Path(out)
        self.opt = torch.optim.Adam(model.parameters(), lr=lr, weight_decay=opts.weight_decay)
        self.sched = torch.optim.lr_scheduler.ReduceLROnPlateau(self.opt, factor=opts.lr_factor,
                                                                patience=opts.lr_patience, min_lr=opts.min_lr)
        self.gen = torch.Generator().manual_seed(opts.seed)
        self.np_rng = np.random.default_rng(opts.seed)
        self.epoch, self.best, self.best_epoch, self.bad = 0, math.inf, 0, 0
        self.history: list[dict[str, float]] = []
        self.last = last_path(out)
        if resume and self.last.is_file():
            self._restore()
        elif resume:
            print(f"no {self.last} to resume from; starting a new run")

    def _state(self) -> dict[str, Any]:
        return {"epoch": self.epoch, "best": self.best, "best_epoch": self.best_epoch, "bad": self.bad,
                "history": self.history, "optimizer": self.opt.state_dict(), "scheduler": self.sched.state_dict(),
                "torch_rng": torch.get_rng_state(), "gen_rng": self.gen.get_state(),
                "np_rng": _np_state(self.np_rng)}

    def _restore(self) -> None:
        obj = load_checkpoint(self.last)
        if "train_state" not in obj:
            raise ValueError(f"{self.last} holds no training state to resume from")
        old, new = _resume_key(obj["config"]), _resume_key(self.config)
        if old != new:
            keys = sorted(k for k in set(old) | set(new) if old.get(k) != new.get(k))
            keys += sorted(f"training.{k}" for k in set(old.get("training", {})) | set(new.get("training", {}))
                           if old.get("training", {}).get(k) != new.get("training", {}).get(k))
            if "sha1" in old.get("training", {}).get("dataset", {}):
                # fingerprinted by poses and maps only, before every array was hashed (a01f4ac)
                raise ValueError(f"cannot resume {self.last}: it was started by an earlier version, whose "
                                 "dataset fingerprint cannot be compared with this one; start the run again")
            raise ValueError(f"cannot resume {self.last}: it was trained with different settings "
                             f"(differs in: {', '.join(keys)})")
        self.model.load_state_dict(obj["state_dict"])
        st = obj["train_state"]
        self.opt.load_state_dict(st["optimizer"])
        self.sched.load_state_dict(st["scheduler"])
        torch.set_rng_state(st["torch_rng"])
        self.gen.set_state(st["gen_rng"])
        self.np_rng.bit_generator.state = _np_unstate(st["np_rng"])
        self.epoch, self.best, self.best_epoch, self.bad = st["epoch"], st["best"], st["best_epoch"], st["bad"]
        self.history = list(st["history"])
        print(f"resumed from {self.last} after epoch {self.epoch} (best val {self.best:.5f} at epoch {self.best_epoch})")

    def run(self, train_epoch: Callable[[], float], validate: Callable[[], dict[str, float]],
            n_steps: int) -> TrainResult:

        opts = self.opts
        t0 = time.monotonic()
        stopped = "epochs"
        if self.bad >= opts.patience:
            stopped = "early-stopping"
        bar = progress_bar(total=opts.epochs, initial=self.epoch, unit="epoch", desc="train",
                           enabled=opts.progress, dynamic_ncols=True)
        try:
            while self.epoch < opts.epochs and self.bad < opts.patience:
                self.model.train()
                tr = train_epoch()
                self.model.eval()
                with torch.no_grad():
                    val = validate()
                self.epoch += 1
                vloss = val["val_loss"]
                self.sched.step(vloss)
                lr = self.opt.param_groups[0]["lr"]
                rec = {"epoch": self.epoch, "train_loss": tr, **val, "lr": lr}
                self.history.append(rec)
                improved = vloss < self.best - 1e-12 * abs(self.best if math.isfinite(self.best) else 1)
                if improved:
                    self.best, self.best_epoch, self.bad = vloss, self.epoch, 0
                    cfg = {**self.config, "metrics": {**rec, "best_epoch": self.epoch}}
                    save_checkpoint(self.out, self.model, cfg)
                else:
                    self.bad += 1
                save_checkpoint(self.last, self.model, self.config, train_state=self._state())
                bar.update(1)
                bar.set_postfix(loss=f"{tr:.4g}", val=f"{vloss:.4g}", best=f"{self.best:.4g}@{self.best_epoch}",
                                lr=f"{lr:.1e}", **{k[4:]: f"{v:.3g}" for k, v in val.items()
                                                    if k.startswith("val_") and k != "val_loss"})
                if opts.max_minutes is not None and time.monotonic() - t0 > 60 * opts.max_minutes:
                    stopped = "time-limit"
                    break
            else:
                stopped = "early-stopping" if self.bad >= opts.patience else "epochs"
        finally:
            bar.close()
        return TrainResult(self.out, self.best_epoch, self.best, self.epoch, stopped, self.history)


# May change when resuming: how long to go on and how to run, not what is learned.
_RESUMABLE = {"epochs", "max_minutes", "progress", "threads", "patience", "args", "data", "command"}


def _resume_key(cfg: dict[str, Any]) -> dict[str, Any]:
    out = {k: v for k, v in cfg.items() if k not in ("git", "weights_dtype", "metrics")}
    out["training"] = {k: v for k, v in cfg.get("training", {}).items() if k not in _RESUMABLE}
    return out


def _np_state(rng: np.random.Generator) -> dict[str, Any]:
    st = rng.bit_generator.state
    return {"bit_generator": st["bit_generator"], "state": str(st["state"]["state"]),
            "inc": str(st["state"]["inc"]), "has_uint32": st["has_uint32"], "uinteger": st["uinteger"]}


def _np_unstate(d: dict[str, Any]) -> dict[str, Any]:
    return {"bit_generator": d["bit_generator"], "state": {"state": int(d["state"]), "inc": int(d["inc"])},
            "has_uint32": d["has_uint32"], "uinteger": d["uinteger"]}


def _cell_errors(bel: np.ndarray, cells: np.ndarray) -> np.ndarray:
    """Per-belief cell error of a validation batch; NaN for a belief with NaN/inf (a
    diverging network: NaN never improves, so early stopping ends the run instead of the
    metric's ValueError)."""
    ok = np.isfinite(bel).all(axis=(1, 2))
    out = np.full(len(bel), np.nan)
    if ok.any():
        out[ok] = cell_error(bel[ok], cells[ok])
    return out


def _threads(opts: TrainOptions) -> None:
    if opts.threads is not None:
        torch.set_num_threads(int(opts.threads))
    torch.manual_seed(opts.seed)


def _restores_torch_state(fn: Callable[..., TrainResult]) -> Callable[..., TrainResult]:
    """Training sets torch's thread count and seeds its global RNG (:func:`_threads`); the
    caller gets both back as they were, also on errors."""
    @functools.wraps(fn)
    def wrapper(*args: Any, **kwargs: Any) -> TrainResult:
        threads = torch.get_num_threads()
        with torch.random.fork_rng(devices=[]):
            try:
                return fn(*args, **kwargs)
            finally:
                torch.set_num_threads(threads)
    return wrapper


# ---------------------------------------------------------------------------- paper network
def paper_config(ds: Dataset, *, loss: str, activation: str, dropout: float, mask_occupied: bool,
                 label_smoothing: float, opts: TrainOptions, extra: dict[str, Any] | None = None) -> dict[str, Any]:
    m = ds.map
    h, w = m.shape
    return {
        "architecture": {"kind": "paper", "bins": ds.spec.bins, "height": h, "width": w,
                         "activation": activation, "dropout": dropout, "mask_occupied": mask_occupied},
        "map": {"name": m.name, "grid": m.grid.tolist(), "cell_size": m.cell_size, "origin": list(m.origin)},
        "cell_size": m.cell_size,
        "lidar": ds.spec.to_dict(),
        "scan_norm": scan_norm_config(ds.spec.max_range),
        "training": {"loss": loss, "label_smoothing": label_smoothing, **asdict(opts),
                     "dataset": _fingerprint(ds), **(extra or {})},
        "git": git_version(),
    }


def _paper_loss(kind: str, logits: torch.Tensor, target: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
    if kind == "mse":
        return F.mse_loss(torch.softmax(logits, dim=1), target)
    if kind == "kl":
        return (torch.xlogy(target, target) - target * torch.log_softmax(logits, dim=1)).sum(1).mean()
    if kind == "ce":
        return F.cross_entropy(logits, y)
    raise ValueError(f"loss must be 'mse', 'kl' or 'ce', got {kind!r}")


def roll_scans(x: torch.Tensor, gen: torch.Generator) -> torch.Tensor:
    """Each scan cyclically shifted by a random number of bins: the scan the robot would see
    at the same position with its heading turned by that many bins (exact for one ray per
    bin centre), and the cell label does not change."""
    n, bins = x.shape
    shift = torch.randint(0, bins, (n, 1), generator=gen)
    idx = (torch.arange(bins)[None, :] + shift) % bins
    return torch.gather(x, 1, idx)


@_restores_torch_state
def train_paper(ds: Dataset, out: str | Path, *, loss: str = "mse", activation: str = "tanh",
                dropout: float = 0.1, mask_occupied: bool = False, label_smoothing: float = 0.05,
                augment_rotations: bool = False, opts: TrainOptions | None = None, resume: bool = False,
                extra_config: dict[str, Any] | None = None) -> TrainResult:
    """Train the paper network on a single-map dataset; best checkpoint at ``out``.

    ``augment_rotations``: train on randomly rotated copies of the scans (random cyclic
    shifts, see :func:`roll_scans`), which the paper did not do; it needs an exact sensor
    (one ray per bin centre) and multiplies the effective data by the number of bins."""
    opts = opts or TrainOptions()
    opts.check()
    if loss not in ("mse", "kl", "ce"):
        raise ValueError(f"loss must be 'mse', 'kl' or 'ce', got {loss!r}")
    try:
        label_smoothing = check_real("label_smoothing", label_smoothing, 0.0, 1.0, high_open=True)
        # torch's Dropout takes NaN and fails at the first training step; 1 drops the whole layer
        dropout = check_real("dropout", dropout, 0.0, 1.0, high_open=True)
        mask_occupied = check_bool("mask_occupied", mask_occupied)          # "no" was True
        augment_rotations = check_bool("augment_rotations", augment_rotations)
    except TypeError as exc:            # as TrainOptions: one kind of error
        raise ValueError(str(exc)) from None
    _threads(opts)
    m = ds.map  # ValueError for a map family
    h, w = m.shape
    if augment_rotations and ds.spec.rays is not None:
        raise ValueError("augment_rotations needs one ray per bin centre (LidarSpec.rays=None)")
    cfg = paper_config(ds, loss=loss, activation=activation, dropout=dropout, mask_occupied=mask_occupied,
                       label_smoothing=label_smoothing, opts=opts,
                       extra={"augment_rotations": bool(augment_rotations), **(extra_config or {})})
    model = PaperNet(ds.spec.bins, h, w, activation, dropout, mask_occupied)
    perm = np.random.default_rng(opts.seed).permutation(len(ds))
    n_val = _held_out(len(ds), opts.val_fraction)
    cfg["training"]["validation"] = _validation_note("held-out samples" if n_val else None)
    loop = _Loop(model, cfg, opts, Path(out), resume, opts.lr)

    x = torch.as_tensor(normalize_scans(ds.scans, cfg["scan_norm"]))
    y = torch.as_tensor(ds.cells[:, 0] * w + ds.cells[:, 1], dtype=torch.long)
    free = torch.as_tensor(m.free_mask.ravel())
    occupied = ~free
    target_all = smoothed_labels(y, free, label_smoothing)
    map_t = paper_map_tensor(m.grid)                          # the TRUE map (original bug: scrambled)
    val_idx, tr_idx = torch.as_tensor(perm[:n_val]), torch.as_tensor(perm[n_val:])
    eval_idx = val_idx if n_val else tr_idx

    def train_epoch() -> float:
        order = tr_idx[torch.randperm(len(tr_idx), generator=loop.gen)]
        total, count = 0.0, 0
        for i in range(0, len(order), opts.batch_size):
            b = order[i:i + opts.batch_size]
            xb = roll_scans(x[b], loop.gen) if augment_rotations else x[b]
            logits = model(xb, model.map_features(map_t), occupied)
            lo = _paper_loss(loss, logits, target_all[b], y[b])
            loop.opt.zero_grad(set_to_none=True)
            lo.backward()
            loop.opt.step()
            total += float(lo.detach()) * len(b)
            count += len(b)
        return total / count

    def validate() -> dict[str, float]:
        logits = torch.cat([model(x[eval_idx[i:i + 4096]], model.map_features(map_t), occupied)
                            for i in range(0, len(eval_idx), 4096)])
        vloss = float(_paper_loss(loss, logits, target_all[eval_idx], y[eval_idx]))
        lp = torch.log_softmax(logits.masked_fill(occupied, float("-inf")), dim=1)
        nll = float(-lp[torch.arange(len(eval_idx)), y[eval_idx]].clamp_min(math.log(1e-12)).mean())
        bel = lp.exp().reshape(-1, h, w).numpy()
        ce = float(np.mean(_cell_errors(bel, ds.cells[eval_idx.numpy()])))
        return {"val_loss": vloss, "val_nll": nll, "val_cell_error": ce}

    steps = -(-len(tr_idx) // opts.batch_size)
    return loop.run(train_epoch, validate, steps)


# ---------------------------------------------------------------------------- generalizing network
# The shipped `general` network (see the cost note in models.py for why 8 sectors; `general-wide`
# is sectors 12, sub 6, channels 12, hidden 96).
POLAR_DEFAULTS = {"sectors": 8, "sub": 9, "channels": 8, "hidden": 64, "scan_convs": 2}


def _polar_arch(arch: Mapping[str, Any], bins: int) -> dict[str, int]:
    """``arch`` over :data:`POLAR_DEFAULTS`, checked: every size a network can be built and
    trained with (``scan_convs`` 0 = no convolutions), ``sectors`` a divisor of the scan bins."""
    if not isinstance(arch, Mapping):
        raise TypeError(f"arch must be a dict of {sorted(POLAR_DEFAULTS)}, got {type(arch).__name__} {arch!r}")
    unknown = sorted(set(arch) - set(POLAR_DEFAULTS))
    if unknown:
        raise ValueError(f"unknown polar architecture option(s) {unknown}; known: {sorted(POLAR_DEFAULTS)}")
    a = {k: check_int(k, v, 0 if k == "scan_convs" else 1) for k, v in {**POLAR_DEFAULTS, **arch}.items()}
    if bins % a["sectors"]:
        raise ValueError(f"sectors must divide the {bins} scan bins (a sector is a whole number of bins), "
                         f"got {a['sectors']}")
    return a


def polar_config(ds: Dataset, *, arch: dict[str, Any], opts: TrainOptions, maps_per_batch: int,
                 extra: dict[str, Any] | None = None) -> dict[str, Any]:
    a = _polar_arch(arch, ds.spec.bins)
    sectors = a["sectors"]
    from .features import POLAR_OFFSETS, polar_feature_size

    return {
        "architecture": {"kind": "polar", "sectors": sectors, "scan_features": 2 * ds.spec.bins // sectors,
                         "map_features": polar_feature_size(a["sub"]), "channels": int(a["channels"]),
                         "hidden": int(a["hidden"]), "scan_convs": int(a["scan_convs"])},
        "features": {"sectors": sectors, "sub": int(a["sub"]), "offsets": [list(o) for o in POLAR_OFFSETS]},
        "family": ds.meta.get("config", {}).get("family") or ds.meta.get("family"),
        "cell_size": ds.cell_size,
        "lidar": ds.spec.to_dict(),
        "scan_norm": scan_norm_config(ds.spec.max_range),
        "training": {"loss": "nll", "maps_per_batch": maps_per_batch, **asdict(opts),
                     "dataset": _fingerprint(ds), **(extra or {})},
        "git": git_version(),
    }


class _PolarData:
    """Per-map cached polar features (uint8) and per-sample free-cell labels."""

    def __init__(self, ds: Dataset, sectors: int, sub: int, progress: bool) -> None:

        self.ds = ds
        self.feats: list[torch.Tensor] = []
        self.free_index: list[np.ndarray] = []
        self.free_flat: list[np.ndarray] = []
        lookup = []
        for k in progress_bar(range(ds.n_maps), enabled=progress, desc="map features", unit="map", leave=False):
            g = ds.grids[k]
            pf = polar_map_features(g, ds.cell_size, ds.spec.max_range, sectors, sub, tuple(ds.origins[k]),
                                    min_range=ds.spec.min_range)
            free = np.flatnonzero(g.ravel() == 0)
            self.feats.append(torch.from_numpy(quantize_map_features(pf.reshape(-1, *pf.shape[2:])[free])))
            idx = np.full(g.size, -1, dtype=np.int64)
            idx[free] = np.arange(free.size)
            lookup.append(idx)
            self.free_flat.append(free)
        w = np.array([g.shape[1] for g in ds.grids])
        flat = ds.cells[:, 0] * w[ds.map_index] + ds.cells[:, 1]
        self.label = np.array([lookup[k][f] for k, f in zip(ds.map_index, flat)], dtype=np.int64)
        if np.any(self.label < 0):
            raise ValueError("some samples lie in occupied cells of their map")
        self.sectors = sectors
        self.by_map = [np.flatnonzero(ds.map_index == k) for k in range(ds.n_maps)]

    def map_feats(self, k: int) -> torch.Tensor:
        return dequantize_map_features(self.feats[k])

    def scans(self, idx: np.ndarray) -> torch.Tensor:
        return torch.from_numpy(scan_sector_features(self.ds.scans[idx], self.ds.spec.max_range, self.sectors))


@_restores_torch_state
def train_polar(ds: Dataset, out: str | Path, *, arch: dict[str, Any] | None = None,
                opts: TrainOptions | None = None, maps_per_batch: int = 8, resume: bool = False,
                extra_config: dict[str, Any] | None = None) -> TrainResult:
    """Train the generalizing network on a (map-family) dataset; validation on held-out maps
    (a dataset of one map: on a ``val_fraction`` share of its samples).

    ``opts.batch_size`` is the number of scans per map in a step; a step holds
    ``maps_per_batch`` such groups."""
    opts = opts or TrainOptions(epochs=40, batch_size=32, lr=2e-3, patience=6, lr_patience=2)
    opts.check()
    maps_per_batch = check_int("maps_per_batch", maps_per_batch, 1)
    _threads(opts)
    cfg = polar_config(ds, arch=arch or {}, opts=opts, maps_per_batch=maps_per_batch, extra=extra_config)
    a = cfg["architecture"]
    model = PolarNet(a["sectors"], a["scan_features"], a["map_features"], a["channels"], a["hidden"], a["scan_convs"])
    rng = np.random.default_rng(opts.seed)
    maps = rng.permutation(ds.n_maps)
    n_val = int(round(opts.val_fraction * ds.n_maps))
    if opts.val_fraction > 0 and n_val == 0 and ds.n_maps > 1:
        n_val = 1
    val_maps, tr_maps = maps[:n_val], maps[n_val:]
    if len(tr_maps) == 0:
        raise ValueError("no training maps left after the validation split")
    cfg["training"]["val_maps"] = int(n_val)
    data = _PolarData(ds, a["sectors"], cfg["features"]["sub"], opts.progress)
    # Rows of each map that train and that validate: whole held-out maps, or with one map, a
    # share of its samples (the training maps themselves validated, and early stopping, the
    # learning-rate schedule and the kept checkpoint were chosen on training data).
    train_rows = {int(k): data.by_map[k] for k in tr_maps}
    val_rows = {int(k): data.by_map[k] for k in val_maps}
    if not n_val and opts.val_fraction > 0:
        rows = data.by_map[0][rng.permutation(len(data.by_map[0]))]
        n_held = _held_out(len(rows), opts.val_fraction)
        val_rows, train_rows = {0: np.sort(rows[:n_held])}, {0: np.sort(rows[n_held:])}
    cfg["training"]["validation"] = _validation_note(
        "held-out maps" if n_val else "held-out samples of the one map" if val_rows else None)
    if not val_rows:
        val_rows = train_rows
    loop = _Loop(model, cfg, opts, Path(out), resume, opts.lr)

    def group_loss(k: int, idx: np.ndarray) -> tuple[torch.Tensor, torch.Tensor]:
        emb = model.encode_map(data.map_feats(k))
        scores = model(data.scans(idx), emb)
        return F.cross_entropy(scores, torch.from_numpy(data.label[idx]), reduction="sum"), scores

    def train_epoch() -> float:
        blocks = []
        for k, rows in train_rows.items():
            idx = rows[loop.np_rng.permutation(len(rows))]
            blocks += [(k, idx[i:i + opts.batch_size]) for i in range(0, len(idx), opts.batch_size)]
        order = loop.np_rng.permutation(len(blocks))
        total, count = 0.0, 0
        for s in range(0, len(order), maps_per_batch):
            group = [blocks[j] for j in order[s:s + maps_per_batch]]
            n = sum(len(b[1]) for b in group)
            loop.opt.zero_grad(set_to_none=True)
            lsum = 0.0
            for k, idx in group:
                lo, _ = group_loss(k, idx)
                (lo / n).backward()
                lsum += float(lo.detach())
            loop.opt.step()
            total += lsum
            count += n
        return total / count

    def validate() -> dict[str, float]:
        tot, cnt, top1, cerr = 0.0, 0, 0.0, 0.0
        for k, idx in val_rows.items():
            lo, scores = group_loss(k, idx)
            tot += float(lo)
            cnt += len(idx)
            top1 += float((scores.argmax(1).numpy() == data.label[idx]).sum())
            g = ds.grids[k]
            bel = np.zeros((len(idx), g.size))
            bel[:, data.free_flat[k]] = torch.softmax(scores, 1).numpy()
            cerr += float(_cell_errors(bel.reshape(len(idx), *g.shape), ds.cells[idx]).sum())
        return {"val_loss": tot / cnt, "val_top1": top1 / cnt, "val_cell_error": cerr / cnt}

    steps = -(-sum(-(-len(rows) // opts.batch_size) for rows in train_rows.values()) // maps_per_batch)
    return loop.run(train_epoch, validate, steps)
