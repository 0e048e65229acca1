"""``beliefloc train``: train a neural localizer on a dataset from ``beliefloc collect``.

    beliefloc train --data data/paper10.npz --out runs/paper10.pt                 # paper network, MSE
    beliefloc train --data data/paper10.npz --out runs/p10kl.pt --loss kl         # KL on log-probs
    beliefloc train --data data/family --arch polar --out runs/general.pt        # generalizing net
    beliefloc train ... --resume                                                  # continue a run

The best checkpoint (lowest validation loss) is written to ``--out``; the resumable
training state to ``<out>.last.pt`` after each epoch. Use it with
``localizers.make("neural", checkpoint="runs/paper10.pt")``.
"""

from __future__ import annotations

import argparse
import shlex
from pathlib import Path

__all__ = ["add_arguments", "run"]

_DEFAULTS = {  # per architecture: epochs, batch size, lr, patience, lr patience
    "paper": {"epochs": 2000, "batch_size": 64, "lr": 1e-3, "patience": 60, "lr_patience": 20},
    "polar": {"epochs": 40, "batch_size": 32, "lr": 2e-3, "patience": 6, "lr_patience": 2},
}


# Options of one architecture and their defaults: given with a value other than the default to
# a run of the other architecture, an option is refused (it would be ignored).
_PAPER_ONLY = {"loss": "mse", "activation": "tanh", "dropout": 0.1, "mask_occupied": False,
               "augment_rotations": False, "label_smoothing": 0.05}
_POLAR_ONLY = {"sectors": None, "sub": None, "channels": None, "hidden": None, "scan_convs": None,
               "maps_per_batch": 8}


def _check_arch_options(args: argparse.Namespace, arch: str) -> None:
    """Refuse the options of the architecture this run does not train."""
    other, name = (_POLAR_ONLY, "polar") if arch == "paper" else (_PAPER_ONLY, "paper")
    given = ["--" + k.replace("_", "-") for k, default in other.items() if getattr(args, k) != default]
    if given:
        raise ValueError(f"{', '.join(given)} {'apply' if len(given) > 1 else 'applies'} to the {name} network "
                         f"(--arch {name}); this run trains the {arch} network")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--data", required=True, help="dataset (.npz or folder) from `beliefloc collect`")
    p.add_argument("--out", required=True, help="checkpoint to write (.pt)")
    p.add_argument("--arch", choices=["paper", "polar"], default=None,
                   help="paper network (one map) or the generalizing polar network (map family); "
                        "default: paper for a single-map dataset, polar otherwise")
    g = p.add_argument_group("paper network")
    g.add_argument("--loss", choices=["mse", "kl", "ce"], default=_PAPER_ONLY["loss"],
                   help="mse (paper default) on the softmax, kl to the smoothed label, ce with the hard label")
    g.add_argument("--activation", choices=["tanh", "relu"], default=_PAPER_ONLY["activation"])
    g.add_argument("--dropout", type=float, default=_PAPER_ONLY["dropout"])
    g.add_argument("--mask-occupied", action="store_true", help="exclude occupied cells from the softmax")
    g.add_argument("--augment-rotations", action="store_true",
                   help="train on randomly rotated scans (cyclic shifts; not in the paper)")
    g.add_argument("--label-smoothing", type=float, default=_PAPER_ONLY["label_smoothing"],
                   help="label mass spread uniformly over free cells (default 0.05)")
    q = p.add_argument_group("generalizing (polar) network")
    # None = the shipped network's setting (localizers.neural.training.POLAR_DEFAULTS)
    q.add_argument("--sectors", type=int, default=None,
                   help="angular sectors = headings scored per cell (default 8, i.e. 45 deg)")
    q.add_argument("--sub", type=int, default=None,
                   help="rays per sector and point for the map features (default 9, i.e. every 5 deg)")
    q.add_argument("--channels", type=int, default=None, help="embedding channels per sector (default 8)")
    q.add_argument("--hidden", type=int, default=None, help="width of the per-sector MLPs (default 64)")
    q.add_argument("--scan-convs", type=int, default=None, help="circular convolutions over scan sectors (default 2)")
    q.add_argument("--maps-per-batch", type=int, default=_POLAR_ONLY["maps_per_batch"])
    t = p.add_argument_group("optimization")
    t.add_argument("--epochs", type=int, default=None, help="max epochs (paper 2000, polar 40)")
    t.add_argument("--batch-size", type=int, default=None, help="paper: 64; polar: scans per map in a step, 32")
    t.add_argument("--lr", type=float, default=None, help="Adam learning rate (paper 1e-3, polar 2e-3)")
    t.add_argument("--weight-decay", type=float, default=0.0)
    t.add_argument("--val-fraction", type=float, default=0.1, help="of samples (paper) or of maps (polar)")
    t.add_argument("--patience", type=int, default=None, help="early stopping: epochs without improvement")
    t.add_argument("--lr-patience", type=int, default=None, help="halve the LR after this many bad epochs")
    t.add_argument("--lr-factor", type=float, default=0.5)
    t.add_argument("--min-lr", type=float, default=1e-5)
    t.add_argument("--seed", type=int, default=0)
    t.add_argument("--max-minutes", type=float, default=None, help="stop after this wall time")
    t.add_argument("--threads", type=int, default=None, help="torch CPU threads")
    p.add_argument("--resume", action="store_true", help="continue from <out>.last.pt")
    p.add_argument("--overwrite", action="store_true", help="replace an existing checkpoint at --out")
    p.add_argument("--half", action="store_true",
                   help="store the best checkpoint's weights as float16 (shipping); training and its resumable "
                        "state stay float32. A run stored with it resumes only with it")
    p.add_argument("--no-progress", action="store_true")


