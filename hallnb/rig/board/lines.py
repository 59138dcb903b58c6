"""Data lines of protocols v1 and v2 (docs/protocol.md), one line at a time.

``$<seq>,<t_us>,<st1>,<x1>,<y1>,<z1>,...,<stN>,<xN>,<yN>,<zN>*<check>`` ending in CRLF, where
``check`` covers every byte between ``$`` and ``*``: in v2 (written by the firmware and the
simulator) the CRC-16/CCITT-FALSE as four uppercase hex digits, in v1 (read for old takes)
their XOR as two uppercase hex digits. Lines starting ``! `` are diagnostics.

This module holds the one grammar of a data line (:func:`data_line_re`), the one formatter
(:func:`format_data_lines`, vectorised; :func:`format_data_line` for one line) and the
per-line parser :func:`scan_data_line` (under :func:`parse_data_line` and the stream reader,
:mod:`hallnb.rig.board.reader`, which adds counters, resync and unwrapping). Its vectorised
twin over many lines is :func:`hallnb.rig.board.spans.parse_data_spans`;
tests/rig/test_protocol.py checks that the two accept the same lines with the same values.
"""

from __future__ import annotations

import re
from collections.abc import Iterable
from dataclasses import dataclass
from functools import cache
from typing import NoReturn

import numpy as np

from hallnb.errors import ProtocolError
from hallnb.rig.board.checksums import (
    CHECK_DIGITS,
    PROTOCOL_VERSION,
    check_version,
    crc16,
    xor8,
    xor8_spans,
)

UINT32 = 1 << 32


@dataclass(frozen=True)
class DataLine:
    """One parsed data line.

    Parameters
    ----------
    seq : int
        The board's sequence counter, uint32 as sent.
    t_us : int
        The board's ``micros()`` at the trigger (us), uint32 as sent.
    status : tuple of int
        Status byte of each sensor, ``n_sensors`` of them.
    counts : (n_sensors, 3) int64 array
        Signed counts after the RES offset (x, y, z per sensor).
    """

    seq: int
    t_us: int
    status: tuple[int, ...]
    counts: np.ndarray


# ====================================================================== the grammar
# The data line grammar (docs/protocol.md), one definition for every reader: decimal
# uint32 without leading zeros, counts of at most 5 digits (16-bit counts after the RES
# offset) without leading zeros or "-0", status as two uppercase hex digits, the check as
# two (v1) or four (v2) uppercase hex digits, ASCII only, nothing else.
_UINT = rb"(?:0|[1-9][0-9]{0,9})"
_COUNT = rb"(?:0|-?[1-9][0-9]{0,4})"
_HEX2 = rb"[0-9A-F]{2}"
_CHECK = {1: _HEX2, 2: rb"[0-9A-F]{4}", None: rb"[0-9A-F]{2}(?:[0-9A-F]{2})?"}
_SENSOR = rb"," + _HEX2 + (rb"," + _COUNT) * 3
#: Most digits a count may have in a data line.
MAX_COUNT_DIGITS = 5
#: Most digits of ``seq`` and ``t_us`` (uint32).
MAX_UINT_DIGITS = 10
_FIELD_RE = {
    "uint": (re.compile(_UINT), "a decimal uint32 with no sign, no leading zeros"),
    "status": (re.compile(_HEX2), "two uppercase hex digits"),
    "count": (
        re.compile(_COUNT),
        "a decimal count of at most 5 digits, '-' only before a non-zero value, no leading zeros",
    ),
}


@cache
def data_line_re(n_sensors: int | None = None, version: int | None = None) -> re.Pattern[bytes]:
    """The compiled data line grammar (``fullmatch`` a line without its line end).

    A line is a valid data line when it matches, its check agrees, and ``seq`` and
    ``t_us`` are below 2**32; :func:`scan_data_line` tests exactly that, for
    :func:`parse_data_line` and the stream reader, and :func:`parse_data_spans` the same
    over many lines at once.

    Parameters
    ----------
    n_sensors : int, optional
        The number of sensors the line must carry; None: one or more.
    version : {1, 2}, optional
        The check must have this version's form (2 or 4 hex digits); None: either form
        (the version is then the line's, by the check's length).

    Returns
    -------
    re.Pattern of bytes
        Group 1 is the payload (between ``$`` and ``*``), group 2 the check.
    """
    if version is not None:
        check_version(version, "data_line_re")
    body = _SENSOR * n_sensors if n_sensors else rb"(?:" + _SENSOR + rb")+"
    return re.compile(rb"\$(" + _UINT + rb"," + _UINT + body + rb")\*(" + _CHECK[version] + rb")")


