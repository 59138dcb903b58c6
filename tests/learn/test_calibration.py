"""Calibration, inversion and uncertainty of the physics-based estimator."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt
import numpy as np
import pytest
from scipy.optimize import least_squares

from hallnb.errors import InputError
from hallnb.kernels.lie import exp_so3
from hallnb.kernels.rod import STRAIN_AXES, Rod
from hallnb.learn._plot import plot_learning_curve
from hallnb.learn.calibration import (
    PARAM_NAMES,
    STRAIN_LIMIT,
    Calibration,
    HybridEstimator,
    InversionEstimator,
    calibrate,
    calibrate_pairs,
    calibration_table,
    invert,
    invert_pairs,
    learning_curve,
    learning_curve_table,
    measurement_sigma,
    model_field,
)
from hallnb.physics.magnetics import (
    EARTH_FIELD_WORLD,
    RIG_LAYOUT,
    earth_field_in_sensor,
    field_at_sensor,
)
from hallnb.physics.mlx90393 import MLX90393Settings
from tests.conftest import MACHINE, ROUND_OFF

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


# ----------------------------------------------------------------------------- calibration
@pytest.mark.parametrize("seed", [1, 2])
def test_calibration_recovers_fabrication_within_its_uncertainty(seed):
    rng = np.random.default_rng(seed)
    lay, off = perturbed_layout(rng)
    q = smooth_take(int(45 * RATE_HZ), rng)  # 45 s; the first 30 s are used
    cal = calibrate(measured(lay, q, rng, off), q)
    assert cal.n_frames == int(30 * RATE_HZ)
    table = calibration_table(cal, lay, off, nominal=RIG_LAYOUT)
    assert list(table.index) == list(PARAM_NAMES[:10])  # no Earth model here
    z = table["error_sigmas"].to_numpy()
    assert np.all(np.abs(z) < N_SIGMA), table.to_string()
    # the fit must have moved: every geometric error is resolved, not a lucky start
    nominal_err = np.abs(table["nominal"] - table["true"]).to_numpy()[:7]
    assert np.all(np.abs(table["error"].to_numpy()[:7]) < 0.1 * nominal_err)
    np.testing.assert_allclose(cal.residual_rms, measurement_sigma(), rtol=0.1)


def test_calibration_window_and_fixed_parameters(rng):
    lay, off = perturbed_layout(rng)
    lay = lay.with_(polarization=RIG_LAYOUT.polarization)
    q = smooth_take(600, rng)
    B = measured(lay, q, rng, off)
    t = np.arange(len(q)) / 100.0
    cal = calibrate(B, q, t=t, duration=3.0, fixed=["polarization"])
    assert cal.n_frames == 300
    assert cal.layout.polarization == RIG_LAYOUT.polarization
    assert cal.stderr["polarization"] == 0.0
    assert abs(cal.layout.h - lay.h) < N_SIGMA * cal.stderr["h"]
    two = calibrate_pairs(np.stack([B, B], 1), np.stack([q, q], 1), t=t, duration=1.0)
    assert len(two) == 2 and two[0].layout == two[1].layout


# ----------------------------------------------------------------------------- estimators
def test_hybrid_removes_unmodelled_fabrication(rng):
    """A magnet rotated about an axis the calibration does not fit leaves a systematic
    inversion error; the residual model learns most of it."""
    lay, off = perturbed_layout(rng)
    lay = lay.with_(magnet_rotvec=(0.0, 0.0, np.deg2rad(4.0)))
    q = smooth_take(4000, rng)
    B = measured(lay, q, rng, off)
    tr, te = slice(0, 3000), slice(3000, None)
    hyb = HybridEstimator(InversionEstimator(max_frames=1000), degree=3).fit(B[tr], q[tr])
    e_inv = np.abs(hyb.inversion.predict(B[te]) - q[te]).mean()
    e_hyb = np.abs(hyb.predict(B[te]) - q[te]).mean()
    assert e_hyb < 0.5 * e_inv, (e_inv, e_hyb)


class _MeanEstimator:
    """Predicts the training mean: a baseline any estimator must beat."""

    def __init__(self, B, q):
        self.mean = q.mean(axis=0)

    def predict(self, B):
        return np.broadcast_to(self.mean, (*B.shape[:-1], 3)).copy()


def test_learning_curve_table_and_plot(rng):
    lay, off = perturbed_layout(rng)
    q = smooth_take(2300, rng)
    B = measured(lay, q, rng, off)
    preds = {}
    df = learning_curve(
        B[:2000],
        q[:2000],
        B[2000:],
        q[2000:],
        {
            "inversion": lambda b, s: InversionEstimator(max_frames=200).fit(b, s),
            "mean": _MeanEstimator,
        },
        fractions=(0.1, 0.3, 1.0),
        predictions=preds,
    )
    assert len(df) == 2 * 3 * 3
    assert set(df["axis"]) == set(STRAIN_AXES)
    assert sorted(set(df["n_train"])) == [200, 600, 2000]
    # the numbers are the errors of the stored predictions
    p = preds[("inversion", 1.0)]
    row = df[(df.estimator == "inversion") & (df.fraction == 1.0) & (df.axis == "bending_y")]
    assert row["mean_abs"].item() == pytest.approx(np.abs(p[:, 1] - q[2000:, 1]).mean())
    assert row["max_abs"].item() == pytest.approx(np.abs(p[:, 1] - q[2000:, 1]).max())
    wide = learning_curve_table(df)
    inv = wide.loc["inversion"]
    assert np.all(inv.to_numpy() < 0.1 * wide.loc["mean"].to_numpy())
    assert np.all(inv.xs(1.0, level="fraction").to_numpy() < 0.1)
    fig = plot_learning_curve(df)
    assert len(fig.axes) == 3
    plt.close(fig)


# ----------------------------------------------------------------------------- bad input
def test_bad_inputs_raise_clear_errors(rng):
    q = rng.uniform(-10, 10, (50, 3))
    B = field_at_sensor(RIG_LAYOUT, q)
    with pytest.raises(InputError, match=r"B \(field, T\): expected shape \(\.\.\., 3\)"):
        invert(RIG_LAYOUT, B[:, :2])
    bad = B.copy()
    bad[3, 1] = np.nan
    with pytest.raises(InputError, match="expected finite values, got 1 NaN"):
        invert(RIG_LAYOUT, bad)
    with pytest.raises(InputError, match="bound"):
        invert(RIG_LAYOUT, B, bound=-1.0)
    with pytest.raises(InputError, match="same shape"):
        calibrate(B, q[:40])
    with pytest.raises(InputError, match="fixed"):
        calibrate(B, q, fixed=["gap"])
    with pytest.raises(InputError, match="duration"):
        calibrate(B, q, duration=0.0)
    with pytest.raises(InputError, match=r"t \(s\): expected shape \(50,\)"):
        calibrate(B, q, t=np.arange(10.0))
    with pytest.raises(InputError, match="frames in the window"):
        calibrate(B, q, duration=0.02)
    with pytest.raises(InputError, match="fractions"):
        learning_curve(B, q, B, q, {"mean": _MeanEstimator}, fractions=(0.0, 1.0))
    with pytest.raises(InputError, match="one per pair"):
        invert_pairs([RIG_LAYOUT], np.stack([B, B], 1))
    with pytest.raises(InputError, match="call fit"):
        InversionEstimator().predict(B)


# ----------------------------------------------------------------------------- Earth's field
def earth_reading(lay, q, R_base_prev, arc):
    """Earth's field in the sensor frame through magnetics.earth_field_in_sensor (oracle):
    sensor orientation = R_base_prev exp(arc q^) R_mount."""
    R = R_base_prev @ exp_so3(arc * q) @ exp_so3(np.asarray(lay.sensor_rotvec))
    return earth_field_in_sensor(R)


def test_earth_field_turning_with_the_sensor_is_calibrated_and_inverted():
    rng = np.random.default_rng(7)
    lay, off = perturbed_layout(rng)
    arc = 0.025  # sensor at mid-segment of a 50 mm segment
    R_base = exp_so3(np.array([0.3, -1.2, 0.5]))  # the clamp's orientation in the world
    q = smooth_take(int(35 * RATE_HZ), rng)
    B_true = field_at_sensor(lay, q) + off + earth_reading(lay, q, R_base[None], arc)
    B = SETTINGS.counts_to_tesla(SETTINGS.measure(B_true, rng))
    tr, te = slice(0, int(30 * RATE_HZ)), slice(int(30 * RATE_HZ), None)
    cal = calibrate(B[tr], q[tr], sensor_arc=arc, max_frames=1500)
    plain = calibrate(B[tr], q[tr], max_frames=600)
    table = calibration_table(cal, lay, off, true_earth=R_base.T @ EARTH_FIELD_WORLD)
    assert np.all(np.abs(table["error_sigmas"].to_numpy()) < N_SIGMA), table.to_string()
    np.testing.assert_allclose(cal.residual_rms, measurement_sigma(), rtol=0.1)
    assert np.all(plain.residual_rms > 3 * measurement_sigma())  # the constant offset cannot
    e_model = np.abs(invert(cal, B[te]).q - q[te]).mean()
    e_plain = np.abs(invert(plain, B[te]).q - q[te]).mean()
    assert e_model < 0.05 and e_plain > 3 * e_model, (e_model, e_plain)


def test_three_segments_turn_the_earth_field_through_the_previous_segments(rng):
    lengths = (0.08, 0.08, 0.08)
    arcs = 0.04
    lays = [perturbed_layout(rng) for _ in lengths]
    q = np.stack([smooth_take(900, rng, amp=12.0) for _ in lengths], axis=1)
    R_prev = Rod(lengths).segment_base_poses(q)[..., :3, :3]
    B = np.stack(
        [
            field_at_sensor(lay, q[:, i]) + off + earth_reading(lay, q[:, i], R_prev[:, i], arcs)
            for i, (lay, off) in enumerate(lays)
        ],
        axis=1,
    )
    # first oracle: the rod's base frames are the composed rotations of eq. (4)
    R = np.broadcast_to(np.eye(3), (len(q), 3, 3))
    for i, L in enumerate(lengths):
        np.testing.assert_allclose(R_prev[:, i], R, atol=ROUND_OFF)
        R = R @ exp_so3(L * q[:, i])
    est = InversionEstimator(
        layout0=RIG_LAYOUT, sensor_arcs=arcs, lengths=lengths, max_frames=300
    ).fit(B, q)
    assert [c.sensor_arc for c in est.calibrations] == [arcs] * 3
    inv = est.invert(B)
    assert inv.q.shape == (900, 3, 3)
    assert np.abs(inv.q - q).max() < 1e-4  # noiseless: exact up to the calibration's fit
    with pytest.raises(InputError, match="lengths"):
        invert_pairs(est.calibrations, B)
    # the Earth turned through the chain behind segment 1 only: pair 1 keeps it in its
    # offset, the others still turn it through the estimated segments before them
    behind = InversionEstimator(
        layout0=RIG_LAYOUT, sensor_arcs=[None, arcs, arcs], lengths=lengths, max_frames=300
    ).fit(B, q)
    assert [c.sensor_arc for c in behind.calibrations] == [None, arcs, arcs]
    assert np.all(behind.calibrations[0].earth == 0)
    assert behind.invert(B).q.shape == (900, 3, 3)


def test_calibration_and_metrics_import_no_matplotlib():
    """Only the _plot modules draw: the maths of learn imports no matplotlib."""
    import subprocess
    import sys

    code = (
        "import sys; import hallnb.learn.calibration, hallnb.learn.metrics; "
        "bad = [m for m in sys.modules if m.split('.')[0] == 'matplotlib' "
        "or m.startswith('hallnb.face')]; print(bad); sys.exit(bool(bad))"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert done.returncode == 0, done.stdout + done.stderr
