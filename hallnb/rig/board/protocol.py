"""Serial protocols v1 and v2: banner, data lines and diagnostics (docs/protocol.md).

ASCII lines ending in CRLF:

- banner, after each reset, with the protocol version:
  ``# hallnb-fw 2 sensors=3 addr=0x0C,0x0D,0x0E gain=0 res=1 osr=0 filt=2 hallconf=0xC rate=90``
- data: ``$<seq>,<t_us>,<st1>,<x1>,<y1>,<z1>,...,<stN>,<xN>,<yN>,<zN>*<check>`` where
  ``check`` covers every byte between ``$`` and ``*``: in v2 (written by the firmware and
  the simulator) the CRC-16/CCITT-FALSE as four uppercase hex digits, in v1 (read for old
  takes) their XOR as two uppercase hex digits;
- diagnostics: lines starting with ``! ``.

This module holds the one grammar of a data line (:func:`data_line_re`), the one formatter
(:func:`format_data_lines`, vectorised; :func:`format_data_line` for one line) and the one
parser, in two forms side by side: :func:`scan_data_line` for one line (under
:func:`parse_data_line` and the stream reader, :mod:`hallnb.rig.board.reader`, which adds
counters, resync and unwrapping) and :func:`parse_data_spans` for many lines at once (under
:func:`parse_data_lines` and the live estimator's replay); tests/test_protocol.py checks
that the two accept the same lines with the same values.
"""

from __future__ import annotations

import binascii
import math
import re
from collections.abc import Sequence
from dataclasses import dataclass, field
from functools import cache, reduce
from operator import xor
from typing import NamedTuple, NoReturn

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view

from hallnb.errors import InputError, ProtocolError
from hallnb.physics.mlx90393 import MLX90393Settings

__all__ = [
    "BANNER_PREFIX",
    "CHECK_DIGITS",
    "LINE_BAD_CHECK",
    "LINE_MALFORMED",
    "LINE_OK",
    "LINE_OUT_OF_RANGE",
    "LINE_WRONG_COUNT",
    "PROTOCOL_VERSION",
    "PROTOCOL_VERSIONS",
    "Banner",
    "DataLine",
    "DataLines",
    "checksum",
    "crc16",
    "crc16_spans",
    "data_line_re",
    "format_data_line",
    "format_data_lines",
    "line_spans",
    "line_version",
    "parse_data_line",
    "parse_data_lines",
    "parse_data_spans",
    "scan_data_line",
    "xor8",
    "xor8_spans",
]

#: The version the firmware and the simulator write.
PROTOCOL_VERSION = 2
#: The versions the readers accept.
PROTOCOL_VERSIONS = (1, 2)
#: Hex digits of the check after ``*``, per version.
CHECK_DIGITS = {1: 2, 2: 4}
BANNER_PREFIX = "# hallnb-fw "
UINT32 = 1 << 32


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


def _check_version(version: object, what: str) -> int:
    if version not in PROTOCOL_VERSIONS or isinstance(version, bool):
        raise ProtocolError(f"{what}: unknown protocol version {version!r}; expected 1 or 2")
    return int(version)


def checksum(payload: bytes, version: int = PROTOCOL_VERSION) -> int:
    """The check of a payload in a protocol version.

    Parameters
    ----------
    payload : bytes
        The text between ``$`` and ``*``.
    version : {2, 1}
        2: :func:`crc16`; 1: :func:`xor8`.

    Returns
    -------
    int
        The check.

    Raises
    ------
    ProtocolError
        ``version`` is not 1 or 2.
    """
    return crc16(payload) if _check_version(version, "checksum") == 2 else xor8(payload)


#: Grammar of each banner field's value (ASCII only; ``fullmatch``).
_BANNER_VALUE = {
    "sensors": (re.compile(r"[1-9][0-9]{0,2}"), "a number of sensors (1-999)"),
    "addr": (
        re.compile(r"0x[0-9A-F]{2}(?:,0x[0-9A-F]{2})*"),
        "comma-separated 7-bit I2C addresses as 0xHH (uppercase hex)",
    ),
    "gain": (re.compile(r"[0-9]"), "one digit"),
    "res": (re.compile(r"[0-9](?::[0-9]:[0-9])?"), "one digit, or x:y:z"),
    "osr": (re.compile(r"[0-9]"), "one digit"),
    "filt": (re.compile(r"[0-9]"), "one digit"),
    "hallconf": (re.compile(r"0x[0-9A-F]"), "0xH (one uppercase hex digit)"),
    "rate": (
        re.compile(r"(?:0|[1-9][0-9]*)(?:\.[0-9]+)?"),
        "a decimal number of Hz (90, 45.5; no sign, no exponent)",
    ),
}
_BANNER_REQUIRED = ("sensors", "addr", "gain", "res", "osr", "filt", "rate")
_VERSION = re.compile(r"0|[1-9][0-9]*")


