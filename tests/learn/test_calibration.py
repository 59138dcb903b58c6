"""Calibration, inversion and uncertainty of the physics-based estimator."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")

import numpy as np
import pandas as pd
import pytest
from scipy.optimize import least_squares

from hallnb.errors import InputError
from hallnb.kernels.lie import exp_so3
from hallnb.kernels.rod import STRAIN_AXES, STRAIN_AXIS_LABELS, Rod
from hallnb.learn.calibration import (
    calibrate,
    calibrate_pairs,
    calibrate_rig,
    calibration_table,
    calibration_tables,
    nominal_layouts,
    sensor_arcs,
)
from hallnb.learn.estimators import (
    ALL_TAKES,
    curve_errors,
    curve_results,
    learning_curve,
    learning_curve_summary,
    winners,
)
from hallnb.learn.field_model import (
    PARAM_NAMES,
    STRAIN_LIMIT,
    Calibration,
    measurement_sigma,
    model_field,
)
from hallnb.learn.inversion import coverage, coverage_table, invert, invert_pairs
from hallnb.learn.plot import plot_learning_curve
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
    cal = calibrate(measured(lay, q, rng, off), q, layout0=RIG_LAYOUT)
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
    cal = calibrate(B, q, layout0=RIG_LAYOUT, t=t, duration=3.0, fixed=["polarization"])
    assert cal.n_frames == 300
    assert cal.layout.polarization == RIG_LAYOUT.polarization
    assert cal.stderr["polarization"] == 0.0
    assert abs(cal.layout.h - lay.h) < N_SIGMA * cal.stderr["h"]
    two = calibrate_pairs(
        np.stack([B, B], 1), np.stack([q, q], 1), layouts0=RIG_LAYOUT, t=t, duration=1.0
    )
    assert len(two) == 2 and two[0].layout == two[1].layout


# ----------------------------------------------------------------------------- a rig
def designed_rig(segments: int = 1):
    """A rig whose manipulator.json gives a design far from RIG_LAYOUT (h 2.4 mm, gap 5 mm,
    tilt 50 deg), round-tripped through the file format."""
    from hallnb.kernels.manipulator import MagnetPlacement, Manipulator

    place = MagnetPlacement(d_m=5e-3, h_m=2.4e-3, theta_deg=50.0, azimuth_deg=90.0)
    L = 0.05 if segments == 1 else 0.08
    man = Manipulator(
        lengths=(L,) * segments,
        sensor_s=tuple(L * (i + 0.5) for i in range(segments)),
        magnet_layout=(place,),
    )
    return Manipulator.from_dict(man.to_dict())


def test_nominal_layouts_come_from_the_manipulator():
    man = designed_rig(3)
    lays = nominal_layouts(man)
    assert len(lays) == 3 and all(lay == lays[0] for lay in lays)
    np.testing.assert_allclose(
        [lays[0].h, lays[0].d, np.rad2deg(lays[0].theta)], [2.4e-3, 5e-3, 50]
    )
    assert lays[0].tilt_from == "axis" and lays[0].tilt_azimuth == pytest.approx(np.pi / 2)
    from dataclasses import replace

    assert nominal_layouts(replace(man, magnet_layout=None)) is None
    with pytest.raises(InputError, match="magnet_layout"):
        calibrate_rig(replace(man, magnet_layout=None), np.zeros((50, 3, 3)), np.zeros((50, 3, 3)))
    np.testing.assert_allclose(sensor_arcs(man), [0.04, 0.04, 0.04], rtol=1e-12)


def test_calibrate_rig_starts_from_the_rigs_design(rng):
    """A device built to the rig's own design (10 deg of tilt and more from RIG_LAYOUT,
    beyond the fit's bounds around it) is found from its manipulator.json only."""
    man = designed_rig()
    nominal = nominal_layouts(man)[0]
    true = nominal.with_(h=nominal.h + 0.1e-3, theta=nominal.theta + np.deg2rad(2.0))
    q = smooth_take(1200, rng)
    B = measured(true, q, rng)[:, None]
    cals = calibrate_rig(man, B, q[:, None], duration=None, max_frames=600, fixed=["earth"])
    tab = calibration_tables(cals, nominal=[nominal], true_layouts=[true]).loc[1]
    assert np.all(np.abs(tab.loc[["h", "d", "theta", "polarization"], "error_sigmas"]) < N_SIGMA)
    assert abs(tab.loc["theta", "nominal"] - 50.0) < 1e-9
    wrong = calibrate_pairs(B, q[:, None], layouts0=RIG_LAYOUT, duration=None, max_frames=600)
    assert np.all(wrong[0].residual_rms > 10 * cals[0].residual_rms)  # out of RIG_LAYOUT's reach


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


