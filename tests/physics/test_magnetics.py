"""Physics checks of the magnet model: dipole far field, on-axis closed form, symmetry,
layout validation and the rig layout's field range."""

from __future__ import annotations

import numpy as np
import pytest

from hallnb.errors import InputError
from hallnb.kernels.lie import exp_se3, exp_so3
from hallnb.kernels.rod import screw_strain
from hallnb.physics import design
from hallnb.physics.magnetics import (
    EARTH_FIELD_WORLD,
    PAPER_LAYOUT,
    RIG_LAYOUT,
    Layout,
    earth_field_in_sensor,
    field_at_sensor,
    magnet_pose,
)
from hallnb.physics.mlx90393 import ANALOG_RANGE_T
from hallnb.physics.omega import omega
from tests.conftest import CLOSE, MACHINE, ROUND_OFF

DIPOLE_TOL = 0.01  # far field against the dipole: 1 %
CLOSED_FORM_TOL = CLOSE


def _dipole(J, volume, axis, r):
    """Field (T) of a point dipole of moment J V / mu0 along ``axis`` at offsets ``r``."""
    rn = np.linalg.norm(r, axis=-1, keepdims=True)
    u = r / rn
    return J * volume / (4 * np.pi * rn**3) * (3 * u * np.sum(u * axis, -1, keepdims=True) - axis)


@pytest.mark.parametrize("tilt_from", ["axis", "plane"])
def test_far_field_is_a_dipole(tilt_from, rng):
    lay = Layout(h=20e-3, d=120e-3, theta=np.deg2rad(35.0), tilt_from=tilt_from, tilt_azimuth=0.4)
    q = rng.uniform(-3, 3, size=(20, 3))
    B = field_at_sensor(lay, q)
    centre, R = magnet_pose(lay, exp_se3(screw_strain(q) * lay.d))
    vol = np.pi * (lay.magnet_diameter / 2) ** 2 * lay.magnet_height
    want = _dipole(lay.polarization, vol, R[..., :, 2], -centre)
    err = np.linalg.norm(B - want, axis=1) / np.linalg.norm(want, axis=1)
    assert err.max() < DIPOLE_TOL


def test_far_field_agrees_with_magpylib_dipole():
    from magpylib.func import dipole_field

    lay = Layout(h=0.0, d=0.15, theta=0.0)
    B = field_at_sensor(lay, np.zeros((1, 3)))
    vol = np.pi * 3e-3**2 * 2e-3
    m = np.array([[lay.polarization * vol / (4e-7 * np.pi), 0.0, 0.0]])
    want = dipole_field("B", observers=np.zeros((1, 3)) - [[0.15, 0, 0]], moments=m)
    assert np.linalg.norm(B - want) / np.linalg.norm(want) < DIPOLE_TOL


@pytest.mark.parametrize("d_mm", [2.5, 4.8, 10.0, 30.0])
def test_on_axis_field_matches_closed_form(d_mm):
    lay = Layout(h=0.0, d=d_mm * 1e-3, theta=0.0)  # magnet axis along the rod axis x
    B = field_at_sensor(lay, np.zeros(3))
    J, R, H, z = lay.polarization, lay.magnet_diameter / 2, lay.magnet_height, lay.d
    Bz = J / 2 * ((z + H / 2) / np.hypot(R, z + H / 2) - (z - H / 2) / np.hypot(R, z - H / 2))
    assert B[0] == pytest.approx(Bz, rel=CLOSED_FORM_TOL)
    assert abs(B[1]) < 1e-12 and abs(B[2]) < 1e-12


def test_coaxial_magnet_cannot_see_torsion():
    """theta = 0 and h = 0 (configurations (a)/(c) of Fig. 3): opposite torsions give the
    same field, so Omega over torsions is zero; the paper's tilted, offset magnet sees them."""
    q = np.zeros((21, 3))
    q[:, 0] = np.linspace(-30, 30, 21)
    coax = Layout(h=0.0, d=4.8e-3, theta=0.0)
    B = field_at_sensor(coax, q)
    assert np.allclose(B, B[::-1], rtol=0, atol=MACHINE)
    assert omega(B, q) < 1e-12
    assert omega(field_at_sensor(PAPER_LAYOUT, q), q) > 1e-6  # T per rad/m


