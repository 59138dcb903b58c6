"""Argument types of the ``hallnb`` commands: numbers checked where they are parsed.

A number outside its range, infinite or not a number at all is refused by the argument
parser (exit status 2, ``hallnb CMD: error: argument --x: expected ...``) before any work,
and each option's ``--help`` states the range (:func:`span`).
"""

from __future__ import annotations

import argparse
import math
import os
from collections.abc import Callable
from pathlib import Path

from hallnb.errors import InputError

#: Baud rates the commands that open a board take.
BAUD_RANGE = (300, 4_000_000)


def span(lo: float, hi: float, unit: str = "") -> str:
    """``"lo to hi unit"`` as the help texts write a range."""
    return f"{lo:g} to {hi:g}{' ' + unit if unit else ''}"


def real(lo: float, hi: float, unit: str = "", *, low_open: bool = False) -> Callable[[str], float]:
    """An argparse type: a finite number in ``[lo, hi]`` (``(lo, hi]`` with ``low_open``)."""

    def parse(text: str) -> float:
        try:
            v = float(text)
        except ValueError:
            v = math.nan
        ok = (lo < v if low_open else lo <= v) and v <= hi
        if not ok:
            above = f"above {lo:g}" if low_open else f"from {lo:g}"
            raise argparse.ArgumentTypeError(
                f"expected a number {above} to {hi:g}{' ' + unit if unit else ''}, got {text!r}"
            )
        return v

    parse.__name__ = "number"  # argparse names the type in its messages
    return parse


def integer(lo: int, hi: int) -> Callable[[str], int]:
    """An argparse type: an integer in ``[lo, hi]``."""

    def parse(text: str) -> int:
        try:
            v = int(text)
        except ValueError:
            v = None
        if v is None or not lo <= v <= hi:
            raise argparse.ArgumentTypeError(f"expected an integer {lo} to {hi}, got {text!r}")
        return v

    parse.__name__ = "integer"
    return parse


def check_output_file(path: Path, option: str, force: bool) -> Path:
    """An output file, checked before the work that makes it.

    Parameters
    ----------
    path : Path
        The file to write.
    option : str
        The option that named it (``-o``), for the messages.
    force : bool
        Whether an existing file may be replaced.

    Returns
    -------
    Path
        ``path``.

    Raises
    ------
    InputError
        ``path`` is empty or a folder, its folder does not exist or is a file, or it
        exists and ``force`` is false.
    """
    if not str(path).strip():
        raise InputError(f"{option}: expected a file name, got {str(path)!r}")
    if path.is_dir():
        raise InputError(f"{option} {path}: expected a file to write, got a folder")
    parent = path.parent
    if not parent.is_dir():
        what = "is a file" if parent.exists() else "does not exist"
        raise InputError(f"{option} {path}: cannot write it, its folder {parent} {what}")
    if not os.access(parent, os.W_OK):
        raise InputError(f"{option} {path}: cannot write it, its folder {parent} is read-only")
    if path.exists() and not force:
        raise InputError(f"{option} {path}: already exists; pass --force to replace it")
    return path
