"""The vectorised parser: many data lines of a buffer at once (:func:`parse_data_spans`,
:func:`parse_data_lines`), the twin of :func:`hallnb.rig.board.lines.scan_data_line` with the
same grammar and checks, for :func:`~hallnb.rig.board.capture.read_capture` and the live
estimator's replay.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import NamedTuple

import numpy as np

from hallnb.errors import InputError
from hallnb.rig.board.checksums import (
    PROTOCOL_VERSION,
    _crc16_right_aligned,
    check_version,
    xor8_spans,
)
from hallnb.rig.board.lines import MAX_COUNT_DIGITS, MAX_UINT_DIGITS, UINT32


class DataLines(NamedTuple):
    """Many parsed data lines (:func:`parse_data_lines`, :func:`parse_data_spans`).

    Parameters
    ----------
    seq, t_us : (T,) int64 arrays
        Sequence counter and ``micros()`` (us) of the ``T`` intact lines, uint32 as sent.
    status : (T, n_sensors) int64 array
        Status byte of each sensor.
    counts : (T, n_sensors, 3) int64 array
        Signed counts after the RES offset.
    ok : (L,) bool array
        Over all ``L`` input lines: which were intact data lines; the other fields hold
        these only, in order.
    """

    seq: np.ndarray
    t_us: np.ndarray
    status: np.ndarray
    counts: np.ndarray
    ok: np.ndarray


#: Value of each byte as an uppercase hex digit, -1 for any other byte.
_HEX_UPPER = np.full(256, -1, dtype=np.int64)
_HEX_UPPER[np.frombuffer(b"0123456789ABCDEF", dtype=np.uint8)] = np.arange(16)
_DOLLAR, _STAR, _COMMA, _MINUS, _ZERO = (ord(c) for c in "$*,-0")


def line_spans(data: bytes) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The lines of a buffer as spans: split at ``\\n``, one ``\\r`` before it removed.

    Parameters
    ----------
    data : bytes
        The buffer (``serial.log`` bytes, for example).

    Returns
    -------
    arr : (n,) uint8 array
        The buffer's bytes (a view).
    starts, ends : (L,) int64 arrays
        Start and end (exclusive, line end removed) of each of the ``L`` lines; the text
        after the last ``\\n`` is a line too (empty if ``data`` ends with one).
    """
    arr = np.frombuffer(data, dtype=np.uint8)
    nl = np.flatnonzero(arr == 10)
    starts = np.concatenate([[0], nl + 1])
    ends = np.concatenate([nl, [arr.size]])
    cr = (ends > starts) & (arr[np.maximum(ends - 1, 0)] == 13) if arr.size else ends > starts
    return arr, starts, ends - cr


def _padded(arr: np.ndarray, lo: int, hi: int, front: int) -> np.ndarray:
    """``arr[lo:hi]`` with ``front`` zero bytes before it and 8 after (windows that reach
    past the region stay inside the copy)."""
    pad = np.zeros(hi - lo + front + 8, dtype=np.uint8)
    pad[front : front + hi - lo] = arr[lo:hi]
    return pad


def _empty_lines(n_lines: int, n_sensors: int) -> DataLines:
    e = np.zeros(0, dtype=np.int64)
    ok = np.zeros(n_lines, dtype=bool)
    return DataLines(e, e, e.reshape(0, n_sensors), e.reshape(0, n_sensors, 3), ok)


