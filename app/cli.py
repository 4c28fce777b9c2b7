"""The ``easyrig`` command line (DESIGN.md, "Command line").

Bad input prints one line naming the file and the problem and exits with status 2.
"""
from __future__ import annotations

import argparse
import importlib
import logging
import os
import sys

# OpenCV logs its own warnings (a camera index that does not open, ...) to stderr; easyrig reports
# those itself in one line, so keep OpenCV to errors unless the user asks otherwise.
os.environ.setdefault("OPENCV_LOG_LEVEL", "ERROR")
# One BLAS thread unless the user asks otherwise: easyrig's matrices are small, and a second BLAS
# thread only spins (measured on 2 shared cores: rigging 12k triangles in 1.3 s instead of 1.7-1.9 s
# wall, and less CPU). Set before numpy is imported.
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

from app.cliutil import tune_allocator
from app.commands import COMMANDS
from rigging.errors import EasyrigError

tune_allocator()

#: Exit status for bad input (DESIGN.md).
EXIT_BAD_INPUT = 2


def build_parser(only: str | None = None) -> argparse.ArgumentParser:
    """The command line's parser; ``only`` (a name in COMMANDS) imports and registers that subcommand
    alone. Each subcommand's module imports what it runs on (OpenCV and SciPy's optimiser for
    ``track``, moderngl for ``render``, ...): registering all of them for ``easyrig rig`` cost about
    0.15 s of its start (measured: importing the rig's modules 0.63 s, with every subcommand's 0.78 s)."""
    parser = argparse.ArgumentParser(
        prog="easyrig",
        description="Rig a face mesh automatically and animate it from markers on video.",
    )
    parser.add_argument("-v", "--verbose", action="store_true", help="log details to stderr")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMANDS if only is None else (only,):
        try:
            module = importlib.import_module(f"app.commands.{name}")
        except ImportError as exc:  # a subcommand whose pieces are missing is not listed
            logging.getLogger(__name__).debug("subcommand %s unavailable: %s", name, exc)
            continue
        module.register(sub)
    return parser


def _requested(argv: list[str]) -> str | None:
    """The subcommand named by ``argv`` (its first word that is not an option), if it is one."""
    for word in argv:
        if word.startswith("-"):
            continue
        return word if word in COMMANDS else None
    return None


def main(argv: list[str] | None = None) -> int:
    words = sys.argv[1:] if argv is None else list(argv)
    name = _requested(words)
    parser = build_parser(name)
    if name is not None and name not in parser._subparsers._group_actions[0].choices:  # noqa: SLF001
        parser = build_parser()  # its module does not import: the full parser says what there is
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING, format="%(levelname)s %(message)s")
    if args.command is None:
        if "app" in parser._subparsers._group_actions[0].choices:  # noqa: SLF001 - argparse has no public accessor
            args = parser.parse_args(["app", *([] if argv is None else argv)])
        else:
            parser.print_help()
            return 0
    try:
        return int(args.func(args) or 0)
    except EasyrigError as exc:
        print(f"easyrig {args.command}: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        print(f"easyrig {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
