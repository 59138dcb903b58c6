"""The exception family of hallnb.

Every error that a user's input can cause is one of these, so a caller can catch
``HallnbError`` and a message always says what was expected and what came.
"""

from __future__ import annotations

__all__ = [
    "HallnbError",
    "HallnbWarning",
    "InputError",
    "MocapFormatError",
    "ProtocolError",
]


class HallnbError(Exception):
    """Base class of every error raised on purpose by hallnb."""


class InputError(HallnbError, ValueError):
    """An argument has the wrong shape, type, range or value."""


class ProtocolError(HallnbError, ValueError):
    """A serial line or banner does not follow protocol v1 or v2 (docs/protocol.md)."""


class MocapFormatError(HallnbError, ValueError):
    """A Motive CSV export is malformed; the message names the file and line."""


class HallnbWarning(UserWarning):
    """Data that hallnb processed but that looks wrong (the message says why)."""
