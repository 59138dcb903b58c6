"""The sensor/magnet pair of one segment: layout and the field at the sensor.

Configuration (d) of the paper's Fig. 3 (SPEC section 3): the Hall sensor sits on the
backbone at one cross-section, its axes those of the section; a cylindrical magnet
(6 x 2 mm, N52, axial) sits at gap ``d`` along the backbone, offset ``h`` from the
centreline along the local +y axis, its magnetisation axis tilted by ``theta``. The
magnet moves with its own cross-section, whose pose relative to the sensor's is the
PCAS pose ``g(d) = exp(d xi^)`` of eq. (2) for a constant-strain segment.

The field is computed with Magpylib's functional interface in one vectorised call for
all samples. SI units throughout: metres, radians, tesla.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any, Literal

import numpy as np
from magpylib.func import cylinder_field

from hallnb.errors import InputError
from hallnb.kernels.checks import as_batch
from hallnb.kernels.lie import exp_se3, exp_so3
from hallnb.kernels.placement import MagnetPlacement
from hallnb.kernels.rod import screw_strain
from hallnb.paper import CHOSEN_DESIGN, MAGNET

#: The Earth's field in the mocap world frame (Y up), tesla: about 48 microtesla with a
#: downward inclination of about 60 deg (a stated guess for a mid-latitude lab).
EARTH_FIELD_WORLD = np.array([22e-6, -42e-6, 6e-6])

#: Smallest allowed distance between the sensing point and the magnet's surface at rest
#: (m): half the 1 mm thickness of the MLX90393's package.
MIN_CLEARANCE = 0.5e-3


#: The :class:`Layout` fields that must be positive.
_POSITIVE = ("d", "magnet_diameter", "magnet_height", "polarization")


@dataclass(frozen=True)
class Layout:
    """Geometry of one sensor/magnet pair (SI units).

    Parameters
    ----------
    h : float
        Offset of the magnet centre from the centreline (m), along local +y.
    d : float
        Gap along the backbone from the sensor to the magnet's cross-section (m).
    theta : float
        Tilt of the magnet's axis (rad), in ``[0, pi/2]``.
    magnet_diameter, magnet_height : float
        Cylinder size (m). Default 6 x 2 mm (paper, Sec. II-C; :data:`hallnb.paper.MAGNET`).
    polarization : float
        Remanent polarisation ``J`` (T). Default 1.44 T (N52, SPEC section 3).
    tilt_from : {"axis", "plane"}
        Interpretation choice the paper leaves open: ``"axis"`` measures ``theta`` from
        the rod axis (x; ``theta = 0`` is coaxial with the rod), ``"plane"`` from the
        cross-section plane (``theta = 0`` lies in the section, ``90 deg`` is along x).
    tilt_azimuth : float
        Direction, in the cross-section plane, towards which the axis tips (rad, about
        +x from the offset direction +y): 0 tilts in the plane of the rod axis and the
        offset, ``pi/2`` tilts towards the tangential direction +z.
    sensor_rotvec : tuple of 3 floats
        Mounting error of the sensor: rotation vector (rad) of its axes against its
        cross-section's axes. Zero for a perfect build.
    magnet_rotvec : tuple of 3 floats
        Extra rotation of the magnet in its cross-section frame (rad), applied after the
        tilt (fabrication error). Zero for a perfect build.
    """

    h: float = CHOSEN_DESIGN.h_mm / 1e3
    d: float = CHOSEN_DESIGN.d_mm / 1e3
    theta: float = float(np.deg2rad(CHOSEN_DESIGN.theta_deg))
    magnet_diameter: float = MAGNET.diameter_mm / 1e3
    magnet_height: float = MAGNET.height_mm / 1e3
    polarization: float = 1.44
    tilt_from: Literal["axis", "plane"] = "axis"
    tilt_azimuth: float = float(np.pi / 2)
    sensor_rotvec: tuple[float, float, float] = (0.0, 0.0, 0.0)
    magnet_rotvec: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        for name in ("h", "theta", "tilt_azimuth", *_POSITIVE):
            val = getattr(self, name)
            if not np.isfinite(val):
                raise InputError(f"Layout.{name}: expected a finite number, got {val!r}")
        for name in _POSITIVE:
            if getattr(self, name) <= 0:
                raise InputError(f"Layout.{name}: expected > 0, got {getattr(self, name)!r}")
        if self.h < 0:
            raise InputError(f"Layout.h: expected >= 0 m, got {self.h!r}")
        if not 0.0 <= self.theta <= np.pi / 2 + 1e-12:
            raise InputError(
                f"Layout.theta: expected a tilt in [0, 90] deg, got {np.rad2deg(self.theta):g} deg"
                " (theta is in radians)"
            )
        if self.tilt_from not in ("axis", "plane"):
            raise InputError(
                f"Layout.tilt_from: expected 'axis' or 'plane', got {self.tilt_from!r}"
            )
        for name in ("sensor_rotvec", "magnet_rotvec"):
            v = np.asarray(getattr(self, name), dtype=float)
            if v.shape != (3,) or not np.all(np.isfinite(v)):
                raise InputError(f"Layout.{name}: expected 3 finite numbers, got {v.tolist()}")
            object.__setattr__(self, name, tuple(float(x) for x in v))
        gap = self.clearance()
        if gap < MIN_CLEARANCE:
            raise InputError(
                f"Layout: the magnet overlaps the sensor (clearance {gap * 1e3:.2f} mm, need "
                f">= {MIN_CLEARANCE * 1e3:.1f} mm) at h={self.h * 1e3:g} mm, d={self.d * 1e3:g} mm,"
                f" theta={np.rad2deg(self.theta):g} deg"
            )

    @classmethod
    def from_mm_deg(cls, h_mm: float, d_mm: float, theta_deg: float, **kw: Any) -> Layout:
        """Build a layout from the paper's units (mm, mm, deg).

        Parameters
        ----------
        h_mm, d_mm : float
            Offset and gap (mm).
        theta_deg : float
            Tilt (deg).
        **kw
            The other fields, SI units.

        Returns
        -------
        Layout
        """
        return cls(h=h_mm * 1e-3, d=d_mm * 1e-3, theta=float(np.deg2rad(theta_deg)), **kw)

    def with_(self, **changes: Any) -> Layout:
        """A copy with some fields changed (validated again).

        Parameters
        ----------
        **changes
            Field names and their new values (SI units).

        Returns
        -------
        Layout
        """
        return replace(self, **changes)

    def clearance(self) -> float:
        """Distance from the sensing point to the magnet's surface at rest.

        Returns
        -------
        float
            The clearance (m); negative inside the magnet.
        """
        R = magnet_rotation(self)
        o = -R.T @ np.array([self.d, self.h, 0.0])  # sensor in the magnet's frame
        r = np.hypot(o[0], o[1]) - self.magnet_diameter / 2
        z = abs(o[2]) - self.magnet_height / 2
        if r <= 0 and z <= 0:
            return -min(-r, -z)
        return float(np.hypot(max(r, 0.0), max(z, 0.0)))


def magnet_axis(layout: Layout) -> np.ndarray:
    """Unit magnetisation axis in the magnet's cross-section frame, without fabrication errors.

    Parameters
    ----------
    layout : Layout
        Its ``theta``, ``tilt_from`` and ``tilt_azimuth`` are used.

    Returns
    -------
    (3,) array
        ``cos(theta) x + sin(theta) r`` for ``tilt_from="axis"`` (``r`` the radial
        direction at ``tilt_azimuth`` from +y), ``sin(theta) x + cos(theta) r`` for
        ``"plane"``.
    """
    t = layout.theta
    radial = np.array([0.0, np.cos(layout.tilt_azimuth), np.sin(layout.tilt_azimuth)])
    along, across = (np.cos(t), np.sin(t)) if layout.tilt_from == "axis" else (np.sin(t), np.cos(t))
    return along * np.array([1.0, 0.0, 0.0]) + across * radial


def magnet_rotation(layout: Layout) -> np.ndarray:
    """Rotation from the magnet's own frame (axis along z, as Magpylib's cylinder) to its
    cross-section frame, including the fabrication rotation ``magnet_rotvec``.

    Parameters
    ----------
    layout : Layout
        The sensor/magnet pair.

    Returns
    -------
    (3, 3) array
        Its third column is :func:`magnet_axis` turned by ``magnet_rotvec``.
    """
    m = magnet_axis(layout)
    ref = np.array([1.0, 0.0, 0.0]) if abs(m[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e1 = np.cross(ref, m)
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(m, e1)
    R = np.column_stack([e1, e2, m])
    return exp_so3(np.asarray(layout.magnet_rotvec)) @ R


#: The chosen design of the paper (Table II, last row; :data:`hallnb.paper.CHOSEN_DESIGN`):
#: h = 1.8 mm, d = 4.8 mm, 65 deg.
PAPER_LAYOUT = Layout()


def magnet_pose(layout: Layout, g_rel: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Centre and rotation of the magnet in the sensor's cross-section frame.

    Parameters
    ----------
    layout : Layout
        The sensor/magnet pair.
    g_rel : (..., 4, 4) array
        Pose of the magnet's cross-section relative to the sensor's (SE(3), m).

    Returns
    -------
    centre : (..., 3) array
        The magnet's centre (m).
    R : (..., 3, 3) array
        Rotation from the magnet's own frame (:func:`magnet_rotation`).
    """
    g_rel = as_batch(g_rel, (4, 4), "g_rel (pose of the magnet section)")
    centre = g_rel[..., :3, :3] @ np.array([0.0, layout.h, 0.0]) + g_rel[..., :3, 3]
    return centre, g_rel[..., :3, :3] @ magnet_rotation(layout)


