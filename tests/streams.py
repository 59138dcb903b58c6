"""Protocol v1 and v2 test streams built with hallnb.rig.board.lines (the formatter under test
elsewhere), with the values they carry, for exact round trips."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hallnb.rig.board.banner import Banner
from hallnb.rig.board.checksums import crc16, xor8
from hallnb.rig.board.lines import UINT32, format_data_line


def checksum(payload: bytes, version: int = 2) -> int:
    """The check of ``payload`` in protocol ``version``: CRC-16 (2) or XOR-8 (1)."""
    return crc16(payload) if version == 2 else xor8(payload)


@dataclass
class Stream:
    banner: Banner
    seq: np.ndarray  # (n,) raw uint32
    t_us: np.ndarray  # (n,) raw uint32
    status: np.ndarray  # (n, n_sensors)
    counts: np.ndarray  # (n, n_sensors, 3)
    lines: list[bytes]  # data lines, CRLF included

    @property
    def banner_line(self) -> bytes:
        return (self.banner.format() + "\r\n").encode("ascii")

    def bytes(self) -> bytes:
        return self.banner_line + b"".join(self.lines)


def make_stream(
    rng: np.random.Generator,
    n: int,
    banner: Banner | None = None,
    *,
    seq0: int = 0,
    t0: int = 1_000_000,
    period_us: int = 11_111,
) -> Stream:
    """``n`` consecutive frames (seq + 1, t + period), counts over the full signed range
    of the banner's settings, a few ERROR bits; lines in the banner's protocol version."""
    banner = banner or Banner()
    k = banner.n_sensors
    lo, hi = banner.settings.count_limits
    counts = rng.integers(lo, hi + 1, size=(n, k, 3))
    status = np.where(rng.random((n, k)) < 0.05, 0x10, 0x00) | rng.integers(0, 4, (n, k))
    seq = (seq0 + np.arange(n)) % UINT32
    t_us = (t0 + period_us * np.arange(n)) % UINT32
    v = banner.version
    lines = [format_data_line(seq[i], t_us[i], status[i], counts[i], v) for i in range(n)]
    return Stream(banner, seq, t_us, status, counts, lines)