# ====================================================================== formatting
def format_data_lines(
    seq: object,
    t_us: object,
    status: object,
    counts: object,
    version: int = PROTOCOL_VERSION,
) -> list[bytes]:
    """Data lines for a block of samples, CRLF included (vectorised).

    The one formatter of the package: :func:`format_data_line` (one line) and the
    simulator (:mod:`hallnb.rig.sim.serialstream`) write through it.

    Parameters
    ----------
    seq, t_us : (T,) ints
        Sequence counter and the board's ``micros()`` (us); both taken modulo 2**32.
    status : (T, n_sensors) ints
        Status byte of each sensor (taken modulo 256).
    counts : (T, n_sensors, 3) ints
        Signed counts after the RES offset, at most 5 digits each.
    version : {2, 1}
        Protocol version: 2 (CRC-16, ``*HHHH``, the default) or 1 (XOR-8, ``*HH``).

    Returns
    -------
    list of bytes
        ``T`` lines ``$<seq>,<t_us>,<st1>,<x1>,<y1>,<z1>,...*<check>\\r\\n``.

    Raises
    ------
    ProtocolError
        Shapes that disagree, a count with more digits than the grammar allows, or a
        ``version`` other than 1 or 2.
    """
    version = check_version(version, "data line")
    seq = np.asarray(seq, dtype=np.int64).reshape(-1)
    t_us = np.asarray(t_us, dtype=np.int64).reshape(-1)
    status = np.asarray(status, dtype=np.int64)
    counts = np.asarray(counts, dtype=np.int64)
    T = seq.size
    if status.ndim != 2 or status.shape[0] != T or t_us.size != T:
        raise ProtocolError(
            f"data lines: expected seq and t_us of shape (T,) and status of shape "
            f"(T, n_sensors), got {seq.shape}, {t_us.shape} and {status.shape}"
        )
    if counts.shape != (*status.shape, 3):
        raise ProtocolError(
            f"data lines: expected counts of shape {(*status.shape, 3)} for status of shape "
            f"{status.shape}, got {counts.shape}"
        )
    _check_count_digits(counts)
    if T == 0:
        return []
    text = _payload_text(seq, t_us, status, counts)
    payloads = text.split("\n")[:-1]
    if version == 2:
        out = "".join(f"${p}*{crc16(p.encode('ascii')):04X}\r\n" for p in payloads)
    else:  # the XOR-8 of every payload at once
        raw = np.frombuffer(text.encode("ascii"), dtype=np.uint8)
        nl = np.flatnonzero(raw == 10)
        cc = xor8_spans(raw, np.concatenate([[0], nl[:-1] + 1]), nl).tolist()
        out = "".join(f"${p}*{c:02X}\r\n" for p, c in zip(payloads, cc))
    return out.encode("ascii").splitlines(keepends=True)


def _check_count_digits(counts: np.ndarray) -> None:
    """Raise :class:`ProtocolError` if a count needs more than :data:`MAX_COUNT_DIGITS`."""
    if counts.size and int(np.abs(counts).max()) >= 10**MAX_COUNT_DIGITS:
        raise ProtocolError(
            f"data line: counts must have at most 5 digits, got {int(np.abs(counts).max())}"
        )


def _payload_text(seq: np.ndarray, t_us: np.ndarray, status: np.ndarray, counts: np.ndarray) -> str:
    """The payloads (between ``$`` and ``*``) of all lines, each followed by ``\\n``."""
    T, N = status.shape
    block = np.empty((T, 2 + 4 * N), dtype=np.int64)
    block[:, 0], block[:, 1] = seq % UINT32, t_us % UINT32
    block[:, 2::4] = status & 0xFF
    for k in range(3):
        block[:, 3 + k :: 4] = counts[:, :, k]
    fmt = "%d,%d" + ",%02X,%d,%d,%d" * N
    return ((fmt + "\n") * T) % tuple(block.ravel().tolist())


