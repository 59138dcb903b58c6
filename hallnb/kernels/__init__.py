"""Kernels: SO(3)/SE(3) (:mod:`.lie`), PCAS kinematics eq. (2), (4) (:mod:`.rod`, the
reference, and its fast twins for the marker fit and the live path, :mod:`.lanes`), the
manipulator's geometry (:mod:`.manipulator`) and the batched Levenberg-Marquardt core
(:mod:`.lm`). They import nothing of hallnb but :mod:`hallnb.errors` and each other.
The modules' names are re-exported here (``from hallnb.kernels import Rod, exp_se3``).
"""

from hallnb.kernels.lanes import *  # noqa: F403
from hallnb.kernels.lanes import __all__ as _lanes
from hallnb.kernels.lie import *  # noqa: F403
from hallnb.kernels.lie import __all__ as _lie
from hallnb.kernels.lm import *  # noqa: F403
from hallnb.kernels.lm import __all__ as _lm
from hallnb.kernels.manipulator import *  # noqa: F403
from hallnb.kernels.manipulator import __all__ as _manipulator
from hallnb.kernels.rod import *  # noqa: F403
from hallnb.kernels.rod import __all__ as _rod

__all__ = [*_lie, *_rod, *_lanes, *_manipulator, *_lm]
