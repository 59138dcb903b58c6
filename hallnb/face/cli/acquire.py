"""hallnb acquire: record a take from a board (or the simulated board).

    hallnb acquire --port /dev/ttyACM0 --seconds 300 --out data/takes/train
    hallnb acquire --port "hallsim://?segments=3&seed=0" --seconds 60 --out /tmp/take

Writes ``<out>/serial.log`` (raw bytes, synced every 0.5 s) and ``serial.summary.json``;
prints a live progress line to stderr. Ctrl-C, SIGTERM and SIGHUP end the take with the
log closed and the summary written (exit status 130, 143, 129: 128 + the signal).
Nothing recorded is ever overwritten: a folder whose ``serial.log`` already holds a take
is refused unless ``--append``, which adds this recording after it (read back as a board
reset; each board session is aligned on its own) and keeps the earlier summaries in the
new one (``previous_runs``).
"""

from __future__ import annotations

import argparse
import sys

from hallnb.errors import InputError
from hallnb.face.cli._args import BAUD_RANGE, integer, real
from hallnb.rig.board.driver import DEFAULT_BAUD
from hallnb.rig.board.recorder import (
    LOG_NAME,
    Interrupted,
    Progress,
    check_take_folder,
    interrupt_on_signals,
    record,
)

#: Longest recording (s): a week.
MAX_RECORD_S = 604800.0
#: Longest banner and stall timeouts (s).
MAX_TIMEOUT_S = 3600.0


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "acquire",
        help="record the serial capture of a take from a board or a pyserial URL",
        description=__doc__.split("\n\n")[0],
    )
    p.add_argument("--port", required=True, help="device (/dev/ttyACM0, COM3) or pyserial URL")
    p.add_argument(
        "--seconds",
        type=real(0.0, MAX_RECORD_S, "s", low_open=True),
        required=True,
        help=f"duration to record, above 0 to {MAX_RECORD_S:g} s (a week)",
    )
    p.add_argument(
        "--out",
        required=True,
        help="take folder; one whose serial.log holds a take is refused unless --append",
    )
    p.add_argument(
        "--append",
        action="store_true",
        help="add this recording after the serial.log already in --out (a second board "
        "session, read back as a board reset)",
    )
    p.add_argument(
        "--baud",
        type=integer(*BAUD_RANGE),
        default=DEFAULT_BAUD,
        help=f"{BAUD_RANGE[0]} to {BAUD_RANGE[1]} (default {DEFAULT_BAUD})",
    )
    for name, default in (("banner", 5.0), ("stall", 2.0)):
        p.add_argument(
            f"--{name}-timeout",
            type=real(0.0, MAX_TIMEOUT_S, "s", low_open=True),
            default=default,
            help=f"seconds, above 0 to {MAX_TIMEOUT_S:g} (default {default:g})",
        )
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
    log = out / LOG_NAME
    if log.is_file() and log.stat().st_size > 0 and not args.append:
        raise InputError(
            f"--out {out}: {LOG_NAME} already holds a recording ({log.stat().st_size} bytes); "
            "pass --append to add this one after it (read back as a board reset), or choose "
            "another folder"
        )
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
