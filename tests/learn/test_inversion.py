"""The per-frame inversion of the calibrated reading model, its uncertainty and coverage."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")

import numpy as np
import pytest
from scipy.optimize import least_squares

from hallnb.errors import InputError
from hallnb.kernels.rod import STRAIN_AXES
from hallnb.learn.field_model import (
    STRAIN_LIMIT,
    Calibration,
    measurement_sigma,
    model_field,
)
from hallnb.learn.inversion import coverage, coverage_table, invert, invert_pairs
from hallnb.physics.magnetics import (
    RIG_LAYOUT,
    field_at_sensor,
)
from tests.conftest import MACHINE, ROUND_OFF
from tests.learn.fabrication import (
    EXACT_TOL,
    SETTINGS,
    measured,
    perturbed_layout,
    smooth_take,
)


# ----------------------------------------------------------------------------- invertibility
def test_rig_layout_map_is_one_to_one_on_the_table_I_cube():
    """At RIG_LAYOUT the Jacobian dB/dq keeps one sign and stays far from singular over
    the whole cube [-30, 30]^3, so the inversion is tested on all of it."""
    g = np.linspace(-STRAIN_LIMIT, STRAIN_LIMIT, 13)
    q = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)
    h = 1e-4
    F = field_at_sensor(RIG_LAYOUT, np.concatenate([q] + [q + h * e for e in np.eye(3)]))
    F = F.reshape(4, len(q), 3)
    J = np.moveaxis((F[1:] - F[0]) / h, 0, -1)
    det = np.linalg.det(J)
    assert np.all(det > 0)
    smin = np.linalg.svd(J, compute_uv=False)[:, -1]
    assert smin.min() > 10e-6  # T per rad/m: > 10 microtesla per rad/m everywhere


# ----------------------------------------------------------------------------- inversion
@pytest.mark.parametrize("warm_start", [True, False])
def test_noiseless_inversion_recovers_strains(rng, warm_start):
    # a smooth take plus random points and the cube's corners (no time order there)
    corners = np.array(np.meshgrid(*[[-29.9, 29.9]] * 3, indexing="ij")).reshape(3, -1).T
    q = np.concatenate([smooth_take(1500, rng), rng.uniform(-30, 30, (500, 3)), corners])
    inv = invert(RIG_LAYOUT, field_at_sensor(RIG_LAYOUT, q), warm_start=warm_start)
    assert np.all(inv.converged)
    assert np.abs(inv.q - q).max() < EXACT_TOL
    assert np.abs(inv.residual).max() < 1e-12
    assert not inv.ill_conditioned.any()


def test_inversion_with_offset_and_mounting_error(rng):
    lay, off = perturbed_layout(rng)
    q = rng.uniform(-30, 30, (300, 3))
    cal = Calibration.nominal(lay, off)
    np.testing.assert_allclose(cal.field(q), field_at_sensor(lay, q) + off, rtol=0, atol=MACHINE)
    inv = invert(cal, model_field(lay, off, q))
    assert np.abs(inv.q - q).max() < EXACT_TOL


def test_batch_equals_loop_and_scipy_oracle(rng):
    lay, off = perturbed_layout(rng)
    q = smooth_take(400, rng)[::20]
    B = measured(lay, q, rng, off)
    cal = Calibration.nominal(lay, off)
    batch = invert(cal, B, n_grid=9)
    sigma = measurement_sigma()
    for i in range(len(B)):
        one = invert(cal, B[i : i + 1], n_grid=9)
        np.testing.assert_allclose(one.q[0], batch.q[i], atol=1e-7)
        np.testing.assert_allclose(one.std[0], batch.std[i], rtol=1e-4)
        ref = least_squares(
            lambda x, b=B[i]: (model_field(lay, off, x) - b) / sigma,
            np.zeros(3),
            bounds=(-STRAIN_LIMIT, STRAIN_LIMIT),
            xtol=1e-14,
            ftol=1e-14,
            gtol=1e-14,
        )
        np.testing.assert_allclose(batch.q[i], ref.x, atol=1e-6)


def test_leading_axes_are_kept(rng):
    q = rng.uniform(-20, 20, (4, 5, 3))
    inv = invert(RIG_LAYOUT, field_at_sensor(RIG_LAYOUT, q))
    assert inv.q.shape == (4, 5, 3) and inv.cov.shape == (4, 5, 3, 3)
    assert inv.std.shape == (4, 5, 3) and inv.ill_conditioned.shape == (4, 5)
    assert np.abs(inv.q - q).max() < EXACT_TOL


def test_invert_pairs_equals_single_pairs(rng):
    lays = [perturbed_layout(rng) for _ in range(2)]
    q = rng.uniform(-25, 25, (50, 2, 3))
    B = np.stack([measured(lay, q[:, i], rng, off) for i, (lay, off) in enumerate(lays)], 1)
    cals = [Calibration.nominal(lay, off) for lay, off in lays]
    both = invert_pairs(cals, B)
    assert both.q.shape == (50, 2, 3)
    for i in range(2):
        np.testing.assert_allclose(both.q[:, i], invert(cals[i], B[:, i]).q, atol=ROUND_OFF)


def test_bounds_clip_and_flag():
    q = np.array([[0.0, 35.0, 0.0], [0.0, 10.0, 0.0]])
    inv = invert(RIG_LAYOUT, field_at_sensor(RIG_LAYOUT, q))
    assert inv.q[0, 1] == pytest.approx(STRAIN_LIMIT)
    assert inv.at_bound.tolist() == [True, False]
    assert np.linalg.norm(inv.residual[0]) > 1e-5  # the clipped frame cannot fit
    wide = invert(RIG_LAYOUT, field_at_sensor(RIG_LAYOUT, q), bound=40.0)
    np.testing.assert_allclose(wide.q, q, atol=EXACT_TOL)


# ----------------------------------------------------------------------------- uncertainty
def test_one_sigma_bounds_cover_68_percent(rng):
    lay, off = perturbed_layout(rng)
    q = rng.uniform(-28, 28, (3000, 3))
    inv = invert(Calibration.nominal(lay, off), measured(lay, q, rng, off))
    inside = np.abs(inv.q - q) < inv.std
    for a in range(3):
        assert 0.60 < inside[:, a].mean() < 0.76, (STRAIN_AXES[a], inside[:, a].mean())
    # and 2 sigma about 95 %
    assert 0.92 < (np.abs(inv.q - q) < 2 * inv.std).mean() < 0.98


def test_covariance_is_the_linearised_noise_propagation(rng):
    """J^-1 Sigma J^-T with J from a central-difference oracle."""
    q = rng.uniform(-25, 25, (20, 3))
    inv = invert(RIG_LAYOUT, field_at_sensor(RIG_LAYOUT, q))
    h = 1e-3
    cols = [
        (field_at_sensor(RIG_LAYOUT, q + h * e) - field_at_sensor(RIG_LAYOUT, q - h * e)) / (2 * h)
        for e in np.eye(3)
    ]
    J = np.stack(cols, -1)
    Ji = np.linalg.inv(J)
    cov = Ji @ np.diag(measurement_sigma() ** 2) @ np.swapaxes(Ji, -1, -2)
    np.testing.assert_allclose(inv.cov, cov, rtol=1e-3, atol=ROUND_OFF)


def test_ill_conditioned_where_the_map_is_mirror_symmetric():
    """Tilting in the plane of the rod axis and the offset (tilt_azimuth 0) makes the map
    singular where torsion and bending about y vanish (SPEC section 3)."""
    mirror = RIG_LAYOUT.with_(tilt_azimuth=0.0)
    q = np.array([[0.0, 0.0, 10.0], [0.0, 0.0, -20.0], [0.0, 15.0, 0.0], [5.0, 5.0, 5.0]])
    inv = invert(mirror, field_at_sensor(mirror, q))
    assert inv.ill_conditioned.tolist() == [True, True, False, False]
    assert np.all(inv.worst_std[:2] > 100.0)
    assert not invert(RIG_LAYOUT, field_at_sensor(RIG_LAYOUT, q)).ill_conditioned.any()


# ----------------------------------------------------------------------------- coverage
def test_coverage_of_gaussian_errors_matches_the_normal_cdf():
    from scipy.stats import norm

    rng = np.random.default_rng(1)
    std = rng.uniform(0.01, 2.0, size=(40000, 2, 3))
    err = rng.normal(size=std.shape) * std
    for k in (0.5, 1.0, 2.0):
        np.testing.assert_allclose(coverage(err, std, k), norm.cdf(k) - norm.cdf(-k), atol=0.012)
    # a stated sigma twice too small covers what 2 sigma would
    np.testing.assert_allclose(coverage(err, std / 2, 2.0), 0.683, atol=0.012)
    e = np.array([[0.5, 2.0, np.nan], [0.1, 0.1, 0.1]])
    np.testing.assert_allclose(coverage(e, np.ones((2, 3))), [[1.0, 0.5, 1.0]])
    with pytest.raises(InputError, match="one shape"):
        coverage(e, np.ones((3, 3)))


def test_coverage_table_of_noise_only_errors(rng):
    """The measured fields' inversion against the noise-free fields' (exact): the error the
    covariance describes, so about 68 % fall within 1 sigma; a biased one does not."""
    q = rng.uniform(-25, 25, size=(700, 1, 3))
    B0 = field_at_sensor(RIG_LAYOUT, q)
    Bm = B0 + rng.normal(size=B0.shape) * measurement_sigma(SETTINGS)
    inv, inv0 = (invert_pairs([RIG_LAYOUT], B, warm_start=False) for B in (Bm, B0))
    assert np.abs(inv0.q - q).max() < EXACT_TOL
    err = inv.q - inv0.q
    tab = coverage_table(inv, {"noise only": err, "biased": err + 10 * inv.std})
    within = tab.loc["noise only"]["within_1sigma"].to_numpy()
    assert np.all((within > 0.62) & (within < 0.74)), within
    np.testing.assert_allclose(tab.loc["noise only"]["rms_z"], 1.0, atol=0.12)
    assert np.all(tab.loc["biased"]["within_2sigma"] < 0.01)
