"""The banner, the board's self-description after every reset (docs/protocol.md):
``# hallnb-fw 2 sensors=3 addr=0x0C,0x0D,0x0E gain=0 res=1 osr=0 filt=2 hallconf=0xC rate=90``,
its strict grammar, its formatter and its parser (:class:`Banner`).
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field

import numpy as np

from hallnb.errors import InputError, ProtocolError
from hallnb.physics.mlx90393 import MLX90393Settings
from hallnb.rig.board.checksums import PROTOCOL_VERSION, check_version

BANNER_PREFIX = "# hallnb-fw "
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
        version = check_version(self.version, "banner version", InputError)
        object.__setattr__(self, "version", version)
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
    version = check_version(int(parts[0]), "banner")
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
        r = [int(v) for v in kv["res"].split(":")]  # one digit or x:y:z (the grammar)
        return MLX90393Settings(
            gain=int(kv["gain"]),
            res=r[0] if len(r) == 1 else (r[0], r[1], r[2]),
            osr=int(kv["osr"]),
            filt=int(kv["filt"]),
            hallconf=int(kv.get("hallconf", "0xC"), 16),
        )
    except ValueError as exc:  # InputError from the settings
        raise ProtocolError(f"banner: bad value in {text!r}: {exc}") from exc
