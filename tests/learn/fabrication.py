"""Fabricated sensor/magnet pairs and their takes, for the tests of the physics-based estimator."""

from __future__ import annotations

import numpy as np

from hallnb.physics.magnetics import RIG_LAYOUT, field_at_sensor
from hallnb.physics.mlx90393 import MLX90393Settings

#: Strain recovery without noise or fabrication error (rad/m), issue 9.
EXACT_TOL = 1e-6
#: A fitted parameter must lie within this many standard errors of the truth.
N_SIGMA = 4.0
RATE_HZ = 90.0
SETTINGS = MLX90393Settings()


def smooth_take(n: int, rng: np.random.Generator, amp: float = 28.0) -> np.ndarray:
    """Strains (n, 3) rad/m at 90 Hz: a sum of slow sines per axis, filling +-amp."""
    t = np.arange(n) / RATE_HZ
    q = np.empty((n, 3))
    for a in range(3):
        f = rng.uniform(0.03, 0.4, 4)
        ph = rng.uniform(0, 2 * np.pi, 4)
        s = np.sin(2 * np.pi * f[:, None] * t + ph[:, None]).sum(axis=0)
        q[:, a] = amp * s / np.abs(s).max()
    return q


def measured(layout, q, rng, offset=None):
    """What the MLX90393 reports (T): field + offset, noise, quantisation."""
    offset = np.zeros(3) if offset is None else offset
    return SETTINGS.counts_to_tesla(SETTINGS.measure(field_at_sensor(layout, q) + offset, rng))


def perturbed_layout(rng: np.random.Generator):
    """A fabricated pair: h +-0.2 mm, d +-0.3 mm, theta +-3 deg, J +-5 %, mount +-2 deg."""
    lay = RIG_LAYOUT.with_(
        h=RIG_LAYOUT.h + rng.uniform(-0.2e-3, 0.2e-3),
        d=RIG_LAYOUT.d + rng.uniform(-0.3e-3, 0.3e-3),
        theta=RIG_LAYOUT.theta + np.deg2rad(rng.uniform(-3, 3)),
        polarization=RIG_LAYOUT.polarization * (1 + rng.uniform(-0.05, 0.05)),
        sensor_rotvec=tuple(np.deg2rad(rng.uniform(-2, 2, 3))),
    )
    offset = rng.normal(size=3) * 50e-6 / np.sqrt(3)
    return lay, offset