# ----------------------------------------------------------------------------- learning curve
@pytest.fixture(scope="module")
def fabricated_takes():
    """A fabricated pair with a magnet rotated about an axis the calibration does not fit:
    a 3000-frame training take and two test takes."""
    rng = np.random.default_rng(11)
    lay, off = perturbed_layout(rng)
    lay = lay.with_(magnet_rotvec=(0.0, 0.0, np.deg2rad(4.0)))
    q = smooth_take(4000, rng)[:, None]
    B = measured(lay, q[:, 0], rng, off)[:, None]
    tests = {"a": B[3000:3600], "b": B[3600:]}
    return dict(B=B[:3000], q=q[:3000], tests=tests, q_tests={"a": q[3000:3600], "b": q[3600:]})


def test_learning_curve_hybrid_removes_unmodelled_fabrication(fabricated_takes):
    d = fabricated_takes
    lc = learning_curve(
        d["B"], d["q"], d["tests"], layouts0=[RIG_LAYOUT], estimators=("inversion", "hybrid"),
        fractions=(0.1, 1.0), max_frames=1000, degree=3,
    )  # fmt: skip
    assert set(lc.predictions) == {(e, f) for e in ("inversion", "hybrid") for f in (0.1, 1.0)}
    assert lc.runs.set_index(["estimator", "fraction"]).loc[("hybrid", 0.1), "n_train"] == 300
    errs = {
        e: np.mean([np.abs(lc.predictions[(e, 1.0)][k] - d["q_tests"][k]).mean() for k in "ab"])
        for e in ("inversion", "hybrid")
    }
    assert errs["hybrid"] < 0.5 * errs["inversion"], errs
    # the inversion's predictions are invert_pairs with the stored calibration
    again = invert_pairs(lc.calibrations[1.0], d["tests"]["b"]).q
    np.testing.assert_array_equal(again, lc.predictions[("inversion", 1.0)]["b"])


def test_curve_errors_are_the_errors_of_the_stored_predictions(fabricated_takes):
    d = fabricated_takes
    lc = learning_curve(
        d["B"], d["q"], d["tests"], layouts0=[RIG_LAYOUT], fractions=(0.3, 1.0), max_frames=300,
        network={"epochs": 3, "hidden": (6,)}, test_stride=2, suffix=" (x)",
    )  # fmt: skip
    assert {e for e, _ in lc.predictions} == {"inversion (x)", "hybrid (x)", "network (x)"}
    assert lc.predictions[("network (x)", 1.0)]["a"].shape == (300, 1, 3)
    assert lc.options["test_stride"] == 2 and lc.options["layouts0"] == [RIG_LAYOUT]
    refs = {k: q[::2] for k, q in d["q_tests"].items()}
    df = curve_errors(lc, {"mocap": refs, "shifted": {k: q + 1.0 for k, q in refs.items()}})
    assert set(df["take"]) == {"a", "b", ALL_TAKES} and set(df.segment) == {"all", 1}
    row = df.set_index(
        ["reference", "estimator", "fraction", "take", "segment", "axis"]
    ).sort_index()
    p = lc.predictions[("inversion (x)", 1.0)]
    e = np.abs(np.concatenate([p["a"], p["b"]]) - np.concatenate([refs["a"], refs["b"]]))
    got = row.loc[("mocap", "inversion (x)", 1.0, ALL_TAKES, "all", "bending y")]
    assert got["mean_abs"] == pytest.approx(e[:, 0, 1].mean())
    assert got["max_abs"] == pytest.approx(e[:, 0, 1].max())
    assert got["n_train"] == 3000
    # the inversion recovers this pair to a small fraction of the 30 rad/m range
    assert row.loc[("mocap", "inversion (x)", 1.0, ALL_TAKES, "all")]["mean_abs"].max() < 0.5
    # a reference shifted by 1 rad/m costs about 1 rad/m
    shifted = row.loc[("shifted", "inversion (x)", 1.0, ALL_TAKES, "all")]["mean_abs"]
    np.testing.assert_allclose(shifted, 1.0, atol=0.5)
    res = curve_results(df)
    one = res["hybrid (x)"]["mocap"]["a"]["0.3"]["strain_error_mean"]["ours"]
    want = row.loc[("mocap", "hybrid (x)", 0.3, "a", "all")]["mean_abs"]
    assert one == want.loc[list(STRAIN_AXIS_LABELS)].tolist()
    summ = learning_curve_summary(df.assign(rig="r")[["rig", *df.columns]])
    assert summ.loc[("r", "mocap", "hybrid (x)", "a"), ("mean_abs", 0.3)] == pytest.approx(
        np.mean(one)
    )
    fig = plot_learning_curve(df[df.reference == "mocap"], title="t")
    assert len(fig.axes) == 3


