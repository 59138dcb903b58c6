"""``hallnb simulate``: write a simulated take folder (docs/data.md, docs/simulator.md)."""

from __future__ import annotations

import argparse
import sys
import time

from hallnb.errors import InputError
from hallnb.face.cli._args import integer, real, span
from hallnb.rig.board.recorder import check_take_folder
from hallnb.rig.sim import PROGRAMS, default_seconds, make_device, parse_faults, simulate_take
from hallnb.rig.sim.files import TAKE_FILES, write_take
from hallnb.rig.sim.take import MAX_TAKE_S, MIN_TAKE_S

#: Largest seed the command line takes (``--seed``, ``--device-seed``).
MAX_SEED = 2**32 - 1
#: From this length on (s) the command says how long it will take before it starts.
LONG_TAKE_S = 600.0


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "simulate",
        help="simulate a take of the virtual rig (serial.log, motive.csv, truth.npz)",
        description=(
            "Simulate one take of the virtual manipulator and write its folder: manipulator.json,"
            " serial.log (protocol v2 bytes, or v1), motive.csv (Motive 1.23), take.json,"
            " truth.npz."
            " Programs: one segment "
            + ", ".join(PROGRAMS[1])
            + "; three segments "
            + ", ".join(PROGRAMS[3])
            + ". A folder that already holds a take is refused unless --force."
        ),
    )
    p.add_argument(
        "--segments",
        type=int,
        choices=(1, 3),
        default=3,
        help="the rig: 1 segment (Sec. III-B) or 3 segments (Sec. IV; default 3)",
    )
    p.add_argument(
        "--program",
        default="train",
        help="the motion: 'train' (the long training take) or a test program of the rig, "
        "see above (default train)",
    )
    p.add_argument(
        "--seconds",
        type=real(MIN_TAKE_S, MAX_TAKE_S, "s"),
        default=None,
        help=f"take length, {span(MIN_TAKE_S, MAX_TAKE_S, 's')} (the whole take is held in "
        "memory, about 0.6 MB per second of a three-segment take; default: 300 / 1500 for "
        "train, the schedule for tests)",
    )
    for name, what in (
        ("seed", "take seed (motion, noise, faults)"),
        ("device-seed", "device seed (fabrication)"),
    ):
        p.add_argument(
            f"--{name}",
            type=integer(0, MAX_SEED),
            default=0,
            help=f"{what}, 0 to {MAX_SEED} (default 0)",
        )
    p.add_argument(
        "--faults",
        default="",
        help="serial faults, e.g. 'corrupt:0.01,drop:0.01,diag:0.001,stall:10/5' or 'none'",
    )
    p.add_argument(
        "--protocol",
        type=int,
        choices=(1, 2),
        default=2,
        help="serial protocol of serial.log: 2 (CRC-16, default) or 1 (XOR-8, as old takes)",
    )
    p.add_argument(
        "--out",
        required=True,
        help="take folder to write (created; one that holds a take is refused unless --force)",
    )
    p.add_argument(
        "--force",
        action="store_true",
        help=f"replace the take files ({', '.join(TAKE_FILES)}) of a folder that has them",
    )
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    t0 = time.perf_counter()
    out = check_take_folder(args.out, "--out")  # checked before anything is simulated
    there = [n for n in TAKE_FILES if (out / n).exists()]
    if there and not args.force:
        raise InputError(
            f"--out {out}: already holds a take ({', '.join(there)}); pass --force to "
            "replace it, or choose another folder"
        )
    if args.program not in PROGRAMS[args.segments]:
        raise InputError(
            f"--program: expected one of {', '.join(PROGRAMS[args.segments])} for "
            f"{args.segments} segment(s), got {args.program!r}"
        )
    seconds = default_seconds(args.program, args.segments) if args.seconds is None else args.seconds
    faults = parse_faults(args.faults)
    if seconds >= LONG_TAKE_S and not args.quiet:
        print(
            f"hallnb simulate: {seconds:g} s of take, about {seconds / 60 * 1.5:.0f} s of "
            "computing on an idle core (1.5 s per minute of take; progress below)",
            file=sys.stderr,
            flush=True,
        )
    device = make_device(args.segments, args.device_seed)
    take = simulate_take(
        device,
        args.program,
        seconds,
        args.seed,
        faults,
        protocol=args.protocol,
        progress=not args.quiet,
    )
    write_take(take, out)
    print(
        f"hallnb simulate: wrote {out} ({args.segments} segment(s), program {args.program},"
        f" {seconds:g} s) in {time.perf_counter() - t0:.1f} s"
    )
    return 0
