"""MLX90393 model: the datasheet table, conversions, limits, timing."""

from __future__ import annotations

import numpy as np
import pytest

from hallnb import InputError
from hallnb.physics.mlx90393 import MLX90393Settings


def test_sensitivity_table_and_res_scaling():
    s = MLX90393Settings(gain=7, res=0, osr=2, filt=2)
    assert np.allclose(s.sensitivity, [0.150e-6, 0.150e-6, 0.242e-6])
    s = MLX90393Settings(gain=0, res=(1, 2, 3))
    assert np.allclose(s.sensitivity, [0.751e-6 * 2, 0.751e-6 * 4, 1.210e-6 * 8])


def test_counts_round_trip_and_clipping(rng):
    s = MLX90393Settings(gain=0, res=1)
    B = rng.uniform(-40e-3, 40e-3, size=(1000, 3))
    counts = s.tesla_to_counts(B)
    assert np.all(np.abs(s.counts_to_tesla(counts) - B) <= s.sensitivity / 2 + 1e-15)
    assert np.array_equal(s.tesla_to_counts(s.counts_to_tesla(counts)), counts)
    big = s.tesla_to_counts(np.array([1.0, -1.0, 0.07]))
    assert np.all(np.abs(s.counts_to_tesla(big)) <= 50e-3 + s.sensitivity)
    assert np.all(s.clipped(big))
    # RES 0 at gain 0: int16 clips before 50 mT (0.751 uT * 32767 = 24.6 mT)
    s0 = MLX90393Settings(gain=0, res=0)
    assert s0.tesla_to_counts(np.array([30e-3, 0, 0]))[0] == 32767


def test_res3_offset_limits():
    lo, hi = MLX90393Settings(res=3).count_limits
    assert lo[0] == -0x4000 and hi[0] == 0xFFFF - 0x4000


def test_conversion_time_formula():
    s = MLX90393Settings(osr=0, filt=2)
    assert np.isclose(s.conversion_time_per_axis, (67 + 64 * 1 * (2 + 4)) * 1e-6)
    # the banner default fits a 90 Hz rate with three axes
    assert s.conversion_time < 1 / 90


def test_illegal_settings_are_refused():
    with pytest.raises(InputError, match="DIG_FILT=1 with OSR=0"):
        MLX90393Settings(osr=0, filt=1)
    with pytest.raises(InputError, match="gain"):
        MLX90393Settings(gain=8)
