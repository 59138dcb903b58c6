"""Serial protocols v1 and v2: banner, data lines and diagnostics (docs/protocol.md).

ASCII lines ending in CRLF:

- banner, after each reset, with the protocol version:
  ``# hallnb-fw 2 sensors=3 addr=0x0C,0x0D,0x0E gain=0 res=1 osr=0 filt=2 hallconf=0xC rate=90``
- data: ``$<seq>,<t_us>,<st1>,<x1>,<y1>,<z1>,...,<stN>,<xN>,<yN>,<zN>*<check>`` where
  ``check`` covers every byte between ``$`` and ``*``: in v2 (written by the firmware and
  the simulator) the CRC-16/CCITT-FALSE as four uppercase hex digits, in v1 (read for old
  takes) their XOR as two uppercase hex digits;
- diagnostics: lines starting with ``! ``.

This module formats and parses single lines; the stream reader (with counters, resync and
unwrapping) builds on it.
"""

from __future__ import annotations

import binascii
import math
import re
from dataclasses import dataclass, field
from functools import cache, reduce
from operator import xor
from typing import NoReturn

import numpy as np

from hallnb.errors import InputError, ProtocolError
from hallnb.physics.mlx90393 import MLX90393Settings

__all__ = [
    "BANNER_PREFIX",
    "CHECK_DIGITS",
    "PROTOCOL_VERSION",
    "PROTOCOL_VERSIONS",
    "Banner",
    "DataLine",
    "checksum",
    "crc16",
    "data_line_re",
    "format_data_line",
    "line_version",
    "parse_data_line",
    "xor8",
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
    """XOR of all bytes of ``payload`` (protocol v1's checksum)."""
    return reduce(xor, payload, 0)


def crc16(payload: bytes) -> int:
    """CRC-16/CCITT-FALSE of ``payload`` (protocol v2's check).

    Polynomial 0x1021, initial value 0xFFFF, no reflection of input or output, no final
    XOR; the check value of ``b"123456789"`` is 0x29B1.
    """
    return binascii.crc_hqx(payload, 0xFFFF)


def _check_version(version: object, what: str) -> int:
    if version not in PROTOCOL_VERSIONS or isinstance(version, bool):
        raise ProtocolError(f"{what}: unknown protocol version {version!r}; expected 1 or 2")
    return int(version)


def checksum(payload: bytes, version: int = PROTOCOL_VERSION) -> int:
    """The check of ``payload`` (the text between ``$`` and ``*``) in protocol ``version``:
    :func:`crc16` for 2, :func:`xor8` for 1."""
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
        return len(self.addresses)

    def format(self) -> str:
        """The banner line without its CRLF."""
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
        a positional decimal rate > 0). Raises :class:`ProtocolError` saying which field
        breaks it.
        """
        if isinstance(line, bytes):
            line = line.decode("ascii", errors="replace")
        text = line.rstrip("\r\n")
        if not text.startswith(BANNER_PREFIX):
            raise ProtocolError(f"banner: expected a line starting {BANNER_PREFIX!r}, got {text!r}")
        parts = text[len(BANNER_PREFIX) :].split(" ")
        if "" in parts:
            raise ProtocolError(f"banner: expected fields separated by single spaces, got {text!r}")
        if _VERSION.fullmatch(parts[0]) is None:
            raise ProtocolError(f"banner: version must be an integer, got {parts[0]!r}")
        version = int(parts[0])
        if version not in PROTOCOL_VERSIONS:
            raise ProtocolError(
                f"banner: protocol version {version} is not supported (want 1 or 2)"
            )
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
        try:
            res_parts = [int(r) for r in kv["res"].split(":")]
            settings = MLX90393Settings(
                gain=int(kv["gain"]),
                res=res_parts[0] if len(res_parts) == 1 else tuple(res_parts),
                osr=int(kv["osr"]),
                filt=int(kv["filt"]),
                hallconf=int(kv.get("hallconf", "0xC"), 16),
            )
        except ValueError as exc:  # InputError from the settings
            raise ProtocolError(f"banner: bad value in {text!r}: {exc}") from exc
        return cls(addresses=addresses, settings=settings, rate=rate, version=version)


@dataclass(frozen=True)
class DataLine:
    """One parsed data line: ``counts`` has shape ``(n_sensors, 3)``."""

    seq: int
    t_us: int
    status: tuple[int, ...]
    counts: np.ndarray


# The data line grammar (docs/protocol.md), one definition for parse_data_line and the
# stream reader: decimal uint32 without leading zeros, counts of at most 5 digits (16-bit
# counts after the RES offset) without leading zeros or "-0", status as two uppercase hex
# digits, the check as two (v1) or four (v2) uppercase hex digits, ASCII only, nothing else.
_UINT = rb"(?:0|[1-9][0-9]{0,9})"
_COUNT = rb"(?:0|-?[1-9][0-9]{0,4})"
_HEX2 = rb"[0-9A-F]{2}"
_CHECK = {1: _HEX2, 2: rb"[0-9A-F]{4}", None: rb"[0-9A-F]{2}(?:[0-9A-F]{2})?"}
_SENSOR = rb"," + _HEX2 + (rb"," + _COUNT) * 3
#: Most digits a count may have in a data line.
MAX_COUNT_DIGITS = 5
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

    Group 1 is the payload (between ``$`` and ``*``), group 2 the check. With
    ``n_sensors`` the line must carry exactly that many sensors, else one or more. With
    ``version`` (1 or 2) the check must have that version's form (2 or 4 hex digits); with
    None either form (the version is then the line's, by the check's length: see
    :func:`line_version`). A line is a valid data line when it matches, its check agrees,
    and ``seq`` and ``t_us`` are below 2**32; :func:`parse_data_line` and the stream reader
    test exactly that.
    """
    if version is not None:
        _check_version(version, "data_line_re")
    body = _SENSOR * n_sensors if n_sensors else rb"(?:" + _SENSOR + rb")+"
    return re.compile(rb"\$(" + _UINT + rb"," + _UINT + body + rb")\*(" + _CHECK[version] + rb")")