def field_from_relative_pose(layout: Layout, g_rel: np.ndarray) -> np.ndarray:
    """Magnet field at the sensor, in the sensor's frame.

    One vectorised Magpylib call for all samples: the sensing point is expressed in each
    magnet's own frame, the cylinder field is evaluated there and rotated back.

    Parameters
    ----------
    layout : Layout
        The sensor/magnet pair, ``sensor_rotvec`` included.
    g_rel : (..., 4, 4) array
        Pose of the magnet's cross-section relative to the sensor's (SE(3), m).

    Returns
    -------
    (..., 3) array
        Field (T), without the Earth's field or noise.
    """
    centre, R = magnet_pose(layout, g_rel)
    batch = centre.shape[:-1]
    centre = centre.reshape(-1, 3)
    R = R.reshape(-1, 3, 3)
    obs = np.einsum("nji,nj->ni", R, -centre)  # R^T (0 - c)
    B_mag = cylinder_field(
        "B",
        observers=obs,
        dimensions=np.broadcast_to([layout.magnet_diameter, layout.magnet_height], (len(obs), 2)),
        polarizations=np.broadcast_to([0.0, 0.0, layout.polarization], (len(obs), 3)),
        squeeze=False,
    )
    B_section = np.einsum("nij,nj->ni", R, B_mag)
    R_mount = exp_so3(np.asarray(layout.sensor_rotvec))
    return (B_section @ R_mount).reshape(*batch, 3)  # R_mount^T B for each row