def _format_rate(rate: float) -> str:
    """``rate`` in the banner's grammar: positional decimal, shortest round trip."""
    return np.format_float_positional(float(rate), trim="-")


@dataclass(frozen=True)
class Banner:
    """The board's self-description, printed after every reset.

    Parameters
    ----------
    addresses : tuple of int
        7-bit I2C address of each sensor (0x00-0x7F), at least one.
    settings : MLX90393Settings
        The measurement settings of all sensors.
    rate : float
        Nominal sampling rate (Hz), finite and > 0.
    version : int
        Protocol version of the data lines that follow: 2 (CRC-16, the default) or 1
        (XOR-8).

    Raises
    ------
    InputError
        A value the banner line cannot carry.
    """

    addresses: tuple[int, ...] = (0x0C, 0x0D, 0x0E)
    settings: MLX90393Settings = field(default_factory=MLX90393Settings)
    rate: float = 90.0
    version: int = PROTOCOL_VERSION

    def __post_init__(self) -> None:
        addr = tuple(self.addresses)
        if not addr:
            raise InputError("banner addresses: expected at least one, got ()")
        bad = [a for a in addr if not (isinstance(a, (int, np.integer)) and 0 <= a <= 0x7F)]
        if bad:
            raise InputError(f"banner addresses: expected 7-bit I2C addresses, got {bad}")
        if len(addr) > 999:
            raise InputError(f"banner addresses: expected at most 999, got {len(addr)}")
        if not (math.isfinite(self.rate) and self.rate > 0):
            raise InputError(f"banner rate: expected a finite rate > 0 Hz, got {self.rate!r}")
        if self.version not in PROTOCOL_VERSIONS or isinstance(self.version, bool):
            raise InputError(f"banner version: expected 1 or 2, got {self.version!r}")
        object.__setattr__(self, "version", int(self.version))
        object.__setattr__(self, "addresses", tuple(int(a) for a in addr))

    @property
    def n_sensors(self) -> int:
        """The number of sensors (one per address)."""
        return len(self.addresses)

    def format(self) -> str:
        """The banner line.

        Returns
        -------
        str
            ``# hallnb-fw <version> sensors=... rate=...`` without its CRLF.
        """
        f = self.settings.banner_fields()
        addr = ",".join(f"0x{a:02X}" for a in self.addresses)
        return (
            f"{BANNER_PREFIX}{self.version} sensors={self.n_sensors} addr={addr} "
            f"gain={f['gain']} res={f['res']} osr={f['osr']} filt={f['filt']} "
            f"hallconf={f['hallconf']} rate={_format_rate(self.rate)}"
        )

    @classmethod
    def parse(cls, line: str | bytes) -> Banner:
        """Parse a banner line (a trailing CR/LF is allowed, nothing else).

        The grammar is strict (docs/protocol.md): version 1 or 2, single spaces between
        fields, each field once, no unknown field, values as the firmware writes them
        (decimal without sign or leading zeros, uppercase hex ``0xHH`` addresses of 7 bits,
        a positional decimal rate > 0).

        Parameters
        ----------
        line : str or bytes
            The line.

        Returns
        -------
        Banner

        Raises
        ------
        ProtocolError
            Saying which field breaks the grammar.
        """
        if isinstance(line, bytes):
            line = line.decode("ascii", errors="replace")
        text = line.rstrip("\r\n")
        version, kv = _banner_fields(text)
        n = int(kv["sensors"])
        addresses = tuple(int(a, 16) for a in kv["addr"].split(","))
        if len(addresses) != n:
            raise ProtocolError(
                f"banner: sensors={n} but {len(addresses)} address(es) in addr={kv['addr']}"
            )
        if max(addresses) > 0x7F:
            raise ProtocolError(
                f"banner: field addr: expected 7-bit I2C addresses (0x00-0x7F), got {kv['addr']!r}"
            )
        rate = float(kv["rate"])
        if not (math.isfinite(rate) and rate > 0):
            raise ProtocolError(
                f"banner: field rate: expected a finite rate > 0 Hz, got {kv['rate']!r}"
            )
        settings = _banner_settings(kv, text)
        return cls(addresses=addresses, settings=settings, rate=rate, version=version)


