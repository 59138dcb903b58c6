"""The ``hallnb`` command line.

Each subcommand lives in its own module ``hallnb.face.cli.<name>`` that defines
``register(subparsers)``; add its name to :data:`COMMANDS` to expose it.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

from hallnb import __version__
from hallnb.errors import HallnbError

#: Subcommand modules, in the order they appear in ``hallnb --help``.
COMMANDS: list[str] = [
    "design",
    "simulate",
    "acquire",
    "check",
    "live",
    "export",
    "reproduce",
    "lab",
]


def build_parser(commands: Sequence[str] | None = None) -> argparse.ArgumentParser:
    """The argument parser with the subcommands ``commands`` (default: all of
    :data:`COMMANDS`)."""
    parser = argparse.ArgumentParser(
        prog="hallnb",
        description=(
            "Hall-effect proprioception of soft robotic manipulators: design, acquire, "
            "calibrate and evaluate magnet/Hall-sensor strain sensing (Adamu et al., RA-L 2025)."
        ),
    )
    parser.add_argument("--version", action="version", version=f"hallnb {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMANDS if commands is None else commands:
        importlib.import_module(f"hallnb.face.cli.{name}").register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``hallnb`` console script; returns the exit status."""
    argv = list(sys.argv[1:] if argv is None else argv)
    # only the named command's module is imported: some pull in slow imports (nbformat)
    first = next((a for a in argv if not a.startswith("-")), None)
    parser = build_parser([first] if first in COMMANDS else None)
    args = parser.parse_args(argv)
    if getattr(args, "func", None) is None:
        parser.print_help()
        return 0 if args.command is None else 2
    try:
        return int(args.func(args) or 0)
    except HallnbError as exc:
        print(f"hallnb {args.command}: error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt as exc:
        why = f": {exc}" if str(exc) else ""
        print(f"hallnb {args.command}: interrupted{why}", file=sys.stderr)
        return 130
