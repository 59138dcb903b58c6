"""Kernels: SO(3)/SE(3) (:mod:`.lie`), PCAS kinematics eq. (2), (4) (:mod:`.rod`, the
reference, and its fast twins for the marker fit and the live path, :mod:`.lanes`), the
manipulator's geometry (:mod:`.manipulator`; where its rigid bodies and magnets sit,
:mod:`.placement`), the batched Levenberg-Marquardt core (:mod:`.lm`), the input checks
every stage shares (:mod:`.checks`) and polynomial features (:mod:`.poly`). They import
nothing of hallnb but :mod:`hallnb.errors` and each other. The names users call are
re-exported here (``from hallnb.kernels import Rod, exp_se3``).
"""

from hallnb.kernels.checks import as_batch
from hallnb.kernels.lanes import FrameKinematics, MarkerKinematics
from hallnb.kernels.lie import exp_se3, exp_so3, hat_so3, inverse_se3, log_se3, log_so3
from hallnb.kernels.lm import LMResult, least_squares_batch
from hallnb.kernels.manipulator import (
    DEFAULT_MARKER_LAYOUT,
    MARKER_LAYOUTS,
    Manipulator,
    MarkerLayout,
)
from hallnb.kernels.placement import BodyOffset, MagnetPlacement
from hallnb.kernels.rod import (
    STRAIN_AXES,
    STRAIN_AXIS_LABELS,
    Rod,
    screw_strain,
    strain_from_relative_pose,
)

__all__ = [
    "DEFAULT_MARKER_LAYOUT",
    "MARKER_LAYOUTS",
    "STRAIN_AXES",
    "STRAIN_AXIS_LABELS",
    "BodyOffset",
    "FrameKinematics",
    "LMResult",
    "MagnetPlacement",
    "Manipulator",
    "MarkerKinematics",
    "MarkerLayout",
    "Rod",
    "as_batch",
    "exp_se3",
    "exp_so3",
    "hat_so3",
    "inverse_se3",
    "least_squares_batch",
    "log_se3",
    "log_so3",
    "screw_strain",
    "strain_from_relative_pose",
]