def test_winners_pick_the_lowest_error():
    rows = []
    for est, errs in {"a": (1.0, 2.0, 3.0), "b": (2.0, 1.0, 0.5)}.items():
        for axis, e in zip(STRAIN_AXIS_LABELS, errs):
            for take in ("x", ALL_TAKES):
                rows.append(dict(reference="r", estimator=est, fraction=1.0, take=take,
                                 segment="all", axis=axis, mean_abs=e, max_abs=10 * e))  # fmt: skip
    df = pd.DataFrame(rows)
    win = winners(df, "r")
    assert [w.split()[0] for w in win.loc[1.0]] == ["a", "b", "b"]
    assert win.loc[1.0, "torsion"] == "a 1"
    assert winners(df, "other").empty


def test_learning_curve_rejects_bad_input(fabricated_takes):
    d = fabricated_takes
    args = (d["B"], d["q"], d["tests"])
    with pytest.raises(InputError, match="fractions"):
        learning_curve(*args, layouts0=[RIG_LAYOUT], fractions=[0.0])
    with pytest.raises(InputError, match="test_stride"):
        learning_curve(*args, layouts0=[RIG_LAYOUT], test_stride=0)
    with pytest.raises(InputError, match="estimators"):
        learning_curve(*args, layouts0=[RIG_LAYOUT], estimators=("network",))  # no options
    with pytest.raises(InputError, match="expected B_train"):
        learning_curve(d["B"], d["q"], {"a": np.zeros((5, 2, 3))}, layouts0=[RIG_LAYOUT])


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
        calibrate(B, q[:40], layout0=RIG_LAYOUT)
    with pytest.raises(InputError, match="fixed"):
        calibrate(B, q, layout0=RIG_LAYOUT, fixed=["gap"])
    with pytest.raises(InputError, match="duration"):
        calibrate(B, q, layout0=RIG_LAYOUT, duration=0.0)
    with pytest.raises(InputError, match=r"t \(s\): expected shape \(50,\)"):
        calibrate(B, q, layout0=RIG_LAYOUT, t=np.arange(10.0))
    with pytest.raises(InputError, match="frames in the window"):
        calibrate(B, q, layout0=RIG_LAYOUT, duration=0.02)
    with pytest.raises(InputError, match="one per pair"):
        invert_pairs([RIG_LAYOUT], np.stack([B, B], 1))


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
    cal = calibrate(B[tr], q[tr], layout0=RIG_LAYOUT, sensor_arc=arc, max_frames=1500)
    plain = calibrate(B[tr], q[tr], layout0=RIG_LAYOUT, max_frames=600)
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
    cals = calibrate_pairs(
        B, q, layouts0=RIG_LAYOUT, sensor_arcs=arcs, lengths=lengths, duration=None, max_frames=300
    )
    assert [c.sensor_arc for c in cals] == [arcs] * 3
    inv = invert_pairs(cals, B, lengths=lengths)
    assert inv.q.shape == (900, 3, 3)
    assert np.abs(inv.q - q).max() < 1e-4  # noiseless: exact up to the calibration's fit
    with pytest.raises(InputError, match="lengths"):
        invert_pairs(cals, B)
    # the Earth turned through the chain behind segment 1 only: pair 1 keeps it in its
    # offset, the others still turn it through the estimated segments before them
    behind = calibrate_pairs(
        B, q, layouts0=RIG_LAYOUT, sensor_arcs=[None, arcs, arcs], lengths=lengths,
        duration=None, max_frames=300,
    )  # fmt: skip
    assert [c.sensor_arc for c in behind] == [None, arcs, arcs]
    assert np.all(behind[0].earth == 0)
    assert invert_pairs(behind, B, lengths=lengths).q.shape == (900, 3, 3)


def test_calibration_and_metrics_import_no_matplotlib():
    """Only the plot modules draw: the maths of learn (all of it, by its package) imports no
    matplotlib."""
    import subprocess
    import sys

    code = (
        "import sys; import hallnb.learn; "
        "bad = [m for m in sys.modules if m.split('.')[0] == 'matplotlib' "
        "or m.startswith('hallnb.face')]; print(bad); sys.exit(bool(bad))"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert done.returncode == 0, done.stdout + done.stderr
