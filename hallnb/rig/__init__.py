"""The rig: the simulated manipulator (:mod:`.sim`, whose names are listed there) and the
board over serial (:mod:`.board`: the protocol in :mod:`~.board.banner`,
:mod:`~.board.lines`, :mod:`~.board.spans` and :mod:`~.board.checksums`; the readers, the
driver, the recorder, the rig check, ``hallsim://``, ``hallemu://``). It produces what a real
rig produces. The board's entry points are re-exported here
(``from hallnb.rig import read_capture``).
"""

from hallnb.rig.board.banner import Banner
from hallnb.rig.board.capture import Capture, read_capture
from hallnb.rig.board.check import check_rig
from hallnb.rig.board.driver import Driver
from hallnb.rig.board.reader import Frame, StreamReader
from hallnb.rig.board.recorder import record_take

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