def _banner_fields(text: str) -> tuple[int, dict[str, str]]:
    """The version and the ``key=value`` fields of a banner line, each in its grammar."""
    if not text.startswith(BANNER_PREFIX):
        raise ProtocolError(f"banner: expected a line starting {BANNER_PREFIX!r}, got {text!r}")
    parts = text[len(BANNER_PREFIX) :].split(" ")
    if "" in parts:
        raise ProtocolError(f"banner: expected fields separated by single spaces, got {text!r}")
    if _VERSION.fullmatch(parts[0]) is None:
        raise ProtocolError(f"banner: version must be an integer, got {parts[0]!r}")
    version = int(parts[0])
    if version not in PROTOCOL_VERSIONS:
        raise ProtocolError(f"banner: protocol version {version} is not supported (want 1 or 2)")
    kv: dict[str, str] = {}
    for p in parts[1:]:
        k, eq, v = p.partition("=")
        if not eq:
            raise ProtocolError(f"banner: expected key=value, got {p!r} in {text!r}")
        if k not in _BANNER_VALUE:
            raise ProtocolError(
                f"banner: unknown field {k!r} in {text!r}; expected {', '.join(_BANNER_VALUE)}"
            )
        if k in kv:
            raise ProtocolError(f"banner: field {k} given twice in {text!r}")
        pattern, what = _BANNER_VALUE[k]
        if pattern.fullmatch(v) is None:
            raise ProtocolError(f"banner: field {k}: expected {what}, got {v!r}")
        kv[k] = v
    missing = [k for k in _BANNER_REQUIRED if k not in kv]
    if missing:
        raise ProtocolError(f"banner: missing field(s) {', '.join(missing)} in {text!r}")
    return version, kv


def _banner_settings(kv: dict[str, str], text: str) -> MLX90393Settings:
    """The sensor settings of a banner's fields (illegal combinations refused)."""
    try:
        res_parts = [int(r) for r in kv["res"].split(":")]
        return MLX90393Settings(
            gain=int(kv["gain"]),
            res=res_parts[0] if len(res_parts) == 1 else tuple(res_parts),
            osr=int(kv["osr"]),
            filt=int(kv["filt"]),
            hallconf=int(kv.get("hallconf", "0xC"), 16),
        )
    except ValueError as exc:  # InputError from the settings
        raise ProtocolError(f"banner: bad value in {text!r}: {exc}") from exc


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
        (the version is then the line's, by the check's length: :func:`line_version`).

    Returns
    -------
    re.Pattern of bytes
        Group 1 is the payload (between ``$`` and ``*``), group 2 the check.
    """
    if version is not None:
        _check_version(version, "data_line_re")
    body = _SENSOR * n_sensors if n_sensors else rb"(?:" + _SENSOR + rb")+"
    return re.compile(rb"\$(" + _UINT + rb"," + _UINT + body + rb")\*(" + _CHECK[version] + rb")")


def line_version(check: bytes) -> int:
    """The protocol version a matched check field belongs to.

    Parameters
    ----------
    check : bytes
        The hex digits after ``*``.

    Returns
    -------
    int
        2 for four digits (CRC-16), 1 otherwise (two digits, XOR-8).
    """
    return 2 if len(check) == 4 else 1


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
    version = _check_version(version, "data line")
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
    if version == 2:
        out = "".join(
            f"${p}*{binascii.crc_hqx(p.encode('ascii'), 0xFFFF):04X}\r\n"
            for p in text.split("\n")[:-1]
        ).encode("ascii")
        return out.splitlines(keepends=True)
    if T < _XOR8_BLOCK:  # a few lines: numpy's per-call cost would dominate
        return [
            f"${p}*{xor8(p.encode('ascii')):02X}\r\n".encode("ascii") for p in text.split("\n")[:-1]
        ]
    return _xor8_lines(text)


#: From this many lines on, the XOR-8 checks come from one running XOR over all bytes.
_XOR8_BLOCK = 16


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


def _xor8_lines(text: str) -> list[bytes]:
    """Protocol v1 lines of the ``\\n``-terminated payloads ``text``: the XOR-8 of each
    payload from one running XOR over all bytes."""
    raw = np.frombuffer(text.encode("ascii"), dtype=np.uint8)
    nl = np.flatnonzero(raw == 10)
    cum = np.bitwise_xor.accumulate(raw)
    end = cum[nl - 1]  # xor up to the last payload byte
    start = np.concatenate([[0], cum[nl[:-1]]]).astype(np.uint8)  # up to the previous '\n'
    cc = end ^ start
    payloads = text.split("\n")[:-1]
    out = ("".join(f"${p}*{c:02X}\r\n" for p, c in zip(payloads, cc.tolist()))).encode("ascii")
    lens = np.array([len(p) + 6 for p in payloads])
    ends = np.cumsum(lens)
    return [out[a:b] for a, b in zip(ends - lens, ends)]


def format_data_line(
    seq: int, t_us: int, status: object, counts: object, version: int = PROTOCOL_VERSION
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
        got, v = binascii.crc_hqx(payload, 0xFFFF), 2
    else:
        got, v = reduce(xor, payload, 0), 1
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
        version = _check_version(version, "data line")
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


# ====================================================================== parsing, many lines
#: Value of each byte as an uppercase hex digit, -1 for any other byte.
_HEX_UPPER = np.full(256, -1, dtype=np.int64)
_HEX_UPPER[np.frombuffer(b"0123456789ABCDEF", dtype=np.uint8)] = np.arange(16)
_DOLLAR, _STAR, _COMMA, _MINUS, _ZERO = (ord(c) for c in "$*,-0")
#: Spans up to this long get their CRC-16 from the column tables; longer ones one by one.
_CRC_COLUMNS = 512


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


def _padded(arr: np.ndarray, lo: int, hi: int, front: int) -> np.ndarray:
    """``arr[lo:hi]`` with ``front`` zero bytes before it and 8 after (windows that reach
    past the region stay inside the copy)."""
    pad = np.zeros(hi - lo + front + 8, dtype=np.uint8)
    pad[front : front + hi - lo] = arr[lo:hi]
    return pad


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
    """:func:`crc16` of the spans ``pad[pe - n : pe]`` (``n`` at most :data:`_CRC_COLUMNS`,
    at least that many bytes plus one before each ``pe`` in ``pad``), from the tables of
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


