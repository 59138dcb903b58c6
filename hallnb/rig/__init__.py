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

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from hallnb.rig.board.banner import Banner
    from hallnb.rig.board.capture import Capture, read_capture
    from hallnb.rig.board.check import check_rig
    from hallnb.rig.board.driver import Driver
    from hallnb.rig.board.reader import Frame, StreamReader
    from hallnb.rig.board.recorder import record_take

#: Each public name and the module it lives in.
_HOME = {
    "Banner": "hallnb.rig.board.banner",
    "Capture": "hallnb.rig.board.capture",
    "Driver": "hallnb.rig.board.driver",
    "Frame": "hallnb.rig.board.reader",
    "StreamReader": "hallnb.rig.board.reader",
    "check_rig": "hallnb.rig.board.check",
    "read_capture": "hallnb.rig.board.capture",
    "record_take": "hallnb.rig.board.recorder",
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


def __getattr__(name: str) -> Any:
    if name not in _HOME:
        raise AttributeError(f"module 'hallnb.rig' has no attribute {name!r}")
    return getattr(importlib.import_module(_HOME[name]), name)
