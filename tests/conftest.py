"""Shared test settings: tolerances named once, seeded generators."""

from __future__ import annotations

import numpy as np
import pytest

#: Tolerances used across the suite, named once (tolerances that belong to one physical
#: check, e.g. 0.05 rad/m of a network's error, stay beside it with their reason).
MACHINE = 1e-15  # a few double-precision roundings of numbers of order one
ROUND_OFF = 1e-12  # two evaluations of the same formula, written differently
TIGHT = 1e-10  # closed forms and round trips in double precision
CLOSE = 1e-9  # a chain of double-precision steps (integration, solves, iterations)
FD_TOL = 1e-6  # finite-difference checks (relative)


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(12345)
