"""Data: the rig's formats in, training tables out (Sections III-B and III-C of the paper).

- :mod:`hallnb.data.mocap`: Motive CSV exports (SPEC section 5);
- :mod:`hallnb.data.baseframe`: the robot base frame from the Base and Tip bodies or the
  markers, and eq. (6) for one segment;
- :mod:`hallnb.data.markerfit`: the marker fit, eq. (7), its conditioning and the
  marker-layout check;
- :mod:`hallnb.data.smoother`: the whole take's strains at once (eq. 7 with a motion
  prior) and the labels' uncertainty;
- :mod:`hallnb.data.clock`: the board-to-mocap clock map and its file;
- :mod:`hallnb.data.takes`: a take folder to its training table (docs/groundtruth.md).

It reads what a rig writes and never imports the simulator: real and simulated takes take
the same road. The names below are those of the modules, re-exported.
"""

from hallnb.data.baseframe import *  # noqa: F403
from hallnb.data.baseframe import __all__ as _baseframe
from hallnb.data.clock import *  # noqa: F403
from hallnb.data.clock import __all__ as _clock
from hallnb.data.markerfit import *  # noqa: F403
from hallnb.data.markerfit import __all__ as _markerfit
from hallnb.data.takes import *  # noqa: F403
from hallnb.data.takes import __all__ as _takes

__all__ = [*_baseframe, *_clock, *_markerfit, *_takes]