def line_version(check: bytes) -> int:
    """The protocol version a matched check field belongs to: 4 hex digits v2, 2 v1."""
    return 2 if len(check) == 4 else 1


def format_data_line(
    seq: int, t_us: int, status: object, counts: object, version: int = PROTOCOL_VERSION
) -> bytes:
    """A complete data line, CRLF included.

    Parameters
    ----------
    seq, t_us : int
        Sequence counter and the board's ``micros()``; both taken modulo 2**32.
    status : sequence of int
        Status byte of each sensor (taken modulo 256).
    counts : (n_sensors, 3) ints
        Signed counts after the RES offset, at most 5 digits each.
    version : int
        Protocol version: 2 (CRC-16, ``*HHHH``, the default) or 1 (XOR-8, ``*HH``).

    Raises
    ------
    ProtocolError
        Status and counts disagree in the number of sensors, a count has more digits
        than the grammar allows, or ``version`` is not 1 or 2.
    """
    version = _check_version(version, "data line")
    counts = np.asarray(counts, dtype=np.int64).reshape(-1, 3)
    status = list(status)
    if len(status) != len(counts):
        raise ProtocolError(f"data line: {len(status)} status bytes for {len(counts)} sensors")
    if counts.size and int(np.abs(counts).max()) >= 10**MAX_COUNT_DIGITS:
        raise ProtocolError(
            f"data line: counts must have at most 5 digits, got {int(np.abs(counts).max())}"
        )
    fields = [str(int(seq) % UINT32), str(int(t_us) % UINT32)]
    for st, (x, y, z) in zip(status, counts):
        fields += [f"{int(st) & 0xFF:02X}", str(int(x)), str(int(y)), str(int(z))]
    payload = ",".join(fields).encode("ascii")
    check = f"{checksum(payload, version):0{CHECK_DIGITS[version]}X}".encode("ascii")
    return b"$" + payload + b"*" + check + b"\r\n"


def parse_data_line(
    line: bytes | str, n_sensors: int | None = None, version: int | None = None
) -> DataLine:
    """Parse one data line (with or without its line end).

    Accepts exactly the lines the stream reader accepts (:func:`data_line_re`, the check,
    uint32 ``seq`` and ``t_us``) under a banner of protocol ``version``.

    Parameters
    ----------
    line : bytes or str
        The line.
    n_sensors : int, optional
        The number of sensors the line must carry.
    version : int, optional
        1 (``*HH``, XOR-8) or 2 (``*HHHH``, CRC-16); None: the line's own form, by the
        check's length (the reader's rule for lines before any banner).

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
    m = data_line_re(None, version).fullmatch(text)
    if m is None:
        _explain(text, version)
    payload, cc = m.groups()
    v = line_version(cc)
    want, got = int(cc, 16), checksum(payload, v)
    if got != want:
        what, k = ("CRC-16 checksum", 4) if v == 2 else ("checksum", 2)
        raise ProtocolError(
            f"data line: {what} mismatch (line says {want:0{k}X}, bytes give {got:0{k}X})"
        )
    parts = payload.split(b",")
    n = (len(parts) - 2) // 4
    if n_sensors is not None and n != n_sensors:
        raise ProtocolError(f"data line: expected {n_sensors} sensors, got {n}")
    seq, t_us = int(parts[0]), int(parts[1])
    if not (seq < UINT32 and t_us < UINT32):
        raise ProtocolError(f"data line: seq and t_us must be uint32, got {seq}, {t_us}")
    status = tuple(int(v, 16) for v in parts[2::4])
    del parts[2::4]
    counts = np.array([int(v) for v in parts[2:]], dtype=np.int64).reshape(n, 3)
    return DataLine(seq=seq, t_us=t_us, status=status, counts=counts)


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
