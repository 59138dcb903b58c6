"""hallnb: Hall-effect proprioception of soft robotic manipulators.

A reproduction of Adamu et al., "3-Axis Angular Strain Estimation With Hall Effect
Sensors for Proprioception of Soft Robotic Manipulators", IEEE RA-L 10(9), 2025.

Each stage of the pipeline is one subpackage, in the order data flows
(ARCHITECTURE in the README):

- :mod:`hallnb.kernels`: SO(3)/SE(3), PCAS kinematics (eq. 2, 4), the manipulator's geometry;
- :mod:`hallnb.physics`: the magnet's field at the sensor, the MLX90393, Omega (eq. 5), Table II;
- :mod:`hallnb.rig`: the simulated manipulator and the board over serial (protocol, reader,
  driver, recorder, ``hallsim://``, ``hallemu://``);
- :mod:`hallnb.data`: Motive CSV, the base frame and eq. (6), the marker fit eq. (7), clock
  alignment, training tables;
- :mod:`hallnb.learn`: the strain network, the calibrated physics inversion, error metrics;
- :mod:`hallnb.shape`: shape reconstruction and the live estimator;
- :mod:`hallnb.evaluation`: scores against the simulator's truth, one module per notebook;
- :mod:`hallnb.face`: the command line, the wiring of stages, ``hallnb reproduce``, the report;
- :mod:`hallnb.paper`: the paper's numbers, typed in once.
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
