"""Calibration of a pair's fabrication and of a rig, and the Earth's field turning with the
sensor."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")

import numpy as np
import pytest

from hallnb.errors import InputError
from hallnb.kernels.lie import exp_so3
from hallnb.kernels.rod import Rod
from hallnb.learn.calibration import (
    calibrate,
    calibrate_pairs,
    calibrate_rig,
    calibration_table,
    calibration_tables,
    nominal_layouts,
    sensor_arcs,
)
from hallnb.learn.field_model import (
    PARAM_NAMES,
    measurement_sigma,
)
from hallnb.learn.inversion import invert, invert_pairs
from hallnb.physics.magnetics import (
    EARTH_FIELD_WORLD,
    RIG_LAYOUT,
    earth_field_in_sensor,
    field_at_sensor,
)
from tests.conftest import ROUND_OFF
from tests.learn.fabrication import (
    N_SIGMA,
    RATE_HZ,
    SETTINGS,
    measured,
    perturbed_layout,
    smooth_take,
)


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
    from hallnb.kernels.manipulator import Manipulator
    from hallnb.kernels.placement import MagnetPlacement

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
