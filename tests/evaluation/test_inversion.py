"""The comparison of notebook 06: coverage, noise-only errors, learning curve, shape errors."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
from scipy.stats import norm

from hallnb.errors import InputError
from hallnb.evaluation import inversion as ec
from hallnb.kernels.manipulator import Manipulator
from hallnb.kernels.rod import STRAIN_AXES
from hallnb.learn.calibration import Calibration, measurement_sigma
from hallnb.physics.magnetics import RIG_LAYOUT, field_at_sensor
from hallnb.physics.mlx90393 import MLX90393Settings

SETTINGS = MLX90393Settings()
RATE_HZ = 90.0


def smooth_strains(n: int, rng: np.random.Generator, amp: float = 25.0) -> np.ndarray:
    """(n, 3) rad/m at 90 Hz: slow sines per axis filling +-amp."""
    t = np.arange(n) / RATE_HZ
    q = np.empty((n, 3))
    for a in range(3):
        f = rng.uniform(0.05, 0.5, 3)
        ph = rng.uniform(0, 2 * np.pi, 3)
        s = np.sin(2 * np.pi * f[:, None] * t + ph[:, None]).sum(axis=0)
        q[:, a] = amp * s / np.abs(s).max()
    return q


def measure(layout, q, rng):
    return SETTINGS.counts_to_tesla(SETTINGS.measure(field_at_sensor(layout, q), rng))


# ----------------------------------------------------------------------------- coverage
def test_coverage_of_gaussian_errors_matches_the_normal_cdf():
    rng = np.random.default_rng(1)
    std = rng.uniform(0.01, 2.0, size=(40000, 2, 3))
    err = rng.normal(size=std.shape) * std
    for k in (0.5, 1.0, 2.0):
        want = norm.cdf(k) - norm.cdf(-k)
        np.testing.assert_allclose(ec.coverage(err, std, k), want, atol=0.012)
    # a stated sigma twice too small covers what 2 sigma would
    np.testing.assert_allclose(ec.coverage(err, std / 2, 2.0), 0.683, atol=0.012)


def test_coverage_leaves_out_non_finite_errors_and_checks_shapes():
    err = np.array([[0.5, 2.0, np.nan], [0.1, 0.1, 0.1]])
    std = np.ones((2, 3))
    np.testing.assert_allclose(ec.coverage(err, std), [[1.0, 0.5, 1.0]])
    with pytest.raises(InputError, match="one shape"):
        ec.coverage(err, np.ones((3, 3)))
    with pytest.raises(InputError, match="expected shape"):
        ec.as_pairs(np.ones((4, 2)), "q")


def test_noise_only_errors_are_covered_by_the_stated_sigma():
    """The inversion of noise-free fields recovers q exactly; the measured fields' error
    against it is what the covariance describes, so about 68 % fall within 1 sigma."""
    rng = np.random.default_rng(2)
    cal = Calibration.nominal(RIG_LAYOUT)
    q = rng.uniform(-25, 25, size=(700, 3))
    B0 = field_at_sensor(RIG_LAYOUT, q)
    Bm = B0 + rng.normal(size=B0.shape) * measurement_sigma(SETTINGS)
    inv, err = ec.noise_only_errors([cal], Bm[:, None], B0[:, None], warm_start=False)
    assert err.shape == (700, 1, 3)
    # the noise-free inversion is exact (the 1e-6 rad/m), so err = inv.q - q
    np.testing.assert_allclose(err, inv.q - q[:, None], atol=1e-6)
    tab = ec.coverage_table(inv, {"noise only": err, "biased": err + 10 * inv.std})
    within = tab.loc["noise only"]["within_1sigma"].to_numpy()
    assert np.all((within > 0.62) & (within < 0.74)), within
    np.testing.assert_allclose(tab.loc["noise only"]["rms_z"], 1.0, atol=0.12)
    assert np.all(tab.loc["biased"]["within_2sigma"] < 0.01)
    assert list(tab.loc["noise only"].index.get_level_values("axis")) == list(STRAIN_AXES)


# ----------------------------------------------------------------------------- learning curve
@pytest.fixture(scope="module")
def synthetic_pair():
    rng = np.random.default_rng(3)
    true = RIG_LAYOUT.with_(
        h=RIG_LAYOUT.h + 0.15e-3,
        d=RIG_LAYOUT.d - 0.2e-3,
        theta=RIG_LAYOUT.theta + np.deg2rad(2.0),
        polarization=RIG_LAYOUT.polarization * 1.04,
    )
    q_tr = smooth_strains(450, rng)
    q_te = smooth_strains(240, rng)
    return dict(
        true=true,
        B_tr=measure(true, q_tr, rng),
        q_tr=q_tr,
        B_te=measure(true, q_te, rng),
        q_te=q_te,
        q_tr_bad=q_tr + np.array([0.0, 3.0, 0.0]),  # ground truth with a bending-y bias
    )


def test_compare_estimators_on_a_fabricated_pair(synthetic_pair):
    d = synthetic_pair
    comp = ec.compare_estimators(
        d["B_tr"],
        d["q_tr"],
        d["B_te"],
        {"truth": d["q_te"], "biased": d["q_te"] + 1.0},
        fractions=(0.5, 1.0),
        network={"epochs": 5, "hidden": (6,)},
        extra_calibration_strains={"biased": d["q_tr_bad"]},
        extra_fractions=(1.0,),
        test_stride=2,
        max_frames=300,
    )
    c = comp.curve
    # rows: (2 references) x (4 estimators x 2 fractions + the extra inversion at one) x 3 axes
    assert len(c) == 2 * (4 * 2 + 1) * 3
    assert set(c["estimator"]) == {
        "inversion",
        "hybrid",
        "network",
        "inversion (biased)",
        "network (biased)",
    }
    assert comp.predictions[("inversion", 1.0)].shape == (120, 1, 3)
    truth = c[(c.reference == "truth") & (c.fraction == 1.0)].set_index(["estimator", "axis"])
    # the calibrated inversion recovers the strains of a fabricated pair from its own take
    assert truth.loc["inversion"]["mean_abs"].max() < 0.1
    assert truth.loc["inversion"]["max_abs"].max() < 0.5
    # the hybrid is the inversion plus a small correction: never much worse here
    assert truth.loc["hybrid"]["mean_abs"].max() < 0.3
    # calibrating on biased strains makes the inversion worse, most on the biased axis
    bad = truth.loc["inversion (biased)"]["mean_abs"]
    assert bad["bending_y"] > 10 * truth.loc["inversion"]["mean_abs"]["bending_y"]
    # scoring against a reference shifted by 1 rad/m costs about 1 rad/m
    shifted = c[(c.reference == "biased") & (c.fraction == 1.0) & (c.estimator == "inversion")]
    np.testing.assert_allclose(shifted["mean_abs"], 1.0, atol=0.1)
    # the test predictions agree with the stored inversion (same frames, stride 2)
    np.testing.assert_array_equal(comp.inversions[1.0].q, comp.predictions[("inversion", 1.0)])
    win = ec.winners(c[~c.estimator.str.contains("biased")], "truth")
    assert list(win.columns) == list(STRAIN_AXES)
    assert all(w.split()[0] in ("inversion", "hybrid") for w in win.loc[1.0])


def test_compare_estimators_rejects_bad_input(synthetic_pair):
    d = synthetic_pair
    with pytest.raises(InputError, match="fractions"):
        ec.compare_estimators(d["B_tr"], d["q_tr"], d["B_te"], {"t": d["q_te"]}, fractions=[0])
    with pytest.raises(InputError, match="references"):
        ec.compare_estimators(d["B_tr"], d["q_tr"], d["B_te"], {"t": d["q_te"][:5]})
    with pytest.raises(InputError, match="test_stride"):
        ec.compare_estimators(d["B_tr"], d["q_tr"], d["B_te"], {"t": d["q_te"]}, test_stride=0)


def test_winners_picks_the_lowest_error():
    rows = []
    for est, errs in {"a": (1.0, 2.0, 3.0), "b": (2.0, 1.0, 0.5)}.items():
        for axis, e in zip(STRAIN_AXES, errs):
            for seg in (1, 2):
                rows.append(
                    dict(
                        reference="r",
                        estimator=est,
                        fraction=1.0,
                        segment=seg,
                        axis=axis,
                        mean_abs=e * seg,
                        max_abs=10 * e,
                    )
                )
    win = ec.winners(pd.DataFrame(rows), "r")
    assert [w.split()[0] for w in win.loc[1.0]] == ["a", "b", "b"]
    assert win.loc[1.0, "torsion"] == "a 1.5"  # mean over the two segments
    with pytest.raises(InputError, match="no rows"):
        ec.winners(pd.DataFrame(rows), "other")


# ----------------------------------------------------------------------------- shape errors
def test_shape_errors_of_a_constant_bend_match_the_circular_arc():
    L = 0.05
    man = Manipulator(lengths=(L,), sensor_s=(L / 2,))
    k = 12.0
    ref = np.zeros((4, 1, 3))
    pred = np.zeros((4, 1, 3))
    pred[:, 0, 1] = k  # bending about y: a circular arc of curvature k
    tab = ec.shape_errors(man, {("x", 1.0): pred, ("same", 1.0): ref}, {"straight": ref})
    want = np.hypot(L - np.sin(k * L) / k, (1 - np.cos(k * L)) / k) * 1e3
    row = tab.set_index("estimator").loc["x"]
    np.testing.assert_allclose([row["tip_mean"], row["tip_max"]], want, rtol=1e-9)
    assert tab.set_index("estimator").loc["same"]["tip_max"] == 0.0


# ----------------------------------------------------------------------------- truth lookup
def test_truth_at_table_matches_rows_by_stamp(tmp_path):
    from hallnb.rig.sim import load_truth, simulate

    take = simulate(1, "train", 3.0, seed=5, device_seed=0, out=tmp_path / "take")
    truth = load_truth(take)
    rows = np.arange(10, 200, 7)
    t = truth.sensor_t_us[rows] * 1e-6
    tt = ec.truth_at_table(take, t)
    np.testing.assert_array_equal(tt.index, rows)
    np.testing.assert_array_equal(tt.q, truth.sensor_pcas[rows])
    np.testing.assert_array_equal(tt.B_true, truth.sensor_B_true[rows])
    with pytest.raises(InputError, match="no sensor sample"):
        ec.truth_at_table(take, t + 0.004)


# ----------------------------------------------------------------------------- covariance
def test_inversion_covariance_of_a_nearly_singular_jacobian_matches_the_pseudo_inverse():
    """The per-frame covariance (J^T S^-1 J)^-1 comes from the SVD: a Jacobian with
    condition number 1e9 (its J^T J has 1e18) gives the pseudo-inverse's answer instead of
    failing in a matrix inverse (this happened for calibrations on a few dozen frames)."""
    from hallnb.learn.calibration import _uncertainty

    rng = np.random.default_rng(4)
    U, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    V, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    sigma = np.array([1e-6, 1e-6, 2e-6])
    svals = np.array([[3e5, 2e5, 1e5], [3e5, 1e5, 3e-4]])  # whitened, per (rad/m)
    J = np.stack([U @ np.diag(s) @ V.T for s in svals]) * sigma[:, None]
    cov, std, worst, cond = _uncertainty(J, sigma)
    for k in range(2):  # closed form: V diag(1 / s^2) V^T
        want = V @ np.diag(1 / svals[k] ** 2) @ V.T
        np.testing.assert_allclose(cov[k], want, rtol=1e-6, atol=1e-9 * np.abs(want).max())
    np.testing.assert_allclose(cond, [3.0, 1e9], rtol=1e-6)
    np.testing.assert_allclose(worst[1], 1 / 3e-4, rtol=1e-6)
    assert np.all(np.isfinite(std))


# ----------------------------------------------------------------------------- notebook 06
@pytest.fixture(scope="module")
def synthetic_rig(synthetic_pair):
    """Notebook 06's data of a one-segment rig (as load_rig_takes gives it) from the
    fabricated pair: biased mocap strains for training, two test programs."""
    from types import SimpleNamespace

    d = synthetic_pair
    n = len(d["q_tr"])
    man = Manipulator(lengths=(0.05,), sensor_s=(0.02,))

    def part(B, q_gt, q_true):
        B0 = field_at_sensor(d["true"], q_true)[:, None]
        truth = ec.TableTruth(q=q_true[:, None], u=q_true[:, None], B_true=B0, index=None)
        return dict(t=np.arange(len(B)) / RATE_HZ, B=B[:, None], q=q_gt[:, None], truth=truth)

    k = 140
    tests = {
        "a": part(d["B_te"][:k], d["q_te"][:k] + 0.2, d["q_te"][:k]),
        "b": part(d["B_te"][k:], d["q_te"][k:] + 0.2, d["q_te"][k:]),
    }
    rig = dict(
        train=part(d["B_tr"], d["q_tr_bad"], d["q_tr"]),
        tests=tests,
        manipulator=man,
        device=SimpleNamespace(layouts=(d["true"],)),
    )
    assert len(rig["train"]["t"]) == n
    return {1: rig}


def test_sensor_arcs_are_measured_from_the_segment_base():
    man = Manipulator(lengths=(0.05, 0.08, 0.1), sensor_s=(0.02, 0.07, 0.2))
    np.testing.assert_allclose(ec.sensor_arcs(man), [0.02, 0.02, 0.07], rtol=1e-12)


def test_rig_calibration_is_calibrate_pairs_with_mocap_and_with_true_strains(synthetic_rig):
    from hallnb.learn.calibration import calibrate_pairs

    rig = synthetic_rig[1]
    cal = ec.calibrate_rigs(synthetic_rig, calib_seconds=3.0, max_frames=200)[1]
    tr = rig["train"]
    kw = dict(t=tr["t"], duration=3.0, sensor_arcs=[0.02], lengths=(0.05,), max_frames=200)
    direct = calibrate_pairs(tr["B"], tr["truth"].q, **kw)
    assert cal.cals_true[0].values() == direct[0].values()
    assert cal.cals[0].n_frames == direct[0].n_frames <= 200
    tab = cal.table.loc[1]
    # the true strains find the fabrication; the biased bending y does not
    assert abs(tab.loc["h", "error (truth-calibrated)"]) < abs(tab.loc["h", "error"])
    assert abs(tab.loc["h", "error (truth-calibrated)"]) < 0.05  # mm
    over = ec.calibration_overview({1: cal})
    assert over.index.names[0] == "segments"
    assert "1 segment(s): calibrated in" in cal.summary()


def test_rig_inversion_scores_every_test_program(synthetic_rig):
    rig = synthetic_rig[1]
    cals = ec.calibrate_rigs(synthetic_rig, calib_seconds=3.0, max_frames=200)
    invs = ec.invert_rigs(synthetic_rig, cals)
    r = invs[1]
    np.testing.assert_array_equal(
        r.B, np.concatenate([rig["tests"]["a"]["B"], rig["tests"]["b"]["B"]])
    )
    inv, _ = ec.noise_only_errors(
        cals[1].cals, r.B, np.concatenate([p["truth"].B_true for p in rig["tests"].values()])
    )
    np.testing.assert_array_equal(r.inv.q, inv.q)
    want = ec.coverage_table(inv, {"mocap ground truth": inv.q - r.q_gt})
    got = r.coverage.sort_index().loc[("mocap-calibrated", "mocap ground truth")]
    pd.testing.assert_frame_equal(got, want.loc["mocap ground truth"].sort_index())
    # the mocap reference is off by 0.2 rad/m on every axis, far outside the stated sigma
    assert np.all(got["within_1sigma"] < 0.2)
    cov = ec.coverage_of_rigs(invs)
    assert cov.index.names == ["segments", "calibration", "reference", "segment", "axis"]
    summ = ec.coverage_summary(cov)
    key = (1, "truth-calibrated", "noise only")
    assert summ.loc[key, "within_1sigma"] == pytest.approx(
        r.coverage.sort_index().loc[("truth-calibrated", "noise only")]["within_1sigma"].mean()
    )


def _tiny_curve():
    """Two estimators, two fractions, two segments: errors one can add up by hand."""
    rows = []
    for est, base in (("network", 1.0), ("inversion", 2.0), ("network (truth)", 0.5)):
        for f in (0.5, 1.0):
            for seg in (1, 2):
                for a, axis in enumerate(STRAIN_AXES):
                    for ref in ("mocap", "truth"):
                        e = base * (a + 1) * seg / f + (ref == "truth")
                        rows.append(
                            dict(reference=ref, estimator=est, fraction=f, segment=seg,
                                 axis=axis, mean_abs=e, max_abs=10 * e, segments=3)
                        )  # fmt: skip
    return pd.DataFrame(rows)


def test_learning_curve_tables_add_up_by_hand():
    c = _tiny_curve()
    summ = ec.learning_curve_summary(c)
    # network, mocap, fraction 1: mean over segments 1, 2 and axes 1..3 of (a+1) seg
    assert summ.loc[(3, "mocap", "network"), ("mean_abs", 1.0)] == pytest.approx(3.0)
    assert summ.loc[(3, "mocap", "network"), ("max_abs", 0.5)] == pytest.approx(10 * 3 * 2 / 0.5)
    per_axis = ec.learning_curve_per_axis(c)
    assert per_axis.loc[(3, "truth", "inversion", 1.0), ("mean_abs", "bending_y")] == (
        pytest.approx(2.0 * 2 * 1.5 + 1)
    )
    assert per_axis.loc[(3, "truth", "inversion", 1.0), ("max_abs", "torsion")] == (
        pytest.approx(10 * (2.0 * 2 + 1))
    )
    win = ec.winner_tables(c)
    assert win.index.names == ["segments", "learnt from", "scored against", "fraction"]
    assert win.loc[(3, "mocap ground truth", "mocap", 1.0), "torsion"] == "network 1.5"
    assert win.loc[(3, "simulator truth", "truth", 0.5), "torsion"] == "network (truth) 2.5"


def test_recorded_results_come_from_the_curve(synthetic_rig):
    cals = ec.calibrate_rigs(synthetic_rig, calib_seconds=3.0, max_frames=200)
    invs = ec.invert_rigs(synthetic_rig, cals)
    lc = ec.learning_curves(
        synthetic_rig,
        cals,
        invs,
        fractions=(0.5, 1.0),
        test_stride=2,
        network={"epochs": 3, "hidden": (6,)},
        max_frames=200,
        extra_fractions=(1.0,),
    )
    c = lc.curve
    assert set(c.segments) == {1} and set(lc.shape.segments) == {1}
    assert set(c.estimator) == {
        "inversion", "hybrid", "network", "inversion (truth)", "network (truth)"
    }  # fmt: skip
    res = ec.inversion_results(lc, ec.coverage_of_rigs(invs), cals, invs)["one_segment"]
    assert list(res)[:5] == list(ec.ESTIMATOR_KEYS.values())
    assert list(res["inversion_on_true_strains"]["truth"]) == ["1"]  # extra fractions only
    rows = c[(c.estimator == "hybrid") & (c.reference == "truth") & (c.fraction == 0.5)]
    got = res["hybrid"]["truth"]["0.5"]["strain_error_mean"]["ours"]
    assert got == rows.set_index("axis").loc[list(STRAIN_AXES), "mean_abs"].tolist()
    net = res["network"]["mocap"]["1"]["strain_error_max"]
    assert net["paper"] == list(ec_paper_one_segment().max_abs)
    assert "paper" not in res["network"]["mocap"]["0.5"]["strain_error_max"]
    s1 = lc.shape[(lc.shape.fraction == 1.0)]
    assert len(res["tip_error_mean_mm"]) == len(s1)
    assert res["tip_error_mean_mm"]["inversion vs truth"] == pytest.approx(
        s1.set_index(["estimator", "reference"]).loc[("inversion", "truth"), "tip_mean"]
    )
    cov = res["coverage_1sigma"]["noise only"]
    assert cov["expected"] == 0.683 and len(cov["ours"]) == 3


def ec_paper_one_segment():
    from hallnb.paper import STRAIN_ERRORS

    return STRAIN_ERRORS["one segment"]