def crc16_spans(arr: np.ndarray, ps: np.ndarray, pe: np.ndarray) -> np.ndarray:
    """:func:`crc16` of each span ``arr[ps[j]:pe[j]]``, all spans at once.

    Parameters
    ----------
    arr : (n,) uint8 array
        The bytes.
    ps, pe : (L,) int arrays
        Start and end (exclusive) of each span; an empty span gives 0xFFFF.

    Returns
    -------
    (L,) int64 array
        The CRC-16/CCITT-FALSE of each span.
    """
    ps = np.asarray(ps, dtype=np.int64)
    pe = np.asarray(pe, dtype=np.int64)
    n = np.maximum(pe - ps, 0)
    crc = np.full(ps.shape, 0xFFFF, dtype=np.int64)
    short = np.flatnonzero((n > 0) & (n <= _CRC_COLUMNS))
    if short.size:
        lo, hi = int(ps[short].min()), int(pe[short].max())
        front = int(n[short].max()) + 1
        pad = _padded(np.asarray(arr, dtype=np.uint8), lo, hi, front)
        crc[short] = _crc16_right_aligned(pad, pe[short] - lo + front, n[short])
    for j in np.flatnonzero(n > _CRC_COLUMNS):  # long spans: one call each
        crc[j] = binascii.crc_hqx(np.asarray(arr[ps[j] : pe[j]], dtype=np.uint8).tobytes(), 0xFFFF)
    return crc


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
    :func:`parse_data_line` would return it (tests/test_protocol.py checks line by line).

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
    if starts.size > _SPAN_BLOCK:  # in blocks whose arrays stay in the CPU's caches
        parts = [
            _parse_spans(
                arr,
                starts[i : i + _SPAN_BLOCK],
                ends[i : i + _SPAN_BLOCK],
                n_sensors,
                v2[i : i + _SPAN_BLOCK],
            )
            for i in range(0, starts.size, _SPAN_BLOCK)
        ]
        return DataLines(*(np.concatenate([p[k] for p in parts]) for k in range(5)))
    return _parse_spans(arr, starts, ends, n_sensors, v2)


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
    if version not in PROTOCOL_VERSIONS or isinstance(version, bool):
        raise InputError(f"parse_data_lines: version: expected 1 or 2, got {version!r}")
    if not lines:
        return _empty_lines(0, int(n_sensors))
    arr, starts, ends = line_spans(b"\n".join(lines))
    return parse_data_spans(arr, starts, ends, int(n_sensors), int(version))
