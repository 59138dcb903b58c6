"""The simulated manipulator: the default data source of hallnb (SPEC section 7).

A device (:func:`make_device`, fixed by ``device_seed``) is a rod of one 50 mm or three
80 mm segments with one MLX90393/magnet pair per segment, its fabrication errors, its
board and where it is clamped in the mocap world. A take (:func:`simulate_take`, fixed by
``seed``) runs an actuation program on it and yields what a real rig yields: the serial
capture (protocol v2; v1 on request), a Motive 1.23 CSV, and, kept apart, the truth. The same stream
stands behind ``hallsim://`` (:mod:`hallnb.rig.board.protocol_hallsim`).

>>> from hallnb.rig.sim import make_device, simulate_take, write_take
>>> take = simulate_take(make_device(1), "twist-circle", seconds=5.0, seed=1)
>>> take.counts.shape[1:]
(1, 3)
"""

from __future__ import annotations

from pathlib import Path

from hallnb.rig.sim.device import DeviceParams, SimDevice, make_device
from hallnb.rig.sim.files import Truth, read_truth, write_take
from hallnb.rig.sim.programs import PROGRAMS, Motion, default_seconds
from hallnb.rig.sim.serialstream import SerialFaults, parse_faults
from hallnb.rig.sim.take import SimTake, simulate_take

__all__ = [
    "PROGRAMS",
    "DeviceParams",
    "Motion",
    "SerialFaults",
    "SimDevice",
    "SimTake",
    "Truth",
    "default_seconds",
    "make_device",
    "parse_faults",
    "read_truth",
    "simulate",
    "simulate_take",
    "write_take",
]


def simulate(
    segments: int = 3,
    program: str = "train",
    seconds: float | None = None,
    seed: int = 0,
    device_seed: int = 0,
    out: str | Path = "take",
    faults: SerialFaults | str | None = None,
    progress: bool = False,
    protocol: int = 2,
) -> Path:
    """Make a device, simulate one take and write its folder to ``out``; returns ``out``.

    ``protocol`` is the serial protocol version of ``serial.log``: 2 (CRC-16, the
    default) or 1 (XOR-8, as old takes).
    """
    if isinstance(faults, str):
        faults = parse_faults(faults)
    device = make_device(segments, device_seed)
    take = simulate_take(
        device, program, seconds, seed, faults, protocol=protocol, progress=progress
    )
    return write_take(take, out)
