"""PCAS rod kinematics: closed forms, round trips, Jacobian vs finite differences."""

from __future__ import annotations

import numpy as np
import pytest

from hallnb import InputError
from hallnb.kernels.lie import exp_se3, inverse_se3
from hallnb.kernels.rod import Rod, screw_strain, strain_from_relative_pose
from tests.conftest import CLOSE, FD_TOL, MACHINE, TIGHT


def test_zero_strain_is_straight():
    rod = Rod((0.08, 0.08, 0.08))
    pts = rod.backbone(np.zeros((3, 3)), n_points=25)
    assert np.allclose(pts[:, 1:], 0, atol=TIGHT)
    assert np.allclose(pts[:, 0], np.linspace(0, 0.24, 25), atol=TIGHT)
    tip = np.eye(4)
    tip[0, 3] = 0.24
    assert np.allclose(rod.tip_pose(np.zeros((3, 3))), tip, atol=TIGHT)


@pytest.mark.parametrize("k", [-30.0, -1e-7, 1e-3, 5.0, 30.0])
def test_pure_bending_about_z_is_a_circular_arc(k):
    L = 0.05
    rod = Rod((L,))
    p = rod.tip_pose(np.array([[0.0, 0.0, k]]))[:3, 3]
    # 1 - cos x written as 2 sin^2(x / 2) so the reference itself does not cancel
    assert np.allclose(p, [np.sin(k * L) / k, 2 * np.sin(k * L / 2) ** 2 / k, 0.0], atol=TIGHT)
    # and every backbone point lies on the circle of radius 1/k centred at (0, 1/k)
    pts = rod.backbone(np.array([[0.0, 0.0, k]]), 11)
    r = np.hypot(pts[:, 0], pts[:, 1] - 1 / k)
    assert np.allclose(r, abs(1 / k), rtol=CLOSE)


def test_pure_bending_about_y_bends_towards_minus_z():
    k, L = 10.0, 0.05
    p = Rod((L,)).tip_pose(np.array([[0.0, k, 0.0]]))[:3, 3]
    assert np.allclose(p, [np.sin(k * L) / k, 0.0, -(1 - np.cos(k * L)) / k], atol=TIGHT)


def test_pure_torsion_keeps_the_backbone_straight():
    rod = Rod((0.08, 0.08))
    q = np.array([[20.0, 0, 0], [-10.0, 0, 0]])
    pts = rod.backbone(q, 30)
    assert np.allclose(pts[:, 1:], 0, atol=TIGHT)
    tip = rod.tip_pose(q)
    angle = (20.0 - 10.0) * 0.08
    c, s = np.cos(angle), np.sin(angle)
    assert np.allclose(tip[:3, :3], [[1, 0, 0], [0, c, -s], [0, s, c]], atol=TIGHT)


def test_equal_strains_equal_one_long_segment(rng):
    q = rng.uniform(-20, 20, size=(10, 3))
    three = Rod((0.08, 0.08, 0.08))
    one = Rod((0.24,))
    q3 = np.repeat(q[:, None, :], 3, axis=1)
    assert np.allclose(three.tip_pose(q3), one.tip_pose(q[:, None, :]), atol=TIGHT)
    s = np.linspace(0, 0.24, 17)
    assert np.allclose(three.poses(q3, s), one.poses(q[:, None, :], s), atol=TIGHT)


def test_poses_at_segment_ends_match_recursion(rng):
    rod = Rod((0.03, 0.05, 0.02))
    q = rng.uniform(-30, 30, size=(4, 3, 3))
    ends = rod.segment_end_poses(q)
    s_ends = np.cumsum(rod.lengths)
    assert np.allclose(rod.poses(q, s_ends), ends, atol=TIGHT)
    # eq. (4) by hand
    g = np.eye(4)
    for i, L in enumerate(rod.lengths):
        g = g @ exp_se3(screw_strain(q[0, i]) * L)
        assert np.allclose(ends[0, i], g, atol=TIGHT)