def parse_data_spans(
    arr: np.ndarray,
    starts: np.ndarray,
    ends: np.ndarray,
    n_sensors: int,
    version: int | np.ndarray = PROTOCOL_VERSION,
) -> DataLines:
    """Parse the data lines ``arr[starts[j]:ends[j]]`` (line ends removed) all at once.

    The vectorised twin of :func:`scan_data_line`, the same grammar
    (:func:`data_line_re`) and checks: ``$`` first, ``*`` and the check last (``*HHHH``,
    the CRC-16, in protocol v2; ``*HH``, the XOR-8, in v1), ``2 + 4 n_sensors`` fields,
    decimal uint32 ``seq`` and ``t_us`` and counts of at most 5 digits without leading
    zeros or ``-0``, status as two uppercase hex digits. A line is intact exactly when
    :func:`parse_data_line` would return it (tests/rig/test_protocol.py checks line by line).

    Parameters
    ----------
    arr : (n,) uint8 array
        The bytes.
    starts, ends : (L,) int arrays
        Start and end (exclusive) of each line in ``arr``, without its line end.
    n_sensors : int
        Sensors per line (the banner's).
    version : {2, 1} or (L,) int array
        Protocol version of all lines, or of each line (the banner in force).

    Returns
    -------
    DataLines
        ``seq``, ``t_us``, ``status``, ``counts`` of the intact lines, ``ok`` over all.
    """
    starts = np.asarray(starts, dtype=np.int64)
    ends = np.asarray(ends, dtype=np.int64)
    n_sensors = int(n_sensors)
    if starts.size == 0 or arr.size == 0:
        return _empty_lines(starts.size, n_sensors)
    v2 = np.broadcast_to(np.asarray(version) == 2, starts.shape)
    parts = []
    for i in range(0, starts.size, _SPAN_BLOCK):  # in blocks whose arrays stay in the caches
        b = slice(i, i + _SPAN_BLOCK)
        parts.append(_parse_spans(arr, starts[b], ends[b], n_sensors, v2[b]))
    if len(parts) == 1:
        return parts[0]
    return DataLines(*(np.concatenate([p[k] for p in parts]) for k in range(5)))


#: Lines parsed at a time by :func:`parse_data_spans`.
_SPAN_BLOCK = 16384


def _parse_spans(
    arr: np.ndarray, starts: np.ndarray, ends: np.ndarray, n_sensors: int, v2: np.ndarray
) -> DataLines:
    """:func:`parse_data_spans` of one block of lines (``v2``: which are of protocol v2)."""
    k = np.where(v2, 4, 2)  # hex digits of the check
    F = 2 + 4 * n_sensors
    # the shortest and longest lines the grammar allows ("$", fields, commas, "*", check)
    length = ends - starts
    shortest = 1 + (2 + 5 * n_sensors) + (F - 1) + 1
    longest = 1 + (2 * MAX_UINT_DIGITS + (2 + 3 * (MAX_COUNT_DIGITS + 1)) * n_sensors) + F
    cand = np.flatnonzero((length >= shortest + k) & (length <= longest + k))
    if cand.size == 0:
        return _empty_lines(starts.size, n_sensors)
    lo, hi = int(starts[cand].min()), int(ends[cand].max())
    front = longest + 16  # room for the windows before the first line
    pad = _padded(np.asarray(arr, dtype=np.uint8), lo, hi, front)
    s, e, kc = starts[cand] - lo + front, ends[cand] - lo + front, k[cand]
    words = np.ndarray((pad.size - 7,), dtype="<u8", buffer=pad, strides=(1,))
    good, want = _frame_and_check_digits(pad, words, s, e, v2[cand])
    g = np.flatnonzero(good)
    cand, s, star, want, v2c = cand[g], s[g], e[g] - 1 - kc[g], want[g], v2[cand[g]]
    delim, keep = _delimiters(pad, s, star, F)
    if not keep.all():
        cand, star, want, v2c = cand[keep], star[keep], want[keep], v2c[keep]
    if cand.size == 0:
        return _empty_lines(starts.size, n_sensors)
    # one row per field, contiguous: its end and its length
    delim = np.ascontiguousarray(delim.T)  # (F + 1, G)
    width = np.diff(delim, axis=0) - 1  # (F, G)
    fend = delim[1:]
    seq_t, bad = _uint_fields(pad, words, fend[:2], width[:2])
    col = np.arange(2, F)
    cnt = col[(col - 2) % 4 != 0]  # x, y, z of each sensor
    status, bad_s = _hex2_fields(pad, fend[2::4], width[2::4])
    counts, bad_c = _count_fields(pad, words, fend[cnt], width[cnt])
    bad |= bad_c | bad_s
    ps = delim[0] + 1
    got = np.zeros(star.shape, dtype=np.int64)
    i = np.flatnonzero(v2c & ~bad)
    if i.size:
        got[i] = _crc16_right_aligned(pad, star[i], star[i] - ps[i])
    i = np.flatnonzero(~v2c & ~bad)
    if i.size:
        got[i] = xor8_spans(pad, ps[i], star[i])
    bad |= got != want
    keep = ~bad
    ok = np.zeros(starts.size, dtype=bool)
    ok[cand[keep]] = True
    if not keep.all():
        seq_t, status, counts = seq_t[:, keep], status[:, keep], counts[:, keep]
    return DataLines(
        seq=seq_t[0],
        t_us=seq_t[1],
        status=np.ascontiguousarray(status.T),
        counts=np.ascontiguousarray(counts.T).reshape(-1, n_sensors, 3),
        ok=ok,
    )


