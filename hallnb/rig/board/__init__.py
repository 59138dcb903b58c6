"""The rig side: serial protocol v1 and v2, the stream reader, the driver and the recorder.

- the protocol: :mod:`~hallnb.rig.board.banner` (the banner), :mod:`~hallnb.rig.board.lines`
  (the data line grammar, the one formatter, the per-line parser),
  :mod:`~hallnb.rig.board.spans` (the vectorised parser over many lines),
  :mod:`~hallnb.rig.board.checksums` (XOR-8, CRC-16, the versions);
- :mod:`hallnb.rig.board.reader` -- a byte stream, incrementally:
  :class:`~hallnb.rig.board.reader.StreamReader`;
- :mod:`hallnb.rig.board.capture` -- a whole ``serial.log``:
  :func:`~hallnb.rig.board.capture.read_capture`;
- :mod:`hallnb.rig.board.driver` -- a serial port (any pyserial URL): reset, banner, stalls,
  disconnects;
- :mod:`hallnb.rig.board.recorder` -- the raw bytes to ``<take>/serial.log`` as they come;
- :mod:`hallnb.rig.plot` -- the field per sensor: figures (after and during a take);
- :mod:`hallnb.rig.board.protocol_hallsim` -- the simulated board behind ``hallsim://``;
- :mod:`hallnb.rig.board.protocol_hallemu` -- the emulated board behind ``hallemu://`` (the
  real firmware on simavr against MLX90393 models).
"""

from __future__ import annotations

__all__ = ["register_url_handlers"]


def register_url_handlers() -> None:
    """Make pyserial find the URL handlers of this package (``hallsim://``, ``hallemu://``).

    Appends ``'hallnb.rig.board'`` to ``serial.protocol_handler_packages``; idempotent.
    """
    import serial

    if "hallnb.rig.board" not in serial.protocol_handler_packages:
        serial.protocol_handler_packages.append("hallnb.rig.board")
