"""The fast kinematics of hallnb.kernels.lanes against the reference Rod, and the shared
coefficients of the exponential against their closed forms in 100-digit arithmetic."""

from __future__ import annotations

import mpmath
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from hallnb.kernels.lanes import FrameKinematics, MarkerKinematics
from hallnb.kernels.lie import SERIES_ANGLE, _rodrigues_coefficients
from hallnb.kernels.manipulator import MARKER_LAYOUTS, Manipulator, MarkerLayout
from hallnb.kernels.rod import Rod
from tests.conftest import FD_TOL, MACHINE

#: Positions (m) and Jacobians (m per rad/m) of the fast twins equal the reference's to
#: this, absolute: rounding of a few operations on numbers of order 0.1.
EQUAL = 1e-12

ROD3 = Rod((0.08, 0.08, 0.08))
#: One marker per segment and one at its base, on and off the axis, in no order.
MIXED = MarkerLayout(
    ("a", "b", "c", "d", "e", "f"),
    (0.24, 0.0, 0.08, 0.1, 0.03, 0.16),
    (
        (0.0, 0.01, 0.0),
        (0.0, 0.0, 0.012),
        (0.0, 0.0, 0.0),
        (0.002, -0.01, 0.004),
        (0, 0, 0),
        (0.0, 0.0, -0.012),
    ),
)
LAYOUTS = {**MARKER_LAYOUTS, "mixed": MIXED}


def strains(rng: np.random.Generator, n_segments: int, lengths=(0.08,)) -> np.ndarray:
    """Strains ``(K, N, 3)`` rad/m: uniform over Table I, and the special cases of the
    kernels (zero, tiny, pure torsion, pure bending, angles about the series threshold)."""
    q = rng.uniform(-30, 30, size=(60, n_segments, 3))
    q[0] = 0.0
    q[1] = 1e-9
    q[2, :, 1:] = 0.0  # pure torsion
    q[3, :, 0] = 0.0  # pure bending
    q[4:10] *= 1e-5
    # segment angle |q| L about SERIES_ANGLE, on both sides of it
    L = np.asarray(lengths, dtype=float)[:, None]
    u = q[10:30] / np.linalg.norm(q[10:30], axis=-1, keepdims=True)
    angle = SERIES_ANGLE * (1.0 + np.linspace(-0.05, 0.05, 20))[:, None, None]
    q[10:30] = u * angle / L
    return q


# ----------------------------------------------------------------------------- coefficients
def _mp_coefficients(t: float) -> list[float]:
    mpmath.mp.dps = 100
    t = mpmath.mpf(t)
    s, c = mpmath.sin(t), mpmath.cos(t)
    exact = [s / t, (1 - c) / t**2, (t - s) / t**3, (t * s - 2 + 2 * c) / t**4]
    return [float(x) for x in [*exact, (3 * s - 2 * t - t * c) / t**5]]


ANGLES = [1e-12, 1e-6, 1e-3, 1e-2, 0.05, 0.0999, 0.099999, 0.1, 0.100001, 0.1001, 0.15]
ANGLES += [0.2, 0.5, 1.0, 2.0, 3.0, np.pi]


@pytest.mark.parametrize("t", ANGLES)
def test_coefficients_equal_the_closed_forms(t):
    got = [float(c[0]) for c in _rodrigues_coefficients(np.array([t * t]), derivatives=True)]
    want = _mp_coefficients(t)
    rel = [abs(g - w) / abs(w) for g, w in zip(got, want)]
    # the series below SERIES_ANGLE are exact to rounding; the closed forms above it lose
    # eps / t^2 (sinc, a, b) and eps / t^4 (their derivatives) to cancellation
    assert max(rel[:3]) < (1e-15 if t < SERIES_ANGLE else 5e-14), rel
    assert max(rel[3:]) < (1e-14 if t < SERIES_ANGLE else 5e-10), rel


def test_coefficients_at_zero_and_batch_shapes(rng):
    zero = [float(c) for c in _rodrigues_coefficients(np.zeros(()), derivatives=True)]
    assert zero == [1.0, 0.5, 1 / 6, -1 / 12, -1 / 60]
    t2 = rng.uniform(0, 0.05, size=(4, 5)) ** 2
    out = _rodrigues_coefficients(t2)
    assert len(out) == 3 and all(c.shape == (4, 5) for c in out)
    loop = np.array([[_rodrigues_coefficients(v)[1] for v in row] for row in t2])
    assert np.array_equal(out[1], loop)


# ----------------------------------------------------------------------------- markers, eq. (7)
@pytest.mark.parametrize("name", sorted(LAYOUTS))
def test_marker_kinematics_equal_the_rod(name, rng):
    layout = LAYOUTS[name]
    q = strains(rng, 3, ROD3.lengths)
    kin = MarkerKinematics(ROD3, layout)
    p, J = kin.points_and_jacobian(q)
    want = ROD3.points(q, layout.s_array, layout.p_array)
    assert p.shape == want.shape == (len(q), len(layout), 3)
    np.testing.assert_allclose(p, want, rtol=0, atol=EQUAL)
    np.testing.assert_array_equal(kin.points(q), p)
    J_rod = ROD3.points_jacobian(q, layout.s_array, layout.p_array)
    assert J.shape == J_rod.shape == (len(q), len(layout), 3, 9)
    np.testing.assert_allclose(J, J_rod, rtol=0, atol=EQUAL)


