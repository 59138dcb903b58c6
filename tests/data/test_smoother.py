"""Ground truth over the whole take: the motion-prior smoother of eq. (7) (hallnb.data.smoother)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from hallnb import data as gt
from hallnb.data._labels import smoothing_factor
from hallnb.data.markerfit import LABEL_BRIDGED, LABEL_NONE, LABEL_OK, LABEL_UNCERTAIN
from hallnb.data.mocap import read_motive
from hallnb.data.smoother import (
    _banded_solve,
    flicks,
    noise_levels,
    smooth_strains,
)
from hallnb.data.tables import table_strains
from hallnb.errors import InputError
from hallnb.evaluation.truth import truth_rows
from hallnb.kernels.manipulator import MARKER_LAYOUTS
from hallnb.kernels.rod import Rod
from hallnb.rig.sim import read_truth
from tests.conftest import ROUND_OFF, TIGHT
from tests.data.strains import synthetic_strains

ROD3 = Rod((0.08, 0.08, 0.08))
LAYOUT = MARKER_LAYOUTS["tip-weighted"]
NOISE = 2e-4  # m, marker noise per coordinate


def _markers(q: np.ndarray, rng: np.random.Generator, noise: float = NOISE) -> np.ndarray:
    """Marker positions of strains ``q (n, 3, 3)`` with Gaussian noise ``noise`` (m)."""
    y = ROD3.points(q, LAYOUT.s_array, LAYOUT.p_array)
    return y + noise * rng.standard_normal(y.shape)


def _held_pose(rng: np.random.Generator) -> np.ndarray:
    """One bent, twisted pose ``(3, 3)`` (rad/m) of the synthetic strains."""
    return synthetic_strains(400, 3, rng)[300]


@pytest.fixture(scope="module")
def smooth_take():
    """A 3000-frame synthetic take (30 s at 100 Hz): truth, markers, per-frame fit."""
    rng = np.random.default_rng(2)
    q = synthetic_strains(3000, 3, rng)
    y = _markers(q, rng)
    return q, y, gt.fit_strains(y, ROD3, LAYOUT)


@pytest.fixture(scope="module")
def constant_take():
    """1000 frames of one held pose with 0.2 mm marker noise."""
    rng = np.random.default_rng(0)
    q = np.broadcast_to(_held_pose(rng), (1000, 3, 3)).copy()
    y = _markers(q, rng)
    return q, y, gt.fit_strains(y, ROD3, LAYOUT)


@pytest.fixture(scope="module")
def gap_take(smooth_take):
    """The smooth take with every marker occluded in frames 1000-1004 and 2000-2199."""
    q, y, _ = smooth_take
    y = y.copy()
    y[1000:1005] = np.nan
    y[2000:2200] = np.nan
    return q, y, gt.fit_strains(y, ROD3, LAYOUT)


# ----------------------------------------------------------------------- the banded solve
def _dense_system(Lam, pri, ridge):
    """The matrix of :func:`_banded_solve` built densely: block-diagonal ``Lam``, plus
    ``pri[k, j] e e^T`` with ``e`` the second difference (1, -2, 1) of strain ``j``
    centred on frame ``k``, plus ``ridge I``."""
    n, d = pri.shape
    H = np.zeros((n * d, n * d))
    for k in range(n):
        H[k * d : (k + 1) * d, k * d : (k + 1) * d] += Lam[k]
    for k in range(1, n - 1):
        for j in range(d):
            e = np.zeros(n * d)
            e[[(k - 1) * d + j, k * d + j, (k + 1) * d + j]] = (1.0, -2.0, 1.0)
            H += pri[k, j] * np.outer(e, e)
    return H + ridge * np.eye(n * d)


def test_banded_solve_matches_a_dense_solve():
    rng = np.random.default_rng(0)
    n, d = 30, 9
    A = rng.standard_normal((n, d, d))
    Lam = A @ A.transpose(0, 2, 1) + 0.1 * np.eye(d)  # random SPD blocks
    pri = rng.uniform(0.1, 50.0, (n, d))
    pri[0] = pri[-1] = 0.0  # no second difference is centred on the end frames
    rhs = rng.standard_normal((n, d))
    ridge = 1e-6
    x = _banded_solve(Lam, rhs, pri, ridge)
    ref = np.linalg.solve(_dense_system(Lam, pri, ridge), rhs.ravel()).reshape(n, d)
    np.testing.assert_allclose(x, ref, rtol=1e-8, atol=ROUND_OFF * np.abs(ref).max())
    # the prior couples the frames: without it the solve is block by block
    x0 = _banded_solve(Lam, rhs, np.zeros((n, d)), ridge)
    assert np.max(np.abs(x0 - x)) > 1e-3 * np.abs(x).max()


# ------------------------------------------------------------------ the smoothing factor
def test_smoothing_factor_against_a_dense_inverse():
    s2, v, m = 0.3, 2e-3, 201
    D = np.diff(np.eye(m), n=2, axis=0)  # (m - 2, m): rows 1 -2 1
    H = np.eye(m) / s2 + D.T @ D / v
    ref = np.linalg.inv(H)[m // 2, m // 2] / s2
    got = smoothing_factor(np.array([s2]), np.array([v]), frames=m)
    assert got.shape == (1,)
    np.testing.assert_allclose(got[0], ref, rtol=TIGHT)
    assert 0.01 < ref < 0.9  # a case where the prior matters but does not dominate


def test_smoothing_factor_limits():
    noise_var = np.array([1.0, 1.0, 1.0])
    rho = smoothing_factor(noise_var, np.array([1e12, 1.0, 1e-12]))
    assert rho[0] > 0.999  # no prior: the per-frame variance
    assert rho[2] < 0.01  # a straight line through 401 frames: about 1 / 400 of it
    assert rho[2] < rho[1] < rho[0]
    # undetermined strains keep the per-frame variance
    assert smoothing_factor(np.array([np.inf]), np.array([1.0]))[0] == 1.0


# ------------------------------------------------------------------------ noise levels
def test_noise_levels_find_the_marker_noise(smooth_take):
    q, _, fit = smooth_take
    n = q.shape[0]
    sigma, v = noise_levels(fit.q.reshape(n, 9), fit.crb_unit.reshape(n, 9) ** 2)
    assert abs(sigma / NOISE - 1.0) < 0.1, sigma
    # the process noise is told apart from the noise of the per-frame strains, whose
    # second difference has the variance 6 sigma^2 crb^2 (measured: v below 2e-3 of it;
    # the white-noise part alone would give about 1)
    noise_var = np.median((NOISE * fit.crb_unit.reshape(n, 9)) ** 2, axis=0)
    assert v.shape == (9,) and np.all(v >= 0)
    assert np.all(v < 0.01 * 6.0 * noise_var), v / (6.0 * noise_var)


def test_noise_levels_refuse_a_short_take():
    with pytest.raises(InputError, match="expected a take of at least 19 frames, got 10"):
        noise_levels(np.zeros((10, 9)), np.ones((10, 9)))


# ------------------------------------------------------------------ a held pose
def test_constant_take_is_smoothed_below_the_per_frame_bound(constant_take):
    q, y, fit = constant_take
    sm = smooth_strains(y, ROD3, LAYOUT, fit)
    rms_pf = np.sqrt(np.mean((fit.q - q) ** 2, axis=0))
    rms_sm = np.sqrt(np.mean((sm.q - q) ** 2, axis=0))
    crb = np.median(fit.crb_std(NOISE), axis=0)
    # the per-frame fit is efficient: at the Cramér-Rao bound
    np.testing.assert_allclose(rms_pf, crb, rtol=0.15)
    # the motion prior averages the noise over many frames (measured: 0.12-0.24 of it)
    assert np.all(rms_sm < 0.35 * rms_pf), rms_sm / rms_pf
    assert np.all(np.isin(sm.status, (LABEL_OK, LABEL_UNCERTAIN)))
    assert sm.counts["none"] == 0 and sm.counts["bridged"] == 0


def test_noise_only_take_flags_almost_no_label(constant_take):
    # every frame of a held pose has the same markers' geometry and the same noise:
    # nothing tells one frame's label from another's, so (almost) none is flagged
    _, y, fit = constant_take
    sm = smooth_strains(y, ROD3, LAYOUT, fit, marker_sigma=NOISE)
    # (the model-error term once read the residual's scatter as model error and flagged
    # 28-34% of such a take; the running median of the misfit over every frame reads 0)
    assert np.mean(sm.status == LABEL_UNCERTAIN) < 0.05


# ------------------------------------------------------------------ a flick
def test_step_is_not_smeared():
    rng = np.random.default_rng(1)
    q0 = _held_pose(rng)
    q1 = q0 + 4.0 * np.array([[1.0, -1.0, 1.0], [-1.0, 1.0, -1.0], [1.0, 1.0, -1.0]])
    q = np.concatenate([np.broadcast_to(q0, (500, 3, 3)), np.broadcast_to(q1, (500, 3, 3))])
    y = _markers(q, rng)
    fit = gt.fit_strains(y, ROD3, LAYOUT)
    sm = smooth_strains(y, ROD3, LAYOUT, fit)
    crb = np.median(fit.crb_std(NOISE), axis=0)
    bad = np.any(np.abs(sm.q - q) > 3.0 * crb, axis=(1, 2))
    # measured: 0 frames (a Gaussian prior without the flick would smear the step over
    # tens of frames)
    assert bad.sum() <= 2, np.flatnonzero(bad)
    fl = flicks(y, NOISE)
    assert fl[499] and fl[500]
    assert fl.sum() <= 6, np.flatnonzero(fl)
    # a ramp to the same pose over 40 frames is motion the prior follows, not a flick
    ramp = np.clip((np.arange(1000) - 480) / 40.0, 0.0, 1.0)[:, None, None]
    assert not np.any(flicks(_markers(q0 + ramp * (q1 - q0), rng), NOISE)[470:530])


# ------------------------------------------------------------------ wrong minima
def test_run_of_wrong_minima_is_bridged(smooth_take):
    q, y, fit = smooth_take
    run = slice(1500, 1520)
    q_bad = fit.q.copy()
    q_bad[run, 2, 0] += 8.0  # distal torsion 8 rad/m off for 20 frames
    bad = dataclasses.replace(fit, q=q_bad)
    sm = smooth_strains(y, ROD3, LAYOUT, bad)
    # the markers agree with the truth: relinearising at the smooth path finds it
    assert np.max(np.abs(sm.q[run] - q[run])) < 1.0
    assert sm.counts["changed_gt_5"] >= 20
    assert np.all(np.isin(sm.status[run], (LABEL_OK, LABEL_UNCERTAIN)))


# ------------------------------------------------------------------ occlusion
def test_short_gap_is_bridged_and_long_gap_has_no_label(gap_take):
    q, y, fit = gap_take
    sm = smooth_strains(y, ROD3, LAYOUT, fit)
    short = slice(1000, 1005)
    assert np.all(sm.status[short] == LABEL_BRIDGED)
    assert np.all(np.isfinite(sm.q[short]))
    assert np.max(np.abs(sm.q[short] - q[short])) < 1.0
    middle = slice(2050, 2150)
    assert np.all(sm.status[middle] == LABEL_NONE)
    assert np.all(np.isnan(sm.q[middle])) and np.all(np.isnan(sm.sd[middle]))
    assert sm.counts["none"] >= 100 and sm.counts["bridged"] >= 5


def test_bridged_label_is_less_certain_than_its_neighbours(gap_take):
    _, y, fit = gap_take
    sm = smooth_strains(y, ROD3, LAYOUT, fit)
    # the module docs: the neighbours' variance (interpolated) plus the prior's
    # v tau_a^3 tau_b^3 / (2 (tau_a^3 + tau_b^3)) over the gap, so never below theirs
    # (combining the neighbours as independent measurements gave frame 1002 0.71-0.92 of
    # frame 998's standard deviation on eight of the nine strains)
    assert np.all(sm.status[1000:1005] == LABEL_BRIDGED)
    assert np.all(sm.sd[1002] >= np.minimum(sm.sd[999], sm.sd[1005]))


def test_per_frame_only_keeps_the_per_frame_fit(gap_take):
    q, y, fit = gap_take
    sm = smooth_strains(y, ROD3, LAYOUT, fit, per_frame_only=True)
    n = q.shape[0]
    fitted = np.all(np.isfinite(fit.q.reshape(n, -1)), axis=1)
    assert (~fitted).sum() == 205  # both gaps
    np.testing.assert_array_equal(sm.q[fitted], fit.q[fitted])
    assert not np.any(sm.status == LABEL_BRIDGED)
    assert np.all(sm.status[~fitted] == LABEL_NONE)
    assert np.all(np.isnan(sm.q[~fitted]))
    assert sm.counts["iterations"] == 0


# ------------------------------------------------------------------ process_take
@pytest.fixture(scope="module")
def sim3(sim_rigs, sim_gt):
    """The shared three-segment rig's 30 s training take, processed by notebook 03's step
    (smoothed ground truth): ``(folder, ProcessedTake, manipulator.json)``."""
    rig = sim_rigs[1]
    return rig.train[0].path, sim_gt["three"]["random"], rig.manipulator_path


def _table_sd(table) -> np.ndarray:
    return np.stack(
        [table[[f"q{i}_{a}_sd" for a in (1, 2, 3)]].to_numpy(float) for i in (1, 2, 3)], axis=1
    )


def test_process_take_writes_label_sd_and_status(sim3):
    folder, res, _ = sim3
    tab = res.table
    assert res.counts["ground_truth"] == "smoothed" and res.smoothed is not None
    for i in (1, 2, 3):
        for a in (1, 2, 3):
            assert f"q{i}_{a}_sd" in tab.columns
    status = tab["label_status"].to_numpy()
    assert set(np.unique(status)) <= {
        LABEL_OK,
        LABEL_UNCERTAIN,
        LABEL_BRIDGED,
        LABEL_NONE,
    }
    expect_ok = tab["truth_ok"].to_numpy() & np.isin(status, (LABEL_OK, LABEL_BRIDGED))
    np.testing.assert_array_equal(tab["label_ok"].to_numpy(), expect_ok)
    q = table_strains(tab)
    none = status == LABEL_NONE
    assert np.all(np.isnan(q[none]))
    assert np.all(np.isfinite(_table_sd(tab)[~none]))
    # the label standard deviation covers the error against the truth about as a
    # standard deviation should (measured on a 20 s take: 0.62-0.73 on segment 1,
    # 0.80-0.91 on segment 2, 0.82-0.89 on segment 3; on a 120 s take 0.63-0.73 on
    # segments 1-2 and 0.90 on segment 3)
    truth = read_truth(folder)
    rows = truth_rows(truth, tab["t"].to_numpy(float))
    have = (rows >= 0) & np.all(np.isfinite(q.reshape(len(q), -1)), axis=1)
    assert have.sum() > 0.7 * len(tab)
    err = np.abs(q[have] - np.asarray(truth["sensor_pcas"])[rows[have]])
    coverage = np.mean(err <= _table_sd(tab)[have], axis=0)
    assert np.all((coverage > 0.5) & (coverage < 0.97)), coverage


def test_process_take_per_frame_ground_truth(sim3):
    folder, res, man = sim3
    pf = gt.process_take(folder, ground_truth="per-frame", clock=res.clock, manipulator=man)
    assert pf.counts["ground_truth"] == "per-frame"
    # the table's strains: the per-frame fit resampled onto the sensor's stamps
    mo = read_motive(folder / "motive.csv")
    tq = res.clock.to_mocap(pf.table["t"].to_numpy(float))
    expect, _ = gt.resample(tq, mo.time, pf.fit.q)
    q = table_strains(pf.table)
    np.testing.assert_allclose(q, expect, rtol=0, atol=ROUND_OFF)
    assert not np.any(pf.table["label_status"] == LABEL_BRIDGED)
    # and it is not the smoothed ground truth
    q_s = table_strains(res.table)
    both = np.isfinite(q) & np.isfinite(q_s)
    assert np.median(np.abs(q - q_s)[both]) > 0.01


def test_process_take_refuses_an_unknown_ground_truth(sim3):
    folder, _, man = sim3
    with pytest.raises(InputError, match="ground_truth: expected 'smoothed' or 'per-frame'"):
        gt.process_take(folder, ground_truth="smooth", manipulator=man)


def test_a_take_too_short_to_smooth_says_so():
    rng = np.random.default_rng(5)
    q = synthetic_strains(12, 3, rng)
    y = ROD3.points(q, LAYOUT.s_array, LAYOUT.p_array) + NOISE * rng.standard_normal((12, 5, 3))
    with pytest.raises(InputError, match=r"too short for the smoothed ground truth.*got 12 of 12"):
        smooth_strains(y, ROD3, LAYOUT)
