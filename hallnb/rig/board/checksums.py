"""The checks of a data line, per protocol version: XOR-8 (v1) and CRC-16/CCITT-FALSE (v2),
of one payload and of many spans of a buffer at once (for :mod:`.spans`), and the versions.
"""

from __future__ import annotations

import binascii
from functools import cache, reduce
from operator import xor

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view

from hallnb.errors import ProtocolError

#: The version the firmware and the simulator write.
PROTOCOL_VERSION = 2
#: The versions the readers accept.
PROTOCOL_VERSIONS = (1, 2)
#: Hex digits of the check after ``*``, per version.
CHECK_DIGITS = {1: 2, 2: 4}


def xor8(payload: bytes) -> int:
    """XOR of all bytes of ``payload`` (protocol v1's checksum).

    Parameters
    ----------
    payload : bytes
        The bytes between ``$`` and ``*``.

    Returns
    -------
    int
        0-255.
    """
    return reduce(xor, payload, 0)


def crc16(payload: bytes) -> int:
    """CRC-16/CCITT-FALSE of ``payload`` (protocol v2's check).

    Polynomial 0x1021, initial value 0xFFFF, no reflection of input or output, no final
    XOR; the check value of ``b"123456789"`` is 0x29B1.

    Parameters
    ----------
    payload : bytes
        The bytes between ``$`` and ``*``.

    Returns
    -------
    int
        0-0xFFFF.
    """
    return binascii.crc_hqx(payload, 0xFFFF)


def check_version(version: object, what: str, error: type[Exception] = ProtocolError) -> int:
    """``version`` as a protocol version the readers accept (1 or 2); else ``error``
    naming ``what`` (the field or file the version came from)."""
    if version not in PROTOCOL_VERSIONS or isinstance(version, bool):
        raise error(f"{what}: expected protocol version 1 or 2, got {version!r}")
    return int(version)


def _crc16_table() -> np.ndarray:
    """CRC-16/CCITT-FALSE (poly 0x1021) of each byte value, for the byte-wise update."""
    crc = np.arange(256, dtype=np.int64) << 8
    for _ in range(8):
        crc = np.where(crc & 0x8000, (crc << 1) ^ 0x1021, crc << 1) & 0xFFFF
    return crc


_CRC16 = _crc16_table()


@cache
def _crc16_columns(width: int) -> tuple[np.ndarray, np.ndarray]:
    """Tables of the CRC-16's linearity, for spans of up to ``width`` bytes.

    The CRC register of a span ``b[0..L-1]`` (initial value 0xFFFF) is
    ``init[L] ^ XOR_i byte[d_i][b[i]]``, ``d_i = L - 1 - i`` the byte's distance from the
    span's end: ``byte[d][v]`` is the register after the byte ``v`` and ``d`` zero bytes
    from a zero register, ``init[L]`` the register after ``L`` zero bytes from 0xFFFF.
    Returned as ``byte`` ``(width, 256)`` uint16 and ``init`` ``(width + 1,)`` uint16.
    """
    byte = np.zeros((max(width, 1), 256), dtype=np.int64)
    byte[0] = _CRC16
    for d in range(1, width):
        prev = byte[d - 1]
        byte[d] = ((prev << 8) & 0xFFFF) ^ _CRC16[prev >> 8]
    init = np.zeros(width + 1, dtype=np.int64)
    crc = 0xFFFF
    for n in range(width + 1):
        init[n] = crc
        crc = ((crc << 8) & 0xFFFF) ^ int(_CRC16[crc >> 8])
    return byte.astype(np.uint16), init.astype(np.uint16)


#: The CRC-16 tables of byte pairs (see :func:`_crc16_pair_table`), the largest built.
_PAIR_TABLE: list[np.ndarray] = []
#: Spans up to this long use the byte-pair tables (64 pairs: 8 MiB of tables).
_CRC_PAIRS = 128


def _crc16_pair_table(pairs: int) -> np.ndarray:
    """``table[q][v]``: the linear part of the CRC-16 register after the byte pair ``v``
    (``v & 0xFF`` first, ``v >> 8`` second, as a little-endian uint16 reads them) and
    ``2 q`` zero bytes: :func:`_crc16_columns` for two bytes at once. Built for at least
    ``pairs`` pairs (a multiple of 16) and kept."""
    if not _PAIR_TABLE or _PAIR_TABLE[0].shape[0] < pairs:
        q = -(-pairs // 16) * 16
        byte, _ = _crc16_columns(2 * q)
        v = np.arange(65536)
        _PAIR_TABLE[:] = [byte[1::2][:, v & 0xFF] ^ byte[0::2][:, v >> 8]]
    return _PAIR_TABLE[0]


def _crc16_right_aligned(pad: np.ndarray, pe: np.ndarray, n: np.ndarray) -> np.ndarray:
    """:func:`crc16` of the spans ``pad[pe - n : pe]`` (at least
    ``n.max() + 1`` bytes before each ``pe`` in ``pad``), from the tables of
    its linear part: the spans as the rows of a matrix aligned at their ends, the bytes
    before each span zeroed (a zero byte adds nothing to the linear part; only the
    columns left of the shortest span need it), one table look-up per column
    (:func:`_crc16_columns`), or per pair of columns for spans up to :data:`_CRC_PAIRS`
    bytes (:func:`_crc16_pair_table`)."""
    width = int(n.max(initial=0))
    if width == 0:
        return np.full(pe.shape, 0xFFFF, dtype=np.int64)
    width += width & 1
    rows = sliding_window_view(pad, width)[pe - width]  # (G, width), a copy
    left = width - int(n.min())  # the columns where some row is not its span yet
    rows[:, :left] *= np.arange(left) >= (width - n)[:, None]
    byte, init = _crc16_columns(width)
    acc = init[n]
    if width <= _CRC_PAIRS:
        cols = rows.view("<u2")  # (G, width / 2) byte pairs
        table = _crc16_pair_table(width // 2)
        q = width // 2
        for j in range(q):
            acc ^= table[q - 1 - j][cols[:, j]]
    else:
        cols = np.ascontiguousarray(rows.T)
        for j in range(width):
            acc ^= byte[width - 1 - j][cols[j]]
    return acc.astype(np.int64)


def xor8_spans(arr: np.ndarray, ps: np.ndarray, pe: np.ndarray) -> np.ndarray:
    """:func:`xor8` of each span ``arr[ps[j]:pe[j]]``, all spans at once.

    Parameters
    ----------
    arr : (n,) uint8 array
        The bytes.
    ps, pe : (L,) int arrays
        Start and end (exclusive) of each span; an empty span gives 0.

    Returns
    -------
    (L,) int64 array
        The XOR of the bytes of each span.
    """
    if ps.size == 0:
        return np.zeros(0, dtype=np.int64)
    # pairs of reduceat bounds, every other result
    bounds = np.column_stack([ps, pe]).ravel()
    if np.all(np.diff(bounds) >= 0) and np.all(pe > ps) and pe[-1] < arr.size:
        return np.bitwise_xor.reduceat(arr, bounds)[::2].astype(np.int64)
    # overlapping or empty spans: only from malformed input; do it line by line
    return np.array(
        [np.bitwise_xor.reduce(arr[i:j]) if j > i else 0 for i, j in zip(ps, pe)], np.int64
    )