def test_eq6_recovers_constant_strain(rng):
    L = 0.05
    q = rng.uniform(-30, 30, size=(200, 3))
    rod = Rod((L,))
    g_tip = rod.tip_pose(q[:, None, :])
    assert np.allclose(strain_from_relative_pose(g_tip, L), q, atol=CLOSE)
    # relative pose of a middle segment in a longer rod
    rod3 = Rod((0.08,) * 3)
    q3 = rng.uniform(-10, 10, size=(50, 3, 3))
    ends = rod3.segment_end_poses(q3)
    g_rel = inverse_se3(ends[:, 0]) @ ends[:, 1]
    assert np.allclose(strain_from_relative_pose(g_rel, 0.08), q3[:, 1], atol=CLOSE)


def test_points_batch_equals_loop(rng):
    rod = Rod((0.08,) * 3)
    q = rng.uniform(-15, 15, size=(6, 3, 3))
    s = np.array([0.05, 0.1, 0.16, 0.2, 0.24])
    p_local = rng.normal(scale=0.01, size=(5, 3))
    batch = rod.points(q, s, p_local)
    loop = np.stack([rod.points(qi, s, p_local) for qi in q])
    assert np.array_equal(batch, loop)
    J = rod.points_jacobian(q, s, p_local)
    loopJ = np.stack([rod.points_jacobian(qi, s, p_local) for qi in q])
    assert np.allclose(J, loopJ, atol=MACHINE)


@pytest.mark.parametrize("scale", [0.0, 1e-3, 5.0, 30.0])
def test_points_jacobian_against_finite_differences(scale, rng):
    rod = Rod((0.08, 0.06, 0.08))
    q = rng.uniform(-1, 1, size=(3, 3)) * scale
    s = np.array([0.0, 0.02, 0.08, 0.1, 0.14, 0.2, 0.22])
    p_local = rng.normal(scale=0.012, size=(len(s), 3))
    J = rod.points_jacobian(q, s, p_local)
    h = 1e-6
    fd = np.zeros_like(J)
    for j in range(9):
        dq = np.zeros(9)
        dq[j] = h
        dq = dq.reshape(3, 3)
        fd[..., j] = (rod.points(q + dq, s, p_local) - rod.points(q - dq, s, p_local)) / (2 * h)
    assert np.allclose(J, fd, atol=FD_TOL * 1e-2, rtol=FD_TOL)
    # points on segment 0 do not depend on later segments
    assert np.all(J[:3, :, 3:] == 0)


@pytest.mark.parametrize(
    ("lengths", "match"),
    [((0.05, -0.01), "positive"), ((0.0,), "positive"), ((), "non-empty"), ((np.nan,), "positive")],
)
def test_bad_lengths(lengths, match):
    with pytest.raises(InputError, match=match):
        Rod(lengths)


def test_bad_q_messages():
    rod = Rod((0.08,) * 3)
    with pytest.raises(InputError, match=r"expected shape \(\.\.\., 3, 3\).*got \(2, 3\)"):
        rod.tip_pose(np.zeros((2, 3)))
    with pytest.raises(InputError, match=r"got \(3, 2\)"):
        rod.tip_pose(np.zeros((3, 2)))
    with pytest.raises(InputError, match="NaN"):
        rod.tip_pose(np.full((3, 3), np.nan))
    with pytest.raises(InputError, match=r"in \[0, 0.24\]"):
        rod.poses(np.zeros((3, 3)), [0.3])
    with pytest.raises(ValueError):  # InputError is a ValueError
        rod.points(np.zeros((3, 3)), [0.1, 0.2], np.zeros((3, 3)))


@pytest.mark.parametrize(
    "R", [np.zeros((3, 3)), np.diag([1.0, -1.0, 1.0]), np.full((3, 3), 1.0 / 3.0)]
)
def test_strain_from_relative_pose_refuses_non_rotations(R):
    g = np.eye(4)
    g[:3, :3] = R
    g[:3, 3] = [0.08, 0.0, 0.0]
    with pytest.raises(InputError, match=r"pose: expected .*orthonormal.*det \+1.*got 1 of 1"):
        strain_from_relative_pose(g, 0.08)
    with pytest.raises(InputError, match=r"pose: expected last row \(0, 0, 0, 1\)"):
        strain_from_relative_pose(np.zeros((4, 4)), 0.08)