def _delimiters(
    pad: np.ndarray, s: np.ndarray, star: np.ndarray, F: int
) -> tuple[np.ndarray, np.ndarray]:
    """Positions ``(G, F + 1)`` of the ``$``, the ``F - 1`` commas and the ``*`` of each
    line (``$`` at ``s``, ``*`` at ``star``) that has exactly ``F - 1`` commas between
    them, and the mask of those lines. When the region holds no other ``$`` or ``*`` and
    no other comma (an intact stream), the sorted positions of all of them are already
    the table."""
    isdelim = pad == _COMMA
    dollar, asterisk = pad == _DOLLAR, pad == _STAR
    # one "$" and one "*" per line in all: those of the table's first and last columns,
    # so that every other delimiter is a comma
    only_ends = np.count_nonzero(dollar) == s.size == np.count_nonzero(asterisk)
    isdelim |= dollar
    isdelim |= asterisk
    del dollar, asterisk
    pos = np.flatnonzero(isdelim)
    del isdelim
    if only_ends and pos.size == s.size * (F + 1):
        table = pos.reshape(-1, F + 1)
        if np.array_equal(table[:, 0], s) and np.array_equal(table[:, F], star):
            return table, np.ones(s.size, dtype=bool)
    commas = pos[pad[pos] == _COMMA]
    first = np.searchsorted(commas, s)
    keep = np.searchsorted(commas, star) - first == F - 1
    g = np.flatnonzero(keep)
    table = np.empty((g.size, F + 1), dtype=np.int64)
    table[:, 0] = s[g]
    table[:, 1:F] = commas[first[g][:, None] + np.arange(F - 1)]
    table[:, F] = star[g]
    return table, keep


#: Value of each pair of bytes (the first in the low byte) as two uppercase hex digits,
#: -1 where either is not one.
_HEX_PAIR = np.where(
    (_HEX_UPPER[np.arange(65536) & 0xFF] >= 0) & (_HEX_UPPER[np.arange(65536) >> 8] >= 0),
    _HEX_UPPER[np.arange(65536) & 0xFF] * 16 + _HEX_UPPER[np.arange(65536) >> 8],
    -1,
).astype(np.int32)