def format_data_line(
    seq: int, t_us: int, status: Iterable[int], counts: object, version: int = PROTOCOL_VERSION
) -> bytes:
    """A complete data line, CRLF included: :func:`format_data_lines` for one sample.

    Parameters
    ----------
    seq, t_us : int
        Sequence counter and the board's ``micros()`` (us); both taken modulo 2**32.
    status : sequence of int
        Status byte of each sensor (taken modulo 256).
    counts : (n_sensors, 3) ints
        Signed counts after the RES offset, at most 5 digits each.
    version : {2, 1}
        Protocol version: 2 (CRC-16, ``*HHHH``, the default) or 1 (XOR-8, ``*HH``).

    Returns
    -------
    bytes
        ``$<seq>,<t_us>,<st1>,<x1>,<y1>,<z1>,...*<check>\\r\\n``.

    Raises
    ------
    ProtocolError
        Status and counts disagree in the number of sensors, a count has more digits
        than the grammar allows, or ``version`` is not 1 or 2.
    """
    counts = np.asarray(counts, dtype=np.int64).reshape(-1, 3)
    status = list(status)
    if len(status) != len(counts):
        raise ProtocolError(f"data line: {len(status)} status bytes for {len(counts)} sensors")
    st = np.asarray([int(s) for s in status], dtype=np.int64).reshape(1, -1)
    lines = format_data_lines([int(seq) % UINT32], [int(t_us) % UINT32], st, counts[None], version)
    return lines[0]


# ====================================================================== parsing, one line
#: What :func:`scan_data_line` found: an intact data line; not the grammar (of the
#: version); a bad check; intact but another number of sensors; ``seq`` or ``t_us`` past
#: uint32.
LINE_OK, LINE_MALFORMED, LINE_BAD_CHECK, LINE_WRONG_COUNT, LINE_OUT_OF_RANGE = range(5)


def scan_data_line(
    text: bytes, pattern: re.Pattern[bytes], n_sensors: int | None = None
) -> tuple[int, tuple]:
    """Read one data line into its fields, or say why it is none (no exceptions).

    The per-line form of the parser (:func:`parse_data_line` and the stream reader call
    it; :func:`parse_data_spans` is its vectorised twin, tested to agree).

    Parameters
    ----------
    text : bytes
        The line without its line end.
    pattern : re.Pattern of bytes
        ``data_line_re(None, version)`` for the version in force.
    n_sensors : int, optional
        The number of sensors the line must carry (the banner's); None: any.

    Returns
    -------
    code : int
        :data:`LINE_OK`, :data:`LINE_MALFORMED`, :data:`LINE_BAD_CHECK`,
        :data:`LINE_WRONG_COUNT` or :data:`LINE_OUT_OF_RANGE`, tested in this order.
    fields : tuple
        For :data:`LINE_OK` ``(seq, t_us, status, counts)`` with ``status`` a tuple of
        ``n`` ints and ``counts`` a list of ``3 n`` ints (x, y, z per sensor); for a bad
        check ``(version, check in the line, check of the bytes)``; for a wrong count
        ``(n,)``; out of range ``(seq, t_us)``; malformed ``()``.
    """
    m = pattern.fullmatch(text)
    if m is None:
        return LINE_MALFORMED, ()
    payload, cc = m.groups()
    want = int(cc, 16)
    if len(cc) == 4:
        got, v = crc16(payload), 2
    else:
        got, v = xor8(payload), 1
    if got != want:
        return LINE_BAD_CHECK, (v, want, got)
    parts = payload.split(b",")
    n = (len(parts) - 2) >> 2
    if n_sensors is not None and n != n_sensors:
        return LINE_WRONG_COUNT, (n,)
    status = tuple([int(s, 16) for s in parts[2::4]])
    del parts[2::4]
    nums = list(map(int, parts))
    seq, t_us = nums[0], nums[1]
    if seq >= UINT32 or t_us >= UINT32:
        return LINE_OUT_OF_RANGE, (seq, t_us)
    return LINE_OK, (seq, t_us, status, nums[2:])


