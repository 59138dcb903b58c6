"""``hallnb simulate``: write a simulated take folder (docs/data.md, docs/simulator.md)."""

from __future__ import annotations

import argparse
import time

from hallnb.rig.sim import PROGRAMS, default_seconds, simulate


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
            + "."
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
        type=float,
        default=None,
        help="take length in s (default: 300 / 1500 for train, the schedule for tests)",
    )
    p.add_argument("--seed", type=int, default=0, help="take seed (motion, noise, faults)")
    p.add_argument("--device-seed", type=int, default=0, help="device seed (fabrication)")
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
    p.add_argument("--out", required=True, help="take folder to write")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    t0 = time.perf_counter()
    seconds = args.seconds
    if seconds is None and args.program in PROGRAMS.get(args.segments, ()):
        seconds = default_seconds(args.program, args.segments)
    out = simulate(
        segments=args.segments,
        program=args.program,
        seconds=seconds,
        seed=args.seed,
        device_seed=args.device_seed,
        out=args.out,
        faults=args.faults,
        progress=not args.quiet,
        protocol=args.protocol,
    )
    print(
        f"hallnb simulate: wrote {out} ({args.segments} segment(s), program {args.program},"
        f" {seconds:g} s) in {time.perf_counter() - t0:.1f} s"
    )
    return 0
