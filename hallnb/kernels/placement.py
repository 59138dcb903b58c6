"""Where a manipulator's parts sit, as ``manipulator.json`` gives them (docs/data.md): a
mocap rigid body's offset from its rod frame (:class:`BodyOffset`) and a sensor's magnet
(:class:`MagnetPlacement`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hallnb.errors import InputError
from hallnb.kernels._json import (
    MAX_OFFSET_M,
    MAX_POLARIZATION_T,
    _json_list,
    _json_number,
    _json_object,
    _json_triples,
    _offset_norm,
    _show,
)

#: How far from orthonormal a given ``R_body_to_frame`` may be (largest entry of
#: ``R^T R - I``); it is then made exactly orthonormal (nearest rotation).
ROTATION_INPUT_TOL = 1e-3


@dataclass(frozen=True)
class BodyOffset:
    """Where a Motive rigid body sits on the rod frame it stands for, as measured.

    The body's pose in that frame (the ``Base`` body in the rod's base frame, the ``Tip``
    body in the rod's tip frame): a point with body coordinates ``x`` has frame
    coordinates ``R_body_to_frame x + p_m`` (docs/data.md).

    Parameters
    ----------
    R_body_to_frame : 3 x 3 rotation (rows)
        The body's axes in the frame's coordinates (columns: body x, y, z).
    p_m : (x, y, z)
        The body's pivot in the frame (m).
    """

    R_body_to_frame: tuple[tuple[float, float, float], ...]
    p_m: tuple[float, float, float]

    def __post_init__(self) -> None:
        R = np.asarray(self.R_body_to_frame, dtype=float)
        p = np.asarray(self.p_m, dtype=float)
        if R.shape != (3, 3) or not np.all(np.isfinite(R)):
            raise InputError(f"BodyOffset.R_body_to_frame: expected a finite 3 x 3 matrix, got {R}")
        err = float(np.max(np.abs(R.T @ R - np.eye(3))))
        if err > ROTATION_INPUT_TOL or np.linalg.det(R) <= 0:
            raise InputError(
                "BodyOffset.R_body_to_frame: expected a rotation matrix (orthonormal within "
                f"{ROTATION_INPUT_TOL:g}, determinant +1), got one with |R^T R - I| = "
                f"{err:.2g} and determinant {np.linalg.det(R):.3g}"
            )
        if p.shape != (3,) or not np.all(np.isfinite(p)):
            raise InputError(f"BodyOffset.p_m: expected 3 finite numbers (m), got {p}")
        if err > 1e-9:  # rounded by hand: the nearest rotation (a stored one stays as is)
            U, _, Vt = np.linalg.svd(R)
            R = U @ Vt
        object.__setattr__(self, "R_body_to_frame", tuple(tuple(float(v) for v in r) for r in R))
        object.__setattr__(self, "p_m", tuple(float(v) for v in p))

    @property
    def matrix(self) -> np.ndarray:
        """The body's pose in the rod frame, ``(4, 4)`` (translation in m)."""
        g = np.eye(4)
        g[:3, :3] = self.R_body_to_frame
        g[:3, 3] = self.p_m
        return g

    @classmethod
    def from_matrix(cls, g: np.ndarray) -> BodyOffset:
        """An offset from the body's pose in the rod frame.

        Parameters
        ----------
        g : (4, 4) array
            The body's pose in the rod frame (translation in m).

        Returns
        -------
        BodyOffset
        """
        g = np.asarray(g, dtype=float)
        if g.shape != (4, 4):
            raise InputError(f"BodyOffset.from_matrix: expected a (4, 4) pose, got {g.shape}")
        return cls(tuple(map(tuple, g[:3, :3])), tuple(g[:3, 3]))

    def to_dict(self) -> dict:
        """The offset as its JSON object.

        Returns
        -------
        dict
            ``{"R_body_to_frame": 3 rows of 3 numbers, "p_m": [x, y, z]}`` (m).
        """
        return {"R_body_to_frame": [list(r) for r in self.R_body_to_frame], "p_m": list(self.p_m)}

    @classmethod
    def from_dict(cls, d: object, source: str) -> BodyOffset:
        """An offset from its JSON object (:meth:`to_dict`).

        Parameters
        ----------
        d : object
            The parsed JSON value.
        source : str
            Where it came from, named in error messages with the field.

        Returns
        -------
        BodyOffset

        Raises
        ------
        InputError
            For a missing, unknown or ill-typed field, or a matrix that is not a rotation.
        """
        keys = ("R_body_to_frame", "p_m")
        d = _json_object(d, source, "an object with R_body_to_frame and p_m", keys, 2)
        rows = _json_list(d["R_body_to_frame"], f"{source}.R_body_to_frame", "3 rows")
        if len(rows) != 3:
            raise InputError(
                f"{source}.R_body_to_frame: expected 3 rows of 3 numbers, got {_show(rows)}"
            )
        R = _json_triples(rows, f"{source}.R_body_to_frame", "3 numbers", "a number")
        p = _json_list(d["p_m"], f"{source}.p_m", "3 numbers (m)")
        if len(p) != 3:
            raise InputError(f"{source}.p_m: expected 3 numbers [x, y, z] (m), got {_show(p)}")
        x, y, z = (_json_number(v, f"{source}.p_m[{j}]", "a number (m)") for j, v in enumerate(p))
        pm = (x, y, z)
        _offset_norm(pm, f"{source}.p_m", "the body's pivot")
        try:
            return cls(tuple(R), pm)
        except InputError as exc:
            raise InputError(f"{source}: {exc}") from exc


