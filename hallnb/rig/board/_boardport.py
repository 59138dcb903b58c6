"""The pyserial plumbing that every simulated board's port shares (``hallsim://``, ``hallemu://``).

A board that only talks: writes are accepted and ignored, the modem lines read as a
connected USB-serial adapter's, and asserting DTR again resets the board
(``_reset_board``, which each port defines), as on an Arduino.
"""

from __future__ import annotations

from serial.serialutil import PortNotOpenError, SerialBase, SerialException

__all__ = ["BoardPort"]


class BoardPort(SerialBase):
    """Base of a pyserial port whose other end is a simulated board; subclasses define
    ``from_url`` (read the URL's options), ``close``, ``read``, ``in_waiting``,
    ``reset_input_buffer`` and ``_reset_board``."""

    _last_dtr = True

    def from_url(self, url: str) -> None:  # pragma: no cover - every port defines it
        raise NotImplementedError

    def _reset_board(self) -> None:  # pragma: no cover - every port defines it
        raise NotImplementedError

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
