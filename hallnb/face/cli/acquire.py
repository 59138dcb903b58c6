"""hallnb acquire: record a take from a board (or the simulated board).

    hallnb acquire --port /dev/ttyACM0 --seconds 300 --out data/takes/train
    hallnb acquire --port "hallsim://?segments=3&seed=0" --seconds 60 --out /tmp/take

Writes ``<out>/serial.log`` (raw bytes, synced every 0.5 s) and ``serial.summary.json``;
prints a live progress line to stderr. Ctrl-C, SIGTERM and SIGHUP end the take with the
log closed and the summary written (exit status 130, 143, 129: 128 + the signal).
"""

from __future__ import annotations

import argparse
import sys

from hallnb.rig.board.driver import DEFAULT_BAUD
from hallnb.rig.board.recorder import (
    Interrupted,
    Progress,
    check_take_folder,
    interrupt_on_signals,
    record,
)


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "acquire",
        help="record the serial capture of a take from a board or a pyserial URL",
        description=__doc__.split("\n\n")[0],
    )
    p.add_argument("--port", required=True, help="device (/dev/ttyACM0, COM3) or pyserial URL")
    p.add_argument("--seconds", type=float, required=True, help="duration to record (s)")
    p.add_argument("--out", required=True, help="take folder (serial.log is appended to)")
    p.add_argument("--baud", type=int, default=DEFAULT_BAUD, help=f"default {DEFAULT_BAUD}")
    p.add_argument("--banner-timeout", type=float, default=5.0, help="seconds (default 5)")
    p.add_argument("--stall-timeout", type=float, default=2.0, help="seconds (default 2)")
    p.add_argument("--no-reset", action="store_true", help="never toggle DTR")
    p.add_argument("--quiet", action="store_true", help="no progress line")
    p.set_defaults(func=run)


def _show(p: Progress) -> None:
    sys.stderr.write(
        f"\r{p.elapsed_s:7.1f} s  frames {p.frames}  rate {p.rate_hz:5.1f} Hz  "
        f"drops {p.dropped_lines} lines, {p.missing_frames} missing  stalls {p.stalls}   "
    )
    sys.stderr.flush()


def run(args: argparse.Namespace) -> int:
    out = check_take_folder(args.out, "--out")
    try:
        try:
            with interrupt_on_signals():
                summary = record(
                    args.port,
                    args.seconds,
                    out,
                    baudrate=args.baud,
                    reset=not args.no_reset,
                    banner_timeout=args.banner_timeout,
                    stall_timeout=args.stall_timeout,
                    progress=None if args.quiet else _show,
                )
        finally:
            if not args.quiet:
                sys.stderr.write("\n")  # end the progress line
    except Interrupted as exc:
        print(f"hallnb acquire: interrupted ({exc.name})", file=sys.stderr)
        return 128 + exc.signum
    c = summary.counters
    print(
        f"{summary.log_path}: {summary.frames} frames in {summary.elapsed_s:.1f} s "
        f"({summary.end_reason}); dropped {c.dropped_lines} lines "
        f"(checksum {c.bad_checksum}, malformed {c.malformed}), {c.seq_missing} frames "
        f"missing in {c.seq_gaps} gaps, {c.resets} resets, {c.diagnostics} diagnostics, "
        f"{summary.stalls} stalls"
    )
    return 0 if not summary.end_reason.startswith("disconnected") else 3
