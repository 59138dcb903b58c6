"""The rig side: serial protocol v1 and v2, the stream reader, the driver and the recorder.

- :mod:`hallnb.device.protocol` -- one line: banner, data line, checksum;
- :mod:`hallnb.device.reader` -- a byte stream: :class:`~hallnb.device.reader.StreamReader`,
  :func:`~hallnb.device.reader.read_capture`;
- :mod:`hallnb.device.driver` -- a serial port (any pyserial URL): reset, banner, stalls,
  disconnects;
- :mod:`hallnb.device.recorder` -- the raw bytes to ``<take>/serial.log`` as they come;
- :mod:`hallnb.device.fields` -- the field per sensor: figures (after and during a take);
- :mod:`hallnb.device.protocol_hallsim` -- the simulated board behind ``hallsim://``;
- :mod:`hallnb.device.protocol_hallemu` -- the emulated board behind ``hallemu://`` (the
  real firmware on simavr against MLX90393 models).
"""

from __future__ import annotations

__all__ = ["register_url_handlers"]


def register_url_handlers() -> None:
    """Make pyserial find the URL handlers of this package (``hallsim://``, ``hallemu://``).

    Appends ``'hallnb.device'`` to ``serial.protocol_handler_packages``; idempotent.
    """
    import serial

    if "hallnb.device" not in serial.protocol_handler_packages:
        serial.protocol_handler_packages.append("hallnb.device")
