"""Ground truth: base frame, eq. (6), batched eq. (7), conditioning, clock alignment."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

from hallnb import data as gt
from hallnb.data.layout import marker_conditioning
from hallnb.data.markerfit import FIT_AT_BOUND, FIT_OK, FIT_TOO_FEW_MARKERS
from hallnb.errors import InputError
from hallnb.kernels.lanes import MarkerKinematics
from hallnb.kernels.lie import exp_se3, inverse_se3
from hallnb.kernels.manipulator import MARKER_LAYOUTS, Manipulator
from hallnb.kernels.rod import Rod, screw_strain
from tests.conftest import CLOSE, ROUND_OFF, TIGHT
from tests.data.strains import synthetic_strains

ROD3 = Rod((0.08, 0.08, 0.08))
SPREAD = MARKER_LAYOUTS["spread"]
NOISE = 2e-4  # m, marker noise per coordinate


def _random_pose(rng, scale=0.5):
    g = np.eye(4)
    g[:3, :3] = Rotation.random(random_state=rng.integers(1 << 31)).as_matrix()
    g[:3, 3] = rng.uniform(-scale, scale, 3)
    return g


@pytest.fixture(scope="module")
def take3():
    """A seeded synthetic three-segment take: smooth strains, markers from Rod.points."""
    rng = np.random.default_rng(7)
    q = synthetic_strains(600, 3, rng)
    y = ROD3.points(q, SPREAD.s_array, SPREAD.p_array)
    noise = NOISE * rng.standard_normal(y.shape)
    return q, y, noise


# ----------------------------------------------------------------------------- kinematics
def test_marker_kinematics_equal_rod_points_and_jacobian(rng):
    for layout in MARKER_LAYOUTS.values():
        kin = MarkerKinematics(ROD3, layout)
        q = rng.uniform(-15, 15, (40, 3, 3))
        q[:5] *= 1e-5  # series branch
        q[5] = 0.0
        p, J = kin.points_and_jacobian(q)
        assert np.allclose(p, ROD3.points(q, layout.s_array, layout.p_array), atol=TIGHT)
        assert np.allclose(kin.points(q), p, atol=TIGHT)
        J0 = ROD3.points_jacobian(q, layout.s_array, layout.p_array)
        assert np.allclose(J, J0, atol=ROUND_OFF)


# ----------------------------------------------------------------------------- eq. (6)
def test_eq6_recovers_constant_strain_through_frames(rng):
    L = 0.05
    q_true = rng.uniform(-30, 30, (25, 3))
    C = _random_pose(rng, 0.05)  # Base body -> rod base frame
    D = _random_pose(rng, 0.01)  # Tip body -> rod tip frame
    g_base = np.stack([_random_pose(rng) for _ in range(25)])
    g_tip_frame = g_base @ C @ exp_se3(screw_strain(q_true) * L)
    g_tip = g_tip_frame @ inverse_se3(D)
    frame = gt.BaseFrame(C, D, 1, 0.0, "tip")
    q = gt.strains_from_tip(g_base, g_tip, L, frame)
    assert q.shape == (25, 1, 3)
    assert np.allclose(q[:, 0], q_true, atol=CLOSE)
    # occluded frames stay NaN
    g_tip[3] = np.nan
    assert np.isnan(gt.strains_from_tip(g_base, g_tip, L, frame)[3]).all()


def test_base_frame_from_tip_in_the_straight_pose(rng):
    L = 0.05
    C = _random_pose(rng, 0.05)
    g_base = np.stack([_random_pose(rng) for _ in range(30)])
    straight = exp_se3(np.array([0, 0, 0, L, 0, 0.0]))
    g_tip = g_base @ C @ straight
    g_tip[4] = np.nan
    frame = gt.base_frame_from_tip(g_base, g_tip, L)
    assert frame.n_frames == 29
    assert np.allclose(frame.base_to_rod, C, atol=CLOSE)
    q = gt.strains_from_tip(g_base, g_tip, L, frame)
    assert np.allclose(q[np.isfinite(q[:, 0, 0])], 0.0, atol=1e-7)


def test_base_frame_from_markers_kabsch(rng):
    C = _random_pose(rng, 0.05)
    P = ROD3.points(np.zeros((3, 3)), SPREAD.s_array, SPREAD.p_array)
    g_base = np.stack([_random_pose(rng) for _ in range(20)])
    g = g_base @ C
    x = np.einsum("kab,mb->kma", g[:, :3, :3], P) + g[:, None, :3, 3]
    x[2, 1] = np.nan
    frame = gt.base_frame_from_markers(g_base, x, ROD3, SPREAD)
    assert np.allclose(frame.base_to_rod, C, atol=CLOSE)
    assert frame.residual_m < 1e-9
    y = gt.markers_in_rod_frame(g_base, x, frame)
    assert np.allclose(y[0], P, atol=CLOSE) and np.isnan(y[2, 1]).all()


# ----------------------------------------------------------------------------- eq. (7)
def test_eq7_noise_free_recovers_strains(take3):
    q, y, _ = take3
    fit = gt.fit_strains(y, ROD3, SPREAD)
    assert fit.counts["ok"] == len(q)
    assert np.max(np.abs(fit.q - q)) < 1e-8
    assert np.nanmax(fit.residual) < 1e-10


def test_eq7_noise_degrades_gracefully_and_meets_the_cramer_rao_bound(take3):
    q, y, noise = take3
    fit = gt.fit_strains(y + noise, ROD3, SPREAD)
    assert fit.counts["ok"] == len(q)
    rms = np.sqrt(np.mean((fit.q - q) ** 2, axis=0))  # (3 segments, 3 axes)
    bound = np.sqrt(np.mean(fit.crb_std(NOISE) ** 2, axis=0))
    assert np.all(np.abs(rms / bound - 1.0) < 0.10), rms / bound
    # the marker residuals are of the size of the noise
    assert 0.5 * NOISE < np.sqrt(np.nanmean(fit.residual**2)) < 2.0 * NOISE
    # the bound from the fit equals the one from marker_conditioning
    _, crb = marker_conditioning(ROD3, SPREAD, fit.q[:20], NOISE)
    assert np.allclose(crb, fit.crb_std(NOISE)[:20], rtol=1e-3)
    # half the noise, about half the error
    fit2 = gt.fit_strains(y + 0.5 * noise, ROD3, SPREAD)
    rms2 = np.sqrt(np.mean((fit2.q - q) ** 2, axis=0))
    assert np.allclose(rms2 / rms, 0.5, atol=0.05)


def _scipy_fit(y, x0, layout=SPREAD):
    ok = np.all(np.isfinite(y), axis=1)

    def fun(x):
        return (ROD3.points(x.reshape(3, 3), layout.s_array, layout.p_array) - y)[ok].ravel()

    def jac(x):
        J = ROD3.points_jacobian(x.reshape(3, 3), layout.s_array, layout.p_array)
        return J[ok].reshape(-1, 9)

    r = least_squares(fun, x0.ravel(), jac=jac, method="lm", xtol=1e-15, ftol=1e-15, gtol=1e-15)
    return r.x.reshape(3, 3), 2.0 * r.cost


def test_batched_fit_equals_per_frame_scipy(take3):
    q, y, noise = take3
    ym = y + noise
    fit = gt.fit_strains(ym, ROD3, SPREAD)
    rng = np.random.default_rng(3)
    for k in rng.choice(np.arange(1, len(q)), 12, replace=False):
        qs, cs = _scipy_fit(ym[k], fit.q[k - 1])
        assert fit.cost[k] == pytest.approx(cs, rel=1e-6)
        assert np.allclose(fit.q[k], qs, atol=1e-5)


def test_missing_markers(take3):
    q, y, noise = take3
    ym = (y + noise).copy()
    ym[100:150, 2] = np.nan  # one marker gone: 12 equations for 9 strains, still determined
    ym[200:210, 1:4] = np.nan  # three gone: 6 equations, undetermined
    fit = gt.fit_strains(ym, ROD3, SPREAD)
    assert fit.counts["too_few_markers"] == 10
    assert fit.counts["frames_with_missing_markers"] == 60
    assert np.all(fit.status[200:210] == FIT_TOO_FEW_MARKERS)
    assert np.isnan(fit.q[200:210]).all() and np.isnan(fit.residual[200:210]).all()
    assert np.all(fit.status[100:150] == FIT_OK)
    assert np.isnan(fit.residual[100:150, 2]).all()
    err = np.abs(fit.q[100:150] - q[100:150])
    assert np.all(np.isfinite(err)) and np.median(err) < 1.0
    # the frame after the gap is fitted from the last fitted one and agrees with scipy
    _, cs = _scipy_fit(ym[210], fit.q[199])
    assert fit.cost[210] == pytest.approx(cs, rel=1e-6)
    # with a marker missing the bound is larger
    assert np.all(fit.crb_unit[100:150].mean(axis=0) > fit.crb_unit[300:350].mean(axis=0))


def test_centreline_layout_is_ill_conditioned_near_straight(take3):
    q = take3[0][:80] * 1e-4  # near the straight reference pose
    lay = MARKER_LAYOUTS["centreline"]
    y = ROD3.points(q, lay.s_array, lay.p_array)
    fit = gt.fit_strains(y, ROD3, lay)
    assert fit.counts["ill_conditioned"] == len(q)
    assert np.isnan(fit.q).all()


def test_fit_input_checks():
    with pytest.raises(InputError, match="markers"):
        gt.fit_strains(np.zeros((10, 4, 3)), ROD3, SPREAD)
    with pytest.raises(InputError, match=r"bound \(rad/m\): expected a number"):
        gt.fit_strains(np.zeros((10, 5, 3)), ROD3, SPREAD, bound=[1.0, 2.0])
    with pytest.raises(InputError, match="expected positive values"):
        gt.fit_strains(np.zeros((10, 5, 3)), ROD3, SPREAD, bound=-1.0)


def test_bounded_fit_inside_equals_unbounded_and_flags_the_bound(take3):
    q, y, noise = take3
    ym = y + noise
    free = gt.fit_strains(ym, ROD3, SPREAD)
    b = 8.0  # the take's strains reach about 10 rad/m: some frames need more
    fit = gt.fit_strains(ym, ROD3, SPREAD, bound=b)
    outside = np.any(np.abs(free.q.reshape(len(q), -1)) > b, axis=1)
    assert 0.05 < outside.mean() < 0.95
    # where the unbounded optimum lies inside the box, the bounded fit finds it
    inside = ~outside & (fit.status == FIT_OK)
    assert inside.sum() > 0.9 * (~outside).sum()
    assert np.allclose(fit.q[inside], free.q[inside], atol=1e-6)
    # where it lies outside, the box's optimum is on its surface: flagged, no strain
    assert np.all(fit.status[outside] == FIT_AT_BOUND)
    assert np.isnan(fit.q[outside]).all() and np.isnan(fit.cost[outside]).all()
    assert fit.counts["at_bound"] == int(outside.sum())
    # the box's optimum is the one of scipy's bounded trust-region fit
    k = int(np.flatnonzero(outside)[len(np.flatnonzero(outside)) // 2])
    r = least_squares(
        lambda x: (ROD3.points(x.reshape(3, 3), SPREAD.s_array, SPREAD.p_array) - ym[k]).ravel(),
        np.clip(free.q[k].ravel(), -b, b),
        bounds=(-b, b),
        method="trf",
        xtol=1e-14,
        ftol=1e-14,
        gtol=1e-14,
    )
    assert np.isclose(np.abs(r.x).max(), b)
    # per-segment bounds: a loose bound on the segments that need it changes nothing
    per = np.full((3, 3), 50.0)
    fit2 = gt.fit_strains(ym, ROD3, SPREAD, bound=per)
    assert fit2.counts["at_bound"] == 0
    assert np.allclose(fit2.q, free.q, atol=1e-6)


def test_eq7_has_curled_minima_beyond_the_default_bound():
    """Why the fit is bounded: with two markers on the distal segment ("spread") eq. (7)
    has local minima where that segment curls through more than a turn. Started there,
    the unbounded fit stays; inside the default bound (half a turn, pi / L) it cannot."""
    y = ROD3.points(np.zeros((1, 3, 3)), SPREAD.s_array, SPREAD.p_array)
    q0 = np.zeros((3, 3))
    q0[2] = [-180.0, -39.0, 107.0]
    free = gt.fit_strains(y, ROD3, SPREAD, q0=q0)
    assert free.status[0] == FIT_OK
    assert np.abs(free.q[0, 2]).max() > 2 * np.pi / 0.08  # a local minimum, curled
    assert free.cost[0] > 1e-6  # m^2: not the straight rod (cost 0)
    bound = Manipulator.three_segment(markers="spread").strain_bound
    assert np.allclose(bound, np.pi / 0.08)
    fit = gt.fit_strains(y, ROD3, SPREAD, q0=np.clip(q0, -bound, bound), bound=bound)
    assert fit.status[0] in (FIT_OK, FIT_AT_BOUND)
    if fit.status[0] == FIT_OK:
        assert np.abs(fit.q[0]).max() < np.pi / 0.08


# ----------------------------------------------------------------------------- conditioning
def test_conditioning_table_ranks_layouts():
    tab = gt.conditioning_table(n_samples=40)
    assert set(tab["layout"]) == set(MARKER_LAYOUTS)
    assert len(tab) == len(MARKER_LAYOUTS) * 9
    crb = tab.set_index(["layout", "segment", "axis"])["crb_std_median_rad_per_m"]
    by = tab.groupby("layout")
    smin = by["sigma_min_median_m_per_rad_per_m"].first()
    posed = by["well_posed"].first()
    assert posed["spread"] and posed["tip-weighted"] and not posed["centreline"]
    # the default puts three markers on the distal segment: a larger smallest singular
    # value and a tighter bound there than "spread"
    assert smin["tip-weighted"] > smin["spread"]
    assert (crb["tip-weighted"].xs(3, level="segment") < crb["spread"].xs(3, level="segment")).all()
    assert smin["tip-crowded"] < smin["spread"]
    straight = by["sigma_min_straight_m_per_rad_per_m"].first()
    # singular at the straight pose: torsion of the centreline, and the torsions of
    # segments 1 and 2 when all markers sit on segment 3
    assert max(straight["centreline"], straight["tip-crowded"]) < 1e-9 < straight["spread"]
    assert not posed["tip-crowded"]
    crb0 = tab.set_index(["layout", "segment", "axis"])["crb_std_straight_rad_per_m"]
    assert np.isinf(crb0["centreline"].xs("torsion", level="axis")).all()
    assert (crb["tip-crowded"] > crb["spread"]).mean() > 0.8
    # sigma_min agrees with a plain SVD of Rod.points_jacobian
    q = np.random.default_rng(0).uniform(-10, 10, (40, 3, 3))
    J = ROD3.points_jacobian(q, SPREAD.s_array, SPREAD.p_array).reshape(40, 15, 9)
    sv = np.linalg.svd(J, compute_uv=False)[:, -1]
    assert smin["spread"] == pytest.approx(np.median(sv), rel=CLOSE)


# ----------------------------------------------------------------------------- clocks
def _smooth_path(rng, t_end, dt=0.01):
    t = np.arange(0.0, t_end, dt)
    z = rng.standard_normal((t.size, 3))
    from scipy.ndimage import gaussian_filter1d

    z = gaussian_filter1d(z, 0.15 / dt, axis=0)
    z *= 0.05 / z.std()
    bursts = 0.5 + 0.5 * np.tanh(3 * np.sin(2 * np.pi * t / 23.0 + rng.uniform(0, 6)))
    z = np.cumsum(np.diff(z, axis=0, prepend=z[:1]) * bursts[:, None], axis=0)
    return t, z


def test_clock_map_recovers_offset_and_drift():
    rng = np.random.default_rng(11)
    offset, drift = -997.0, 6e-5  # board clock starts near 1000 s, mocap near 3 s
    t_board = 1000.0 + np.arange(0, 600 * 90) / 90.0
    t_path, path = _smooth_path(rng, 615.0, dt=0.005)
    t_true = offset + (1 + drift) * t_board

    def pos(t):
        return np.stack([np.interp(t, t_path, path[:, a]) for a in range(3)], axis=-1)

    A = rng.standard_normal((2, 3, 3))
    p_s = pos(t_true)
    B = 1e-3 * np.tanh(np.einsum("sij,nj->nsi", A, p_s) / 0.2) + 1e-6 * rng.standard_normal(
        (t_board.size, 2, 3)
    )
    t_mocap = np.arange(0, 610 * 100) / 100.0
    markers = pos(t_mocap)[:, None, :] + 2e-4 * rng.standard_normal((t_mocap.size, 1, 3))
    markers[5000:5100] = np.nan  # an occlusion
    cm = gt.estimate_clock_map(t_board, B, t_mocap, markers)
    # window lags scatter by about 10-20 ms (the field is a nonlinear function of the pose
    # and the marker speed is noisy); the fitted line is better than that
    assert abs(cm.drift - drift) < 2e-5
    assert np.max(np.abs(cm.to_mocap(t_board) - t_true)) < 8e-3
    assert np.allclose(cm.to_board(cm.to_mocap(t_board)), t_board)
    assert cm.lags.shape[1] == 3 and len(cm.lags) >= 5


def test_resample_never_bridges_gaps():
    t = np.arange(0.0, 2.0, 0.01)
    v = np.stack([3.0 * t + 1.0, -t], axis=1)[:, None, :]  # (n, 1, 2), linear
    v[50:55] = np.nan
    t_src = np.delete(t, [120, 121, 122])  # dropped frames
    v_src = np.delete(v, [120, 121, 122], axis=0)
    tt = np.linspace(-0.1, 2.1, 500)
    out, n_missing = gt.resample(tt, t_src, v_src)
    ok = np.isfinite(out[:, 0, 0])
    assert np.allclose(out[ok, 0, 0], 3.0 * tt[ok] + 1.0, atol=ROUND_OFF)
    assert not ok[(tt < 0) | (tt > t_src[-1])].any()
    assert not ok[(tt > 0.49) & (tt < 0.55)].any()
    assert not ok[(tt > 1.195) & (tt < 1.225)].any()
    assert n_missing == int((~ok).sum()) > 0


def test_training_table_and_parquet_round_trip(tmp_path):
    rng = np.random.default_rng(2)
    n = 50
    B = rng.normal(0, 1e-3, (n, 3, 3))
    q = rng.normal(0, 5, (n, 3, 3))
    q[7] = np.nan
    st = np.zeros((n, 3), dtype=np.uint8)
    st[9, 1] = 0x10
    tab = gt.training_table(np.arange(n) / 90, B, q, seq=np.arange(n), sensor_status=st)
    assert [c for c in tab.columns if c.startswith("B")][:3] == ["B1_x", "B1_y", "B1_z"]
    assert "q3_3" in tab.columns and tab["q2_1"].iloc[3] == q[3, 1, 0]
    assert not tab["valid"].iloc[7] and not tab["valid"].iloc[9] and tab["valid"].sum() == n - 2
    p = tmp_path / "t.parquet"
    tab.to_parquet(p, index=False)
    pd.testing.assert_frame_equal(pd.read_parquet(p), tab)


def test_eq7_converges_with_model_error():
    """Markers from a rod whose strain varies along each segment (six stretches, not
    three): the residual stays far above the noise, yet every frame converges (relative
    tests) to the per-frame optimum of scipy, started from the previous frame."""
    rng = np.random.default_rng(11)
    q3 = synthetic_strains(300, 3, rng)
    q6 = np.repeat(q3, 2, axis=1) + 0.8 * synthetic_strains(300, 6, rng)
    fine = Rod((0.04,) * 6)
    y = fine.points(q6, SPREAD.s_array, SPREAD.p_array) + NOISE * rng.standard_normal((300, 5, 3))
    fit = gt.fit_strains(y, ROD3, SPREAD)
    assert fit.counts["ok"] == 300
    assert np.sqrt(np.nanmean(fit.residual**2)) > 5 * NOISE  # model error dominates
    for k in rng.choice(np.arange(1, 300), 8, replace=False):
        _, cs = _scipy_fit(y[k], fit.q[k - 1])
        assert fit.cost[k] <= cs * (1 + 1e-6)
