"""The ``beliefloc`` command line. Each sub-command lives in its own module under
:mod:`beliefloc_gym.commands` and exposes ``add_arguments(parser)`` and ``run(args)``;
add a line to ``COMMANDS`` to add one. Modules are imported only when their command runs
(plus their parser when ``--help`` lists them), so ``beliefloc demo`` never imports torch."""

from __future__ import annotations

import argparse
import importlib
import os
import sys

# name -> (module, one-line help)
COMMANDS: dict[str, tuple[str, str]] = {
    "demo": ("beliefloc_gym.commands.demo", "run a short GridLidarLoc-v0 episode and write PNG frames"),
    "evaluate": ("beliefloc_gym.commands.evaluate", "score localizers on a map (oneshot / trajectory / dataset)"),
    "reproduce": ("beliefloc_gym.commands.reproduce", "reproduce the paper's comparison and write report.md"),
    "collect": ("beliefloc_gym.commands.collect", "collect a (scan, pose, cell) dataset on a map or a generated map family"),
    "train": ("beliefloc_gym.commands.train", "train a neural localizer (paper network or the generalizing network)"),
}


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="beliefloc", description="Global LiDAR localization gym.")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, (module, help_) in COMMANDS.items():
        p = sub.add_parser(name, help=help_, description=help_)
        p.set_defaults(_module=module)
        importlib.import_module(module).add_arguments(p)
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    # A console script, unlike `python -m`, does not see the current folder: a user's
    # `-l my_pkg.mod:MyLocalizer` next to their data must import. Appended, so it never
    # shadows an installed package.
    if os.getcwd() not in sys.path:
        sys.path.append(os.getcwd())
    if argv and argv[0] in COMMANDS and not any(a in ("-h", "--help") for a in argv[:1]):
        # Build only the chosen command's parser: keeps start-up fast.
        name = argv[0]
        module = importlib.import_module(COMMANDS[name][0])
        parser = argparse.ArgumentParser(prog=f"beliefloc {name}", description=COMMANDS[name][1])
        module.add_arguments(parser)
        args = parser.parse_args(argv[1:])
        args._argv = list(argv[1:])     # the command as given, for a checkpoint to record (train)
        try:
            return int(module.run(args) or 0)
        except (ValueError, TypeError, ImportError, OSError) as exc:
            # OSError: an --out that is a file, a read-only folder, a full disk, ...
            print(f"beliefloc {name}: error: {exc}", file=sys.stderr)
            return 2
        except (KeyboardInterrupt, SystemError) as exc:
            # Ctrl-C inside a numba kernel surfaces as a SystemError around the interrupt.
            if not isinstance(exc, KeyboardInterrupt) and not isinstance(exc.__context__, KeyboardInterrupt):
                raise
            print(f"beliefloc {name}: interrupted; finished work is saved (rerun with --resume "
                  "where the command has it)", file=sys.stderr)
            return 130
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return 0
    return main(argv)  # pragma: no cover - reached only via the full parser


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