@pytest.mark.parametrize("lengths", [(0.05,), (0.08, 0.05), (0.06, 0.08, 0.07, 0.05)])
def test_marker_kinematics_jacobian_against_finite_differences(lengths, rng):
    rod = Rod(lengths)
    layout = MarkerLayout.rings(np.linspace(0.2, 1.0, 5) * rod.total_length, radius=0.01)
    q = strains(rng, rod.n_segments, lengths)[::3]
    kin = MarkerKinematics(rod, layout)
    _, J = kin.points_and_jacobian(q)
    h = 1e-6
    fd = np.empty_like(J)
    for k in range(3 * rod.n_segments):
        d = np.zeros(3 * rod.n_segments)
        d[k] = h
        d = d.reshape(rod.n_segments, 3)
        fd[..., k] = (
            rod.points(q + d, layout.s_array, layout.p_array)
            - rod.points(q - d, layout.s_array, layout.p_array)
        ) / (2 * h)
    np.testing.assert_allclose(J, fd, rtol=0, atol=FD_TOL * 1e-2)


def test_marker_kinematics_batch_equals_loop(rng):
    kin = MarkerKinematics(ROD3, MIXED)
    q = strains(rng, 3, ROD3.lengths)[:12]
    p, J = kin.points_and_jacobian(q)
    for k in range(len(q)):
        pk, Jk = kin.points_and_jacobian(q[k : k + 1])
        np.testing.assert_allclose(pk[0], p[k], rtol=0, atol=MACHINE)
        np.testing.assert_allclose(Jk[0], J[k], rtol=0, atol=MACHINE)


# ----------------------------------------------------------------------------- live points
@pytest.mark.parametrize(
    "man", [Manipulator.one_segment(), Manipulator.three_segment()], ids=["one", "three"]
)
def test_frame_kinematics_equal_the_rod(man, rng):
    rod = man.rod
    q = strains(rng, rod.n_segments, rod.lengths)
    s = np.linspace(0, rod.total_length, 23)
    p = np.zeros((23, 3))
    if man.markers is not None:
        s = np.concatenate([s, man.markers.s_array])
        p = np.concatenate([p, man.markers.p_array])
    else:  # an off-axis point on the single segment
        s = np.append(s, 0.03)
        p = np.concatenate([p, [[0.0, 0.004, -0.009]]])
    want = rod.points(q, s, p)
    fk = FrameKinematics(rod, s, p)
    np.testing.assert_allclose(fk.positions(q), want, rtol=0, atol=EQUAL)
    frames = np.stack([fk.positions_frame(x) for x in q])
    np.testing.assert_allclose(frames, want, rtol=0, atol=EQUAL)
    # leading batch axes
    np.testing.assert_allclose(
        fk.positions(q.reshape(6, 10, *q.shape[1:])), want.reshape(6, 10, -1, 3), rtol=0, atol=EQUAL
    )
    # evenly spaced points only (a backbone: sines by rotation), and a shuffled order
    s_bb = np.linspace(0, rod.total_length, 41)
    np.testing.assert_allclose(
        FrameKinematics(rod, s_bb).positions(q), rod.backbone(q, 41), rtol=0, atol=EQUAL
    )
    order = rng.permutation(s.size)
    shuffled = FrameKinematics(rod, s[order], p[order])
    np.testing.assert_allclose(shuffled.positions(q), want[:, order], rtol=0, atol=EQUAL)
    np.testing.assert_allclose(shuffled.positions_frame(q[7]), want[7, order], rtol=0, atol=EQUAL)


def test_frame_kinematics_equal_the_marker_kinematics(rng):
    q = strains(rng, 3, ROD3.lengths)
    for layout in LAYOUTS.values():
        fk = FrameKinematics(ROD3, layout.s_array, layout.p_array)
        mk = MarkerKinematics(ROD3, layout)
        np.testing.assert_allclose(fk.positions(q), mk.points(q), rtol=0, atol=EQUAL)


# ----------------------------------------------------------------------------- eq. (4) frames
def test_segment_base_rotations_compose_the_segments(rng):
    """Rod's base frames against eq. (4) written with scipy's rotations (an independent
    oracle): ``R_i = exp(L_0 q_0^) ... exp(L_{i-1} q_{i-1}^)``."""
    lengths = (0.08, 0.05, 0.07)
    q = strains(rng, 3, lengths)
    R = Rod(lengths).segment_base_poses(q)[..., :3, :3]
    want = np.broadcast_to(np.eye(3), (len(q), 3, 3))
    for i, L in enumerate(lengths):
        np.testing.assert_allclose(R[:, i], want, rtol=0, atol=EQUAL)
        want = want @ Rotation.from_rotvec(L * q[:, i]).as_matrix()
