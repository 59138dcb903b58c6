"""The pyserial plumbing that every simulated board's port shares (``hallsim://``, ``hallemu://``).

A board that only talks: writes are accepted and ignored, the modem lines read as a
connected USB-serial adapter's, and asserting DTR again resets the board
(``_reset_board``, which each port defines), as on an Arduino.
"""

from __future__ import annotations

import urllib.parse
from collections.abc import Callable, Mapping
from typing import Any

from serial.serialutil import PortNotOpenError, SerialBase, SerialException


def url_options(
    url: str,
    scheme: str,
    defaults: Mapping[str, Any],
    convert: Mapping[str, Callable[[str], Any]],
) -> dict[str, Any]:
    """The options of a board URL ``scheme://?key=value&...``, over their defaults.

    Parameters
    ----------
    url : str
        The URL pyserial was given.
    scheme : str
        The scheme it must have (``hallsim``, ``hallemu``).
    defaults : mapping
        Every option the URL may set, with its default, in the order error messages list
        them.
    convert : mapping
        How to read an option's text (``int``, ``float``, a path...); others stay text.
        The last value of an option given twice wins.

    Returns
    -------
    dict
        ``defaults`` updated by the URL's query.

    Raises
    ------
    serial.SerialException
        For another scheme, an unknown option or a value ``convert`` refuses, naming the
        URL and the option.
    """
    parts = urllib.parse.urlsplit(url)
    if parts.scheme != scheme:
        raise SerialException(f"expected a URL starting {scheme}://, got {url!r}")
    opts = dict(defaults)
    for key, values in urllib.parse.parse_qs(parts.query, keep_blank_values=True).items():
        if key not in opts:
            raise SerialException(
                f"{scheme} URL {url!r}: unknown option {key!r}; expected {', '.join(opts)}"
            )
        val = values[-1]
        try:
            opts[key] = convert.get(key, str)(val)
        except ValueError as exc:
            raise SerialException(f"{scheme} URL {url!r}: bad value {val!r} for {key}") from exc
    return opts


class BoardPort(SerialBase):
    """Base of a pyserial port whose other end is a simulated board; subclasses define
    ``from_url`` (read the URL's options), ``read``, ``_pump`` (move what the board has
    sent into the input buffer ``_rx``) and ``_reset_board``."""

    _last_dtr = True
    is_open: bool  # set by pyserial's SerialBase

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        self._rx = bytearray()
        super().__init__(*args, **kwargs)

    def from_url(self, url: str) -> None:  # pragma: no cover - every port defines it
        raise NotImplementedError

    def _reset_board(self) -> None:  # pragma: no cover - every port defines it
        raise NotImplementedError

    def _pump(self) -> None:  # pragma: no cover - every port defines it
        raise NotImplementedError

    def _reconfigure_port(self, force_update: bool = False) -> None:
        """Baud rate and framing do not matter to a simulated board."""

    def close(self) -> None:
        self.is_open = False
        self._rx.clear()
        super().close()

    def _take(self, size: int) -> bytes:
        """Up to ``size`` bytes off the front of the input buffer."""
        out = bytes(self._rx[:size])
        del self._rx[:size]
        return out

    @property
    def in_waiting(self) -> int:
        if not self.is_open:
            raise PortNotOpenError()
        self._pump()
        return len(self._rx)

    def reset_input_buffer(self) -> None:
        if not self.is_open:
            raise PortNotOpenError()
        self._pump()
        self._rx.clear()

    def open(self) -> None:
        """Read the URL's options and start the board, as plugging it in does."""
        if self.is_open:
            raise SerialException("Port is already open.")
        if self._port is None:
            raise SerialException("Port must be configured before it can be used.")
        self.from_url(self._port)
        self.is_open = True
        self._last_dtr = bool(self._dtr_state)
        self._reset_board()

    def write(self, data: bytes) -> int:
        """The board reads nothing; bytes are accepted and ignored."""
        if not self.is_open:
            raise PortNotOpenError()
        return len(memoryview(data).cast("B")) if not isinstance(data, str) else len(data)

    def reset_output_buffer(self) -> None:
        if not self.is_open:
            raise PortNotOpenError()

    @property
    def out_waiting(self) -> int:
        return 0

    def _update_dtr_state(self) -> None:
        """Asserting DTR again resets the board, as on an Arduino."""
        if self.is_open and self._dtr_state and not self._last_dtr:
            self._reset_board()
        self._last_dtr = bool(self._dtr_state)

    def _update_rts_state(self) -> None:
        pass

    def _update_break_state(self) -> None:
        pass

    @property
    def cts(self) -> bool:
        return True

    @property
    def dsr(self) -> bool:
        return True

    @property
    def ri(self) -> bool:
        return False

    @property
    def cd(self) -> bool:
        return True
