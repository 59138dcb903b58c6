"""Piecewise Constant Angular Strain (PCAS) rod kinematics, batch-first.

A rod of ``N`` segments with lengths ``L_i``; segment ``i`` has the constant angular
strain ``q_i = (k1, k2, k3)`` (torsion about local x, bending about local y and z,
rad/m), so its screw strain is ``xi_i = [q_i; 1, 0, 0]`` (eq. (1) with
``Phi_xi = [I_3 0]^T`` and ``xi* = [0 0 0 1 0 0]^T``). Generalized coordinates have
shape ``(..., N, 3)``.

- eq. (2): ``g_i(X) = exp(X xi_i^)`` for ``X`` in ``[0, L_i]``;
- eq. (4): ``g_s,i(X) = g_s,i-1(L_i-1) g_i(X)``, the base frame being the clamped end;
- eq. (6): ``xi_1 = log(g_tr)^vee / L_1``, the strain of a segment from the pose of its
  tip relative to its base;
- eq. (7) needs marker positions ``p_i = g_s(s_i) p_i,l`` and their Jacobian with respect
  to ``q``, given here in closed form (:meth:`Rod.points_jacobian`).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from hallnb.errors import InputError
from hallnb.kernels.checks import as_batch, point_offsets, positive_lengths
from hallnb.kernels.lie import _hat_so3, exp_se3, log_se3, right_jacobian_se3

#: Linear strain of an inextensible, unsheared rod along its local +x axis (eq. (1)).
E_AXIAL = np.array([1.0, 0.0, 0.0])

#: Names of the three angular strains, in the order of ``q`` (SPEC section 2): torsion
#: about local x, bending about local y, bending about local z. Column and key names.
STRAIN_AXES: tuple[str, str, str] = ("torsion", "bending_y", "bending_z")

#: :data:`STRAIN_AXES` for display (tables, figure labels): ``"bending y"``.
STRAIN_AXIS_LABELS: tuple[str, ...] = tuple(a.replace("_", " ") for a in STRAIN_AXES)


def screw_strain(q: np.ndarray) -> np.ndarray:
    """Screw strain of angular strains, eq. (1).

    eq. (1) with the PCAS basis ``Phi_xi = [I_3, 0]^T`` and ``xi* = [0 0 0 1 0 0]^T``.

    Parameters
    ----------
    q : (..., 3) array
        Angular strains ``(k1, k2, k3)`` (rad/m).

    Returns
    -------
    (..., 6) array
        ``xi = [q; 1, 0, 0]`` (rad/m, then dimensionless).
    """
    q = np.asarray(q, dtype=float)
    return np.concatenate([q, np.broadcast_to(E_AXIAL, q.shape)], axis=-1)


def strain_from_relative_pose(g_rel: np.ndarray, length: float) -> np.ndarray:
    """Angular strain of a constant-strain segment from its tip pose, eq. (6).

    Parameters
    ----------
    g_rel : (..., 4, 4) array
        Pose of the segment's tip frame in its base frame (m).
    length : float
        Segment length ``L`` (m), > 0.

    Returns
    -------
    (..., 3) array
        ``(k1, k2, k3)`` in rad/m: the angular part of ``log(g_rel)^vee / L``. The linear
        part, which PCAS fixes to ``(1, 0, 0)``, is dropped; see
        :func:`strain_and_residual_from_relative_pose` to check it.
    """
    return strain_and_residual_from_relative_pose(g_rel, length)[0]


def strain_and_residual_from_relative_pose(
    g_rel: np.ndarray, length: float
) -> tuple[np.ndarray, np.ndarray]:
    """eq. (6) and the linear-strain residual ``|v / L - (1, 0, 0)|``.

    A large residual means the measured pose is not reachable by an inextensible,
    unsheared constant-strain segment of this length (wrong length, wrong frames, or
    marker error).

    Parameters
    ----------
    g_rel : (..., 4, 4) array
        Pose of the segment's tip frame in its base frame (m).
    length : float
        Segment length ``L`` (m), > 0.

    Returns
    -------
    q : (..., 3) array
        ``(k1, k2, k3)`` in rad/m, as :func:`strain_from_relative_pose`.
    residual : (...) array
        ``|v / L - (1, 0, 0)|``, dimensionless.
    """
    (L,) = positive_lengths([length], "length")
    xi = log_se3(g_rel) / L
    return xi[..., :3], np.linalg.norm(xi[..., 3:] - E_AXIAL, axis=-1)


@dataclass(frozen=True)
class Rod:
    """A PCAS rod of ``N`` segments, clamped at its base (eq. (4)).

    Parameters
    ----------
    lengths : sequence of float
        Segment lengths ``L_i`` in metres, each > 0.

    Raises
    ------
    InputError
        For an empty sequence or a length that is not positive and finite.

    Examples
    --------
    >>> rod = Rod((0.08, 0.08, 0.08))
    >>> rod.tip_pose(np.zeros((3, 3)))[:3, 3]
    array([0.24, 0.  , 0.  ])
    """

    lengths: tuple[float, ...]
    _cum: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "lengths", positive_lengths(self.lengths))
        object.__setattr__(self, "_cum", np.concatenate([[0.0], np.cumsum(self.lengths)]))

    # ------------------------------------------------------------------ basics
    @property
    def n_segments(self) -> int:
        """Number of PCAS segments ``N``."""
        return len(self.lengths)

    @property
    def total_length(self) -> float:
        """Length of the whole rod (m)."""
        return float(self._cum[-1])

    @property
    def segment_starts(self) -> np.ndarray:
        """Arc length of each segment's base, ``(N,)`` (m)."""
        return self._cum[:-1].copy()

    def check_q(self, q: object) -> np.ndarray:
        """Validate generalized coordinates.

        Parameters
        ----------
        q : (..., N, 3) array_like
            Strains of the ``N`` segments (rad/m).

        Returns
        -------
        (..., N, 3) array
            ``q`` as float64.

        Raises
        ------
        InputError
            For another shape or non-finite values.
        """
        arr = as_batch(q, (None, 3), "q (strains, rad/m)")
        if arr.shape[-2] != self.n_segments:
            raise InputError(
                f"q (strains, rad/m): expected shape (..., {self.n_segments}, 3) for a rod of "
                f"{self.n_segments} segments, got {arr.shape}"
            )
        return arr

    def _check_s(self, s: object) -> np.ndarray:
        arr = np.atleast_1d(as_batch(s, (), "arc lengths s (m)"))
        if arr.ndim != 1:
            raise InputError(f"arc lengths s (m): expected a 1-D array, got shape {arr.shape}")
        tol = 1e-12 * self.total_length
        if np.any(arr < -tol) or np.any(arr > self.total_length + tol):
            raise InputError(
                f"arc lengths s (m): expected values in [0, {self.total_length:g}], got "
                f"[{arr.min():g}, {arr.max():g}]"
            )
        return np.clip(arr, 0.0, self.total_length)

    def segment_of(self, s: object) -> tuple[np.ndarray, np.ndarray]:
        """The segment that holds each arc length, and the local arc length in it.

        Parameters
        ----------
        s : (M,) array
            Arc lengths from the base (m), in ``[0, total_length]``; a segment's end
            belongs to the next segment, the tip to the last.

        Returns
        -------
        idx : (M,) int array
            Segment index ``i``.
        X : (M,) array
            Local arc length ``X = s - sum_{j < i} L_j`` in ``[0, L_i]`` (m).
        """
        s = self._check_s(s)
        idx = np.clip(np.searchsorted(self._cum, s, side="right") - 1, 0, self.n_segments - 1)
        return idx, s - self._cum[idx]

    # ------------------------------------------------------------------ poses
    def segment_end_poses(self, q: object) -> np.ndarray:
        """Poses ``g_s,i(L_i)`` of every segment's end, eq. (2) and (4).

        Parameters
        ----------
        q : (..., N, 3) array
            Strains (rad/m).

        Returns
        -------
        (..., N, 4, 4) array
            Poses in the rod's base frame (m).
        """
        q = self.check_q(q)
        L = np.asarray(self.lengths)
        local = exp_se3(screw_strain(q) * L[:, None])  # (..., N, 4, 4), eq. (2)
        out = np.empty_like(local)
        acc = local[..., 0, :, :]
        out[..., 0, :, :] = acc
        for i in range(1, self.n_segments):  # recursion over segments, eq. (4)
            acc = acc @ local[..., i, :, :]
            out[..., i, :, :] = acc
        return out

    def segment_base_poses(self, q: object) -> np.ndarray:
        """Poses ``g_s,i-1(L_i-1)`` of every segment's base, eq. (4).

        The rotation part is ``exp(L_0 q_0^) ... exp(L_i-1 q_i-1^)``; the first is the
        identity.

        Parameters
        ----------
        q : (..., N, 3) array
            Strains (rad/m).

        Returns
        -------
        (..., N, 4, 4) array
            Poses in the rod's base frame (m).
        """
        ends = self.segment_end_poses(q)
        base = np.broadcast_to(np.eye(4), ends[..., :1, :, :].shape)
        return np.concatenate([base, ends[..., :-1, :, :]], axis=-3)

    def poses(self, q: object, s: object) -> np.ndarray:
        """Poses ``g_s(s)`` of cross-sections along the rod.

        eq. (4) with eq. (2) inside the segment that holds each ``s``.

        Parameters
        ----------
        q : (..., N, 3) array
            Strains (rad/m).
        s : (M,) array
            Arc lengths from the base (m), in ``[0, total_length]``.

        Returns
        -------
        (..., M, 4, 4) array
            Poses in the rod's base frame (m).
        """
        q = self.check_q(q)
        idx, X = self.segment_of(s)
        base = self.segment_base_poses(q)[..., idx, :, :]
        local = exp_se3(screw_strain(q[..., idx, :]) * X[:, None])
        return base @ local

    def tip_pose(self, q: object) -> np.ndarray:
        """Pose of the tip frame, eq. (4).

        Parameters
        ----------
        q : (..., N, 3) array
            Strains (rad/m).

        Returns
        -------
        (..., 4, 4) array
            Pose in the rod's base frame (m).
        """
        return self.segment_end_poses(q)[..., -1, :, :]

    def backbone(self, q: object, n_points: int = 50) -> np.ndarray:
        """Centreline points at evenly spaced arc lengths, base and tip included.

        Parameters
        ----------
        q : (..., N, 3) array
            Strains (rad/m).
        n_points : int
            Number of points.

        Returns
        -------
        (..., n_points, 3) array
            Positions in the rod's base frame (m).
        """
        s = np.linspace(0.0, self.total_length, int(n_points))
        return self.poses(q, s)[..., :3, 3]

    def points(self, q: object, s: object, p_local: object) -> np.ndarray:
        """Positions of points fixed in cross-sections, ``p_i = g_s(s_i) p_i,l`` (eq. (7)).

        Parameters
        ----------
        q : (..., N, 3) array
            Strains (rad/m).
        s : (M,) array
            Arc lengths of the cross-sections (m).
        p_local : (M, 3) array
            Position of each point in its cross-section's frame (m), ``p_i,l`` of eq. (7).

        Returns
        -------
        (..., M, 3) array
            Positions in the rod's base frame (m).
        """
        s = self._check_s(s)
        p_local = point_offsets(p_local, s.size)
        g = self.poses(q, s)
        return np.einsum("...mij,mj->...mi", g[..., :3, :3], p_local) + g[..., :3, 3]

    # ------------------------------------------------------------------ Jacobian
    def points_jacobian(self, q: object, s: object, p_local: object) -> np.ndarray:
        """Analytic Jacobian of :meth:`points` with respect to ``q``: ``(..., M, 3, 3N)``.

        Column block ``j`` (strains of segment ``j``) of point ``m`` on segment ``i``:

        - ``j > i``: zero;
        - ``j <= i``: ``R_j [-y^ | I] X_j T(X_j xi_j) [I_3; 0]``, where ``X_j`` is ``L_j``
          (``j < i``) or the point's local arc length (``j = i``), ``T`` is the tangent
          operator of the exponential (:func:`~hallnb.kernels.lie.right_jacobian_se3`), ``R_j`` the
          rotation of the frame at the end of that stretch, and ``y`` the point expressed in
          that frame.

        Parameters
        ----------
        q : (..., N, 3) array
            Strains (rad/m).
        s : (M,) array
            Arc lengths of the cross-sections (m).
        p_local : (M, 3) array
            Position of each point in its cross-section's frame (m).

        Returns
        -------
        (..., M, 3, 3N) array
            ``dp / dq`` (m per rad/m), column ``3 j + c`` for component ``c`` of segment
            ``j``.
        """
        q = self.check_q(q)
        idx, X = self.segment_of(s)
        p_local = point_offsets(p_local, idx.size)
        N, M = self.n_segments, idx.size
        batch = q.shape[:-2]
        L = np.asarray(self.lengths)
        xi = screw_strain(q)  # (..., N, 6)
        ends = self.segment_end_poses(q)  # (..., N, 4, 4)
        g_pts = self.poses(q, s)  # (..., M, 4, 4)
        p_world = np.einsum("...mij,mj->...mi", g_pts[..., :3, :3], p_local) + g_pts[..., :3, 3]

        # tangent operators of full segments and of the partial stretch of each point
        T_full = right_jacobian_se3(xi * L[:, None])[..., :, :3] * L[:, None, None]
        T_part = right_jacobian_se3(xi[..., idx, :] * X[:, None])[..., :, :3] * X[:, None, None]

        J = np.zeros((*batch, M, 3, 3 * N))
        for j in range(N):  # loop over segments only (N is 1 to a few)
            # frames whose strain block we differentiate: end of segment j, or the point
            use_point = idx == j
            active = idx >= j
            if not np.any(active):
                continue
            R = np.where(use_point[:, None, None], g_pts[..., :3, :3], ends[..., j : j + 1, :3, :3])
            origin = np.where(use_point[:, None], g_pts[..., :3, 3], ends[..., j : j + 1, :3, 3])
            T = np.where(use_point[:, None, None], T_part, T_full[..., j : j + 1, :, :])
            # point relative to that frame, in that frame's axes: y = R^T (p - origin)
            y = np.einsum("...mji,...mj->...mi", R, p_world - origin)
            block = np.concatenate(
                [-_hat_so3(y), np.broadcast_to(np.eye(3), (*y.shape[:-1], 3, 3))], axis=-1
            )  # (..., M, 3, 6)
            Jj = R @ block @ T  # (..., M, 3, 3)
            J[..., 3 * j : 3 * j + 3] = np.where(active[:, None, None], Jj, 0.0)
        return J