def _check_out(args: argparse.Namespace) -> None:
    """Refuse an --out that would destroy something: the training data itself, a folder, or
    an earlier run's checkpoint (unless --overwrite, or --resume continuing it)."""
    from localizers.neural.training import last_path

    out, data = Path(args.out).resolve(), Path(args.data).resolve()
    if out == data or data in out.parents:
        raise ValueError(f"--out {args.out} would overwrite the training data {args.data}; choose another path")
    if out.is_dir():
        raise ValueError(f"--out {args.out} is a folder; give the checkpoint's file name (e.g. {args.out}/model.pt)")
    parent = next(p for p in out.parents if p.exists())   # the folder the run would be made in
    if not parent.is_dir():
        raise ValueError(f"--out {args.out}: {parent} is a file, not a folder to write the checkpoint in")
    if not (args.resume or args.overwrite) and (out.exists() or last_path(out).exists()):
        raise ValueError(f"{args.out} (or its resumable state {last_path(args.out)}) already exists; pass --resume "
                         "to continue that run or --overwrite to start a new one in its place")
    # --resume with nothing to resume from starts a new run, whose first best epoch would
    # replace a checkpoint already at --out (of any settings: there is no state to compare)
    if args.resume and not args.overwrite and out.exists() and not last_path(out).exists():
        raise ValueError(f"--resume: {args.out} exists but its resumable state {last_path(args.out)} does not, so "
                         "there is no run to continue; pass --overwrite to start a new one in its place")


def _check_half(args: argparse.Namespace) -> None:
    """Refuse to resume without --half a run whose best checkpoint --half left as float16: its
    float32 weights are gone, and a resumed run that kept that epoch re-saved the rounded ones
    as float32. --half on resume is harmless: training reads only the float32 resumable state,
    and rounding twice is rounding once."""
    from localizers.neural.checkpoint import load_checkpoint
    from localizers.neural.training import last_path

    out = Path(args.out)
    if not args.resume or args.half or not (out.is_file() and last_path(out).is_file()):
        return
    if load_checkpoint(out)["config"].get("weights_dtype") == "float16":
        raise ValueError(f"cannot resume {last_path(out)}: its best checkpoint {out} was stored with --half "
                         "(float16 weights; their float32 values are gone) and this run is without --half; "
                         "pass --half, or --overwrite without --resume to start the run again")


def run(args: argparse.Namespace) -> int:
    from ..data.format import load_dataset

    _check_out(args)
    _check_half(args)
    ds = load_dataset(args.data)
    arch = args.arch or ("paper" if ds.single_map else "polar")
    _check_arch_options(args, arch)
    d = _DEFAULTS[arch]
    from localizers.neural.checkpoint import load_model, save_checkpoint
    from localizers.neural.training import TrainOptions, last_path, train_paper, train_polar

    # "is None", not "or": a given 0 must reach TrainOptions.check and be rejected there.
    chosen = {k: d[k] if getattr(args, k) is None else getattr(args, k) for k in d}
    opts = TrainOptions(
        **chosen,
        weight_decay=args.weight_decay, val_fraction=args.val_fraction,
        lr_factor=args.lr_factor, min_lr=args.min_lr, seed=args.seed, max_minutes=args.max_minutes,
        threads=args.threads, progress=not args.no_progress)
    # From the arguments main() parsed, not sys.argv: cli.main(["train", ...]) called from Python
    # recorded the caller's own command line.
    command = " ".join(["beliefloc train", *(shlex.quote(a) for a in getattr(args, "_argv", []))])
    extra = {"data": str(args.data), "args": {k: v for k, v in vars(args).items() if not k.startswith("_")}}
    print(f"training the {arch} network on {len(ds)} samples ({ds.n_maps} map(s)) from {args.data} -> {args.out}")
    if arch == "paper":
        res = train_paper(ds, args.out, loss=args.loss, activation=args.activation, dropout=args.dropout,
                          mask_occupied=args.mask_occupied, label_smoothing=args.label_smoothing,
                          augment_rotations=args.augment_rotations, opts=opts,
                          resume=args.resume, extra_config=extra)
    else:
        given = {"sectors": args.sectors, "sub": args.sub, "channels": args.channels, "hidden": args.hidden,
                 "scan_convs": args.scan_convs}
        res = train_polar(ds, args.out, arch={k: v for k, v in given.items() if v is not None},
                          opts=opts, maps_per_batch=args.maps_per_batch, resume=args.resume, extra_config=extra)
    if not res.best_epoch:
        # Nothing was saved: an old checkpoint at --out must not pass for this run's result. Its
        # resumable state goes too: it holds a diverged network, and beside an earlier run's
        # checkpoint (--overwrite) it passed for that run's state.
        last_path(args.out).unlink(missing_ok=True)
        raise ValueError(f"no epoch of {res.epochs_run} improved the validation loss (it was NaN or inf: a "
                         f"learning rate too high?); {args.out} was not written and the run's state "
                         f"{last_path(args.out)} removed")
    model, cfg = load_model(args.out)
    cfg["training"]["command"] = command
    save_checkpoint(args.out, model, {k: v for k, v in cfg.items() if k != "weights_dtype"}, half=args.half)
    best = res.history[res.best_epoch - 1] if res.best_epoch else {}
    summary = ", ".join(f"{k} {v:.4g}" for k, v in best.items() if k.startswith("val_"))
    print(f"stopped ({res.stopped}) after {res.epochs_run} epochs; best epoch {res.best_epoch}: {summary}")
    print(f"checkpoint: {args.out}  (resumable state: {last_path(args.out)})")
    return 0