def field_at_sensor(layout: Layout, q: np.ndarray) -> np.ndarray:
    """Magnet field at the sensor for constant angular strains.

    The magnet's cross-section sits at ``g(d) = exp(d xi(q)^)`` (eq. (2)) from the
    sensor's.

    Parameters
    ----------
    layout : Layout
        The sensor/magnet pair.
    q : (..., 3) array
        Strains of the segment (torsion, bending y, bending z), rad/m.

    Returns
    -------
    (..., 3) array
        Field (T) in the sensor frame, without the Earth's field or noise.
    """
    q = as_batch(q, (3,), "q (strains, rad/m)")
    return field_from_relative_pose(layout, exp_se3(screw_strain(q) * layout.d))


def earth_field_in_sensor(
    R_world_sensor: np.ndarray, B_world: np.ndarray = EARTH_FIELD_WORLD
) -> np.ndarray:
    """The Earth's field, fixed in the world, seen in the sensor frame: ``R^T B_world``.

    Parameters
    ----------
    R_world_sensor : (..., 3, 3)
        Orientation of the sensor in the world frame.
    B_world : (3,)
        The field in the world frame (T).

    Returns
    -------
    (..., 3) array
        The field in the sensor frame (T).
    """
    R = as_batch(R_world_sensor, (3, 3), "R_world_sensor")
    return np.einsum("...ji,j->...i", R, np.asarray(B_world, dtype=float))