def test_batch_equals_loop(rng):
    q = rng.uniform(-30, 30, size=(4, 5, 3))
    B = field_at_sensor(PAPER_LAYOUT, q)
    loop = np.array([[field_at_sensor(PAPER_LAYOUT, qq) for qq in row] for row in q])
    assert B.shape == (4, 5, 3)
    np.testing.assert_allclose(B, loop, rtol=ROUND_OFF, atol=0)


def test_sensor_mounting_rotates_the_reading(rng):
    rv = (0.02, -0.03, 0.05)
    q = rng.uniform(-30, 30, size=(10, 3))
    B = field_at_sensor(PAPER_LAYOUT, q)
    Bm = field_at_sensor(PAPER_LAYOUT.with_(sensor_rotvec=rv), q)
    np.testing.assert_allclose(Bm, B @ exp_so3(np.array(rv)), rtol=ROUND_OFF)


def test_earth_field_turns_with_the_sensor():
    R = exp_so3(np.array([0.0, 0.0, np.pi / 2]))
    Bs = earth_field_in_sensor(R)
    np.testing.assert_allclose(R @ Bs, EARTH_FIELD_WORLD, atol=1e-18)
    assert np.linalg.norm(Bs) == pytest.approx(np.linalg.norm(EARTH_FIELD_WORLD))


@pytest.mark.parametrize(
    "kw, match",
    [
        (dict(d=1.0e-3), "overlaps"),
        (dict(h=0.0, d=1.4e-3, theta=0.0), "overlaps"),
        (dict(theta=np.deg2rad(91.0)), r"\[0, 90\] deg"),
        (dict(theta=-0.1), r"\[0, 90\] deg"),
        (dict(magnet_diameter=-6e-3), "magnet_diameter"),
        (dict(magnet_height=0.0), "magnet_height"),
        (dict(h=-1e-3), "Layout.h"),
        (dict(polarization=-1.0), "polarization"),
        (dict(tilt_from="side"), "tilt_from"),
        (dict(d=float("nan")), "finite"),
    ],
)
def test_bad_layouts_raise(kw, match):
    with pytest.raises(InputError, match=match):
        PAPER_LAYOUT.with_(**kw)


def test_rig_layout_stays_in_the_sensor_range():
    """Every field component inside 50 mT over the whole strain cube, also at the corners
    of the fabrication tolerances (+-0.3 mm, +-3 deg, +-5 % strength)."""
    peak = design.worst_case_peak_field(RIG_LAYOUT, n_per_axis=7)
    assert peak < ANALOG_RANGE_T
    # and the paper's design, read literally, does not (SPEC section 3)
    assert design.field_range(PAPER_LAYOUT, n_per_axis=7)["peak_component_T"] > ANALOG_RANGE_T


def test_placement_maps_onto_the_field_model():
    """manipulator.json's magnet_layout (docs/data.md): centre at (d, h, 0) from the sensor
    at rest, polarization (cos t, sin t cos p, sin t sin p) in the cross-section frame."""
    from hallnb.kernels.placement import MagnetPlacement
    from hallnb.physics.magnetics import (
        RIG_LAYOUT,
        layout_from_placement,
        magnet_axis,
        magnet_pose,
        placement_from_layout,
    )

    p = MagnetPlacement(d_m=0.007, h_m=0.0025, theta_deg=65.0, azimuth_deg=20.0)
    lay = layout_from_placement(p)
    t, a = np.deg2rad(65.0), np.deg2rad(20.0)
    want = [np.cos(t), np.sin(t) * np.cos(a), np.sin(t) * np.sin(a)]
    np.testing.assert_allclose(magnet_axis(lay), want, atol=MACHINE)
    rest = exp_se3(screw_strain(np.zeros(3)) * lay.d)  # the straight rod
    centre, R = magnet_pose(lay, rest)
    np.testing.assert_allclose(centre, [0.007, 0.0025, 0.0], atol=MACHINE)
    np.testing.assert_allclose(R[:, 2], want, atol=ROUND_OFF)  # the cylinder's axis
    assert placement_from_layout(lay) == p
    assert layout_from_placement(placement_from_layout(RIG_LAYOUT)) == RIG_LAYOUT
    with pytest.raises(InputError, match="tilt_from='axis'"):
        placement_from_layout(RIG_LAYOUT.with_(tilt_from="plane"))