def _frame_and_check_digits(
    pad: np.ndarray, words: np.ndarray, s: np.ndarray, e: np.ndarray, v2: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """``$`` first, ``*`` and the check's uppercase hex digits last (four in v2, two in v1):
    the mask, and the check the digits give, from the last 8 bytes of each line as one
    little-endian word."""
    w = words[e - 8]
    last2 = _HEX_PAIR[w >> np.uint64(48)]  # the last two digits
    first2 = _HEX_PAIR[(w >> np.uint64(32)) & np.uint64(0xFFFF)]  # the two before (v2)
    star = np.where(
        v2, (w >> np.uint64(24)) & np.uint64(0xFF), (w >> np.uint64(40)) & np.uint64(0xFF)
    )
    ok = (pad[s] == _DOLLAR) & (star == _STAR) & (last2 >= 0) & ((first2 >= 0) | ~v2)
    want = np.where(v2, first2.astype(np.int64) * 256 + last2, last2)
    return ok, want


#: Per number of digits ``m`` (0-8): the bits of an 8-byte little-endian word that hold
#: its last ``m`` bytes.
_KEEP = np.array([~((1 << (8 * (8 - m))) - 1) & (2**64 - 1) for m in range(9)], dtype=np.uint64)


def _eight_digits(
    words: np.ndarray, end: np.ndarray, m: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """The decimal value of the ``m`` (0-8) bytes before each ``end`` and whether they are
    all digits: the 8 bytes before ``end`` as one little-endian word, XOR "0" (digits
    become 0-9, with no borrow), the bytes before the ``m`` cleared, then tested (a byte
    is above 9 when adding 0x76 sets its top bit, or the top bit is set) and combined in
    pairs, fours and eights (SWAR). In place where it can: these arrays are large."""
    x = words[end - 8]
    x ^= np.uint64(0x3030303030303030)
    x &= _KEEP[m]
    t = x + np.uint64(0x7676767676767676)
    t |= x
    t &= np.uint64(0x8080808080808080)
    digits = t == 0
    del t
    for mul, shift, mask in (
        (10 * 256 + 1, 8, 0x00FF00FF00FF00FF),
        (100 * 65536 + 1, 16, 0x0000FFFF0000FFFF),
        (10000 * 2**32 + 1, 32, 2**64 - 1),
    ):
        x *= np.uint64(mul)
        x >>= np.uint64(shift)
        x &= np.uint64(mask)
    return x.view(np.int64), digits


def _uint_fields(
    pad: np.ndarray, words: np.ndarray, fend: np.ndarray, n: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Values ``(K, G)`` of the uint32 fields of ``n`` bytes before ``fend`` (``K`` fields
    of ``G`` lines; ``0`` or a non-zero digit and up to 9 more, below 2**32) and, per line,
    whether one is not."""
    bad = (n < 1) | (n > MAX_UINT_DIGITS) | ((pad[fend - n] == _ZERO) & (n > 1))
    val, ok = _eight_digits(words, fend, np.clip(n, 0, 8))
    bad |= ~ok
    two = np.flatnonzero(n > 8)  # 9 or 10 digits: the first 1 or 2 in a second word
    if two.size:
        end, k = fend.ravel()[two], n.ravel()[two]
        high, ok = _eight_digits(words, end - 8, np.clip(k - 8, 0, 8))
        val.ravel()[two] += high * 10**8
        bad.ravel()[two] |= ~ok
    bad |= val >= UINT32
    return val, bad.any(axis=0)


def _count_fields(
    pad: np.ndarray, words: np.ndarray, fend: np.ndarray, n: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Values ``(K, G)`` of the count fields of ``n`` bytes before ``fend`` (``0``, or an
    optional ``-`` and a non-zero digit and up to 4 more) and, per line, whether one is
    not."""
    fstart = fend - n
    neg = pad[fstart] == _MINUS
    fstart += neg
    lead = pad[fstart] == _ZERO
    del fstart
    n = np.minimum(n, 64).astype(np.int8)  # (small ints: less to move)
    m = n - neg.view(np.int8)  # digits
    bad = (m < 1) | (m > MAX_COUNT_DIGITS)
    bad |= lead & (n > 1)  # a leading zero, "-0"
    np.clip(m, 0, 8, out=m)
    val, ok = _eight_digits(words, fend, m)
    bad |= ~ok
    np.negative(val, out=val, where=neg)
    return val, bad.any(axis=0)


#: Value of each byte as an uppercase hex digit, -1 for any other byte (int16).
_HEX16 = _HEX_UPPER.astype(np.int16)


def _hex2_fields(pad: np.ndarray, fend: np.ndarray, n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Values ``(K, G)`` int64 of the two-uppercase-hex-digit fields ending at ``fend``
    (``n`` bytes long), and per line whether one is not."""
    h1 = _HEX16[pad[fend - 2]]
    h0 = _HEX16[pad[fend - 1]]
    bad = ((n != 2) | (h1 < 0) | (h0 < 0)).any(axis=0)
    return (h1 * 16 + h0).astype(np.int64), bad


def parse_data_lines(
    lines: Sequence[bytes], n_sensors: int, version: int = PROTOCOL_VERSION
) -> DataLines:
    """Parse many data lines at once (the batch twin of :func:`parse_data_line`).

    Parameters
    ----------
    lines : sequence of bytes
        Data lines (CRLF optional), without other newlines inside.
    n_sensors : int
        Sensors per line (from the banner).
    version : {2, 1}
        Protocol version of the lines (the banner's): 2 (CRC-16) or 1 (XOR-8).

    Returns
    -------
    DataLines
        ``seq, t_us`` ``(T,)``, ``status`` ``(T, n_sensors)``, ``counts``
        ``(T, n_sensors, 3)`` int64 of the ``T`` intact lines, in order, and ``ok``
        ``(len(lines),)``: which input lines were intact.

    Raises
    ------
    InputError
        A line holds a newline, or ``version`` is not 1 or 2.
    """
    lines = [bytes(ln).rstrip(b"\r\n") for ln in lines]
    if any(b"\n" in ln for ln in lines):
        raise InputError("parse_data_lines: a line holds a newline; pass one line per item")
    check_version(version, "parse_data_lines: version", InputError)
    if not lines:
        return _empty_lines(0, int(n_sensors))
    arr, starts, ends = line_spans(b"\n".join(lines))
    return parse_data_spans(arr, starts, ends, int(n_sensors), int(version))