#: The keys of one ``magnet_layout`` object of ``manipulator.json`` (docs/data.md).
MAGNET_KEYS = (
    "d_m",
    "h_m",
    "theta_deg",
    "azimuth_deg",
    "diameter_m",
    "height_m",
    "polarization_T",
)


@dataclass(frozen=True)
class MagnetPlacement:
    """Where one sensor's magnet sits, as designed (``manipulator.json``'s ``magnet_layout``).

    At rest the magnet's centre sits ``d_m`` along the rod and ``h_m`` along the
    cross-section's y axis from its sensor; its polarization (the cylinder's axis) is
    ``(cos theta, sin theta cos phi, sin theta sin phi)`` in the cross-section frame,
    ``theta = theta_deg``, ``phi = azimuth_deg``; the sensor's axes are the
    cross-section's at the sensor. :func:`hallnb.physics.magnetics.layout_from_placement`
    maps it onto the field model.

    Parameters
    ----------
    d_m : float
        Gap along the rod from the sensor to the magnet's centre (m), > 0.
    h_m : float
        Offset of the magnet's centre along the cross-section's y axis (m), >= 0.
    theta_deg : float
        Tilt of the polarization from the rod axis (deg), in [0, 90].
    azimuth_deg : float
        Direction of the tilt about the rod axis, from y towards z (deg).
    diameter_m, height_m : float
        The cylinder's size (m), > 0.
    polarization_T : float
        Its remanent polarization (T), > 0.
    """

    d_m: float
    h_m: float
    theta_deg: float
    azimuth_deg: float
    diameter_m: float = 0.006
    height_m: float = 0.002
    polarization_T: float = 1.44

    def __post_init__(self) -> None:
        for key in MAGNET_KEYS:
            v = float(getattr(self, key))
            if not np.isfinite(v):
                raise InputError(f"MagnetPlacement.{key}: expected a finite number, got {v!r}")
            object.__setattr__(self, key, v)
        for key in ("d_m", "diameter_m", "height_m", "polarization_T"):
            if getattr(self, key) <= 0:
                raise InputError(f"MagnetPlacement.{key}: expected > 0, got {getattr(self, key)}")
        if self.h_m < 0:
            raise InputError(f"MagnetPlacement.h_m: expected >= 0 m, got {self.h_m}")
        if not 0.0 <= self.theta_deg <= 90.0:
            raise InputError(
                f"MagnetPlacement.theta_deg: expected a tilt in [0, 90] deg, got {self.theta_deg}"
            )

    def to_dict(self) -> dict:
        """The placement as its JSON object.

        Returns
        -------
        dict
            :data:`MAGNET_KEYS` to numbers (m, deg, T).
        """
        return {key: getattr(self, key) for key in MAGNET_KEYS}

    @classmethod
    def from_dict(cls, d: object, source: str) -> MagnetPlacement:
        """A placement from its JSON object (:meth:`to_dict`).

        Parameters
        ----------
        d : object
            The parsed JSON value.
        source : str
            Where it came from, named in error messages with the field.

        Returns
        -------
        MagnetPlacement

        Raises
        ------
        InputError
            For a missing, unknown or ill-typed field, or a value out of its range.
        """
        what = f"an object with {', '.join(MAGNET_KEYS[:4])}"
        d = _json_object(d, source, what, MAGNET_KEYS, 4)
        values = {
            key: _json_number(d[key], f"{source}.{key}", "a number")
            for key in MAGNET_KEYS
            if key in d
        }
        for key in ("d_m", "h_m", "diameter_m", "height_m"):
            if key in values and values[key] > MAX_OFFSET_M:
                raise InputError(
                    f"{source}.{key}: expected at most {MAX_OFFSET_M:g} m, got {values[key]:g}"
                )
        if values.get("polarization_T", 0.0) > MAX_POLARIZATION_T:
            raise InputError(
                f"{source}.polarization_T: expected at most {MAX_POLARIZATION_T:g} T (N52 "
                f"NdFeB is about 1.44 T), got {values['polarization_T']:g}"
            )
        try:
            return cls(**values)
        except InputError as exc:
            raise InputError(f"{source}: {exc}") from exc
