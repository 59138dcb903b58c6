"""hallnb: Hall-effect proprioception of soft robotic manipulators.

A reproduction of Adamu et al., "3-Axis Angular Strain Estimation With Hall Effect
Sensors for Proprioception of Soft Robotic Manipulators", IEEE RA-L 10(9), 2025.

Stages, in the order data flows (ARCHITECTURE in the README):

- kernels: :mod:`hallnb.lie` (SO(3)/SE(3)), :mod:`hallnb.rod` (PCAS, eq. 2, 4, 6, and
  the marker Jacobian), :mod:`hallnb.manipulator` (segments, sensors, marker layout);
- physics: :mod:`hallnb.magnetics` (field at the sensor), :mod:`hallnb.mlx90393`,
  :mod:`hallnb.design` (Omega, eq. 5; Table II);
- rig: :mod:`hallnb.sim` (the simulated manipulator), :mod:`hallnb.device` (protocol v1,
  reader, driver, recorder, ``hallsim://``);
- data: :mod:`hallnb.mocap` (Motive CSV), :mod:`hallnb.groundtruth` (eq. 6, eq. 7,
  clock alignment, training tables);
- learn: :mod:`hallnb.strainnet` (the strain network), :mod:`hallnb.calibrate`
  (calibrated physics inversion);
- shape: :mod:`hallnb.reconstruct`, :mod:`hallnb.live`;
- the paper's numbers, typed in once: :mod:`hallnb.paper` (a leaf);
- face: :mod:`hallnb.cli`, :mod:`hallnb.pipeline`, :mod:`hallnb.reproduce`,
  :mod:`hallnb.report`, :mod:`hallnb.outputs`, :mod:`hallnb.interactive`.
"""

from hallnb._version import __version__
from hallnb.errors import HallnbError, HallnbWarning, InputError, MocapFormatError, ProtocolError

__all__ = [
    "HallnbError",
    "HallnbWarning",
    "InputError",
    "MocapFormatError",
    "ProtocolError",
    "__version__",
]
