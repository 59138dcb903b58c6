"""Smooth synthetic strains for the tests of the marker fit and the smoother (and its
benchmark)."""

from __future__ import annotations

import numpy as np
from scipy.ndimage import gaussian_filter1d


def synthetic_strains(
    n_frames: int,
    n_segments: int,
    rng: np.random.Generator,
    *,
    rate_hz: float = 100.0,
    q_max: float = 10.0,
    corr_s: float = 0.5,
) -> np.ndarray:
    """Smooth random strain trajectories for checks and benchmarks, ``(n, N, 3)`` rad/m.

    Gaussian-filtered white noise (time scale ``corr_s``), standardised and squashed by
    ``q_max tanh(z / 1.5)`` so that every strain stays inside ``(-q_max, q_max)``; the
    first ``0.05 n`` frames (at most 1 s) ramp up from the straight rod.

    Parameters
    ----------
    n_frames, n_segments : int
        Frames ``n`` and segments ``N``.
    rng : numpy.random.Generator
        The source of randomness.
    rate_hz : float
        Frame rate (Hz).
    q_max : float
        Bound of every strain (rad/m).
    corr_s : float
        Time scale of the motion (s).

    Returns
    -------
    (n, N, 3) array
        Strains (rad/m).
    """
    z = rng.standard_normal((int(n_frames), int(n_segments), 3))
    z = gaussian_filter1d(z, corr_s * rate_hz, axis=0, mode="reflect")
    z /= z.std(axis=0, keepdims=True) + 1e-300
    q = q_max * np.tanh(z / 1.5)
    n_ramp = int(min(rate_hz, 0.05 * n_frames))
    if n_ramp > 1:
        q[:n_ramp] *= (0.5 - 0.5 * np.cos(np.linspace(0, np.pi, n_ramp)))[:, None, None]
    return q
