"""The rig: the simulated manipulator (:mod:`.sim`, whose names are listed there) and the
board over serial (:mod:`.board`: the protocol in :mod:`~.board.banner`,
:mod:`~.board.lines`, :mod:`~.board.spans` and :mod:`~.board.checksums`; the readers, the
driver, the recorder, the rig check, ``hallsim://``, ``hallemu://``). It produces what a real
rig produces. The board's entry points are re-exported here
(``from hallnb.rig import read_capture``).
The names are imported on first use, so that one module of the board loads without the
others.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from hallnb.lazy import lazy_attributes

if TYPE_CHECKING:
    from hallnb.rig.board.banner import Banner
    from hallnb.rig.board.capture import Capture, read_capture
    from hallnb.rig.board.check import check_rig
    from hallnb.rig.board.driver import Driver
    from hallnb.rig.board.reader import Frame, StreamReader
    from hallnb.rig.board.recorder import record_take

#: Each public name and the module it lives in.
_HOME = {
    "Banner": ".board.banner",
    "Capture": ".board.capture",
    "Driver": ".board.driver",
    "Frame": ".board.reader",
    "StreamReader": ".board.reader",
    "check_rig": ".board.check",
    "read_capture": ".board.capture",
    "record_take": ".board.recorder",
}

__all__ = [
    "Banner",
    "Capture",
    "Driver",
    "Frame",
    "StreamReader",
    "check_rig",
    "read_capture",
    "record_take",
]


__getattr__ = lazy_attributes(__name__, _HOME)