def parse_data_line(
    line: bytes | str, n_sensors: int | None = None, version: int | None = None
) -> DataLine:
    """Parse one data line (with or without its line end).

    Accepts exactly the lines the stream reader accepts (:func:`data_line_re`, the check,
    uint32 ``seq`` and ``t_us``: :func:`scan_data_line`) under a banner of protocol
    ``version``.

    Parameters
    ----------
    line : bytes or str
        The line.
    n_sensors : int, optional
        The number of sensors the line must carry.
    version : {1, 2}, optional
        1 (``*HH``, XOR-8) or 2 (``*HHHH``, CRC-16); None: the line's own form, by the
        check's length (the reader's rule for lines before any banner).

    Returns
    -------
    DataLine
        ``seq``, ``t_us``, ``status`` and ``counts`` ``(n_sensors, 3)``.

    Raises
    ------
    ProtocolError
        Saying what is wrong: no ``$``, no check of the version's form at the end, a bad
        check, a wrong number of fields (for ``n_sensors`` sensors, if given), or which
        field breaks the grammar, what it expected and what it got.
    """
    if version is not None:
        version = check_version(version, "data line")
    if isinstance(line, str):
        line = line.encode("ascii", errors="replace")
    text = line.rstrip(b"\r\n")
    code, fields = scan_data_line(text, data_line_re(None, version), n_sensors)
    if code == LINE_OK:
        seq, t_us, status, counts = fields
        counts = np.array(counts, dtype=np.int64).reshape(len(status), 3)
        return DataLine(seq=seq, t_us=t_us, status=status, counts=counts)
    if code == LINE_MALFORMED:
        _explain(text, version)
    if code == LINE_BAD_CHECK:
        v, want, got = fields
        what, k = ("CRC-16 checksum", 4) if v == 2 else ("checksum", 2)
        raise ProtocolError(
            f"data line: {what} mismatch (line says {want:0{k}X}, bytes give {got:0{k}X})"
        )
    if code == LINE_WRONG_COUNT:
        raise ProtocolError(f"data line: expected {n_sensors} sensors, got {fields[0]}")
    seq, t_us = fields
    raise ProtocolError(f"data line: seq and t_us must be uint32, got {seq}, {t_us}")


def _field_name(i: int) -> str:
    if i < 2:
        return ("seq", "t_us")[i]
    k, j = divmod(i - 2, 4)
    return f"{('st', 'x', 'y', 'z')[j]}{k + 1}"


def _explain(text: bytes, version: int | None) -> NoReturn:
    """Raise the :class:`ProtocolError` saying why ``text`` is not a data line (of
    ``version``; None: of either)."""
    if not text.startswith(b"$"):
        raise ProtocolError(f"data line: expected '$' first, got {text[:20]!r}")
    star = text.rfind(b"*")
    k = len(text) - star - 1 if star >= 0 else -1
    if version is None:
        want, ok = "'*' and 2 (v1) or 4 (v2) uppercase hex digits", k in (2, 4)
    else:
        want = f"'*' and {CHECK_DIGITS[version]} uppercase hex digits (protocol v{version})"
        ok = k == CHECK_DIGITS[version]
    if not ok:
        raise ProtocolError(f"data line: expected {want} at the end, got {text[-6:]!r}")
    payload, cc = text[1:star], text[star + 1 :]
    if re.fullmatch(rb"[0-9A-F]+", cc) is None:
        raise ProtocolError(f"data line: checksum {cc!r}: expected uppercase hex digits")
    parts = payload.split(b",")
    if (len(parts) - 2) % 4 != 0 or len(parts) < 6:
        raise ProtocolError(f"data line: expected 2 + 4 * n_sensors fields, got {len(parts)}")
    for i, v in enumerate(parts):
        kind = "uint" if i < 2 else ("status" if (i - 2) % 4 == 0 else "count")
        pattern, what = _FIELD_RE[kind]
        if pattern.fullmatch(v) is None:
            raise ProtocolError(
                f"data line: field {i + 1} ({_field_name(i)}): expected {what}, got {v!r}"
            )
    raise ProtocolError(f"data line: does not follow the protocol: {text[:60]!r}")