#: Layout of the simulated rig: the paper's h = 1.8 mm and theta = 65 deg with the
#: centre-to-centre gap widened from 4.8 to 6.0 mm (about what reading the paper's d
#: between the sensor package and the magnet's near face adds). Over the whole strain cube
#: of Table I every field component stays inside the MLX90393's 50 mT range: peak 30.6 mT,
#: 42.5 mT at the worst fabrication corner (+-0.3 mm in h and d, +-3 deg, +-5 % strength),
#: where the literal paper design peaks at 59.6 mT (88.7 mT worst case). Notebook 01 and
#: docs/design.md show the study; tests/physics/test_magnetics.py checks the range.
RIG_LAYOUT = Layout.from_mm_deg(CHOSEN_DESIGN.h_mm, 6.0, CHOSEN_DESIGN.theta_deg)


def layout_from_placement(placement: MagnetPlacement, **errors: object) -> Layout:
    """The field model's layout of a magnet as ``manipulator.json`` places it.

    ``manipulator.json``'s ``magnet_layout`` (docs/data.md) measures the tilt from the rod
    axis and turns it about that axis from y towards z, which is ``tilt_from="axis"``
    with ``tilt_azimuth = azimuth_deg``.

    Parameters
    ----------
    placement : hallnb.kernels.placement.MagnetPlacement
        The designed placement (m, deg, T).
    **errors
        Fabrication errors to add as :class:`Layout` fields (``sensor_rotvec``,
        ``magnet_rotvec``), SI units.

    Returns
    -------
    Layout
    """
    return Layout(
        h=placement.h_m,
        d=placement.d_m,
        theta=float(np.deg2rad(placement.theta_deg)),
        magnet_diameter=placement.diameter_m,
        magnet_height=placement.height_m,
        polarization=placement.polarization_T,
        tilt_from="axis",
        tilt_azimuth=float(np.deg2rad(placement.azimuth_deg)),
        **errors,  # type: ignore[arg-type]
    )


def placement_from_layout(layout: Layout) -> MagnetPlacement:
    """The ``manipulator.json`` placement of a designed layout (:func:`layout_from_placement`'s
    inverse; fabrication errors are not part of a placement).

    Parameters
    ----------
    layout : Layout
        A layout with ``tilt_from="axis"``.

    Returns
    -------
    hallnb.kernels.placement.MagnetPlacement
    """
    if layout.tilt_from != "axis":
        raise InputError(
            "placement_from_layout: manipulator.json measures the tilt from the rod axis; "
            f"expected a layout with tilt_from='axis', got {layout.tilt_from!r}"
        )
    return MagnetPlacement(
        d_m=layout.d,
        h_m=layout.h,
        theta_deg=float(np.rad2deg(layout.theta)),
        azimuth_deg=float(np.rad2deg(layout.tilt_azimuth)),
        diameter_m=layout.magnet_diameter,
        height_m=layout.magnet_height,
        polarization_T=layout.polarization,
    )
