"""hallnb check: is the rig wired right? A few seconds of the board at rest, checked.

    hallnb check --port /dev/ttyACM0 --manipulator my_rig/manipulator.json
    hallnb check --port "hallsim://?rest=30&magnet=flipped:2" --seconds 5

Reads the board for ``--seconds`` (port opening and banner included) with the rod at rest
and prints one row per check, each PASS, WARN or FAIL, with the measured value, the
expected one and what to do (:mod:`hallnb.rig.board.check`): the banner against
``manipulator.json``, the rate, damaged lines, missing frames, resets, stalls, ``! i2c``
lines and status bits per sensor, the noise against the datasheet's, the field at rest
against the design's ``magnet_layout`` and the headroom over the strain range. The exit
status is 0 when nothing fails, 1 otherwise.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys

from hallnb.face.cli._args import BAUD_RANGE, integer, real

#: The driver's default baud rate (:data:`hallnb.rig.board.driver.DEFAULT_BAUD`, not
#: imported here: the driver's imports are slow and count into ``--seconds``).
DEFAULT_BAUD = 115200
#: Longest check (s).
MAX_CHECK_S = 3600.0


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "check",
        help="check a board and its rig at rest: banner, rate, lines, noise, field, headroom",
        description=__doc__.split("\n\n")[0],
    )
    p.add_argument("--port", required=True, help="device (/dev/ttyACM0, COM3) or pyserial URL")
    p.add_argument(
        "--manipulator",
        default=None,
        help="manipulator.json of the rig (default: the simulated device's with hallsim://; "
        "without it the rows against the rig file warn)",
    )
    p.add_argument(
        "--seconds",
        type=real(0.0, MAX_CHECK_S, "s", low_open=True),
        default=10.0,
        help=f"how long to read, opening the port included, above 0 to {MAX_CHECK_S:g} s "
        "(default 10)",
    )
    p.add_argument(
        "--baud",
        type=integer(*BAUD_RANGE),
        default=DEFAULT_BAUD,
        help=f"{BAUD_RANGE[0]} to {BAUD_RANGE[1]} (default {DEFAULT_BAUD})",
    )
    p.add_argument("--no-reset", action="store_true", help="never toggle DTR")
    p.add_argument("--json", default=None, help="also write the rows to this JSON file")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Check the board on ``--port`` and print the table.

    Parameters
    ----------
    args : argparse.Namespace
        The options of ``hallnb check`` (:func:`register`).

    Returns
    -------
    int
        0 when no row fails, 1 otherwise.
    """
    from hallnb.rig.board.check import check_rig

    print(f"# reading {args.port} for {args.seconds:g} s; keep the rod still", flush=True)
    result = check_rig(
        args.port, args.manipulator, args.seconds, baudrate=args.baud, reset=not args.no_reset
    )
    width = shutil.get_terminal_size((0, 24)).columns if sys.stdout.isatty() else 0
    print(result.table(width=width), flush=True)
    if args.json:
        rows = result.to_dataframe().to_dict(orient="records")
        with open(args.json, "w") as f:
            json.dump({"port": args.port, "ok": result.ok, "rows": rows}, f, indent=1)
    return 0 if result.ok else 1
