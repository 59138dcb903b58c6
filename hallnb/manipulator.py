"""Description of a sensorised manipulator: segments, sensors, mocap markers.

This is the part of a take that a lab writes once for its rig (``manipulator.json`` in a
take folder, docs/data.md), and that the simulator writes for its virtual rig. The
ground-truth stage reads it with the take: the marker layout is data, not code, because
where the markers sit decides whether eq. (7) can be solved at all (SPEC section 6).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from hallnb._checks import positive_lengths
from hallnb.errors import InputError
from hallnb.rod import Rod

__all__ = ["DEFAULT_MARKER_LAYOUT", "MARKER_LAYOUTS", "Manipulator", "MarkerLayout"]


@dataclass(frozen=True)
class MarkerLayout:
    """Labelled mocap markers fixed in cross-sections of the rod.

    Parameters
    ----------
    names : tuple of str
        Marker names as Motive labels them (for example ``"Rod:M1"``).
    s : tuple of float
        Arc length of each marker's cross-section from the clamped base (m).
    p_local : tuple of (x, y, z)
        Position of each marker in its cross-section's frame (m): ``p_i,l`` of eq. (7).
    """

    names: tuple[str, ...]
    s: tuple[float, ...]
    p_local: tuple[tuple[float, float, float], ...]

    def __post_init__(self) -> None:
        names = tuple(str(n) for n in self.names)
        s = tuple(float(v) for v in np.atleast_1d(np.asarray(self.s, dtype=float)))
        p = np.asarray(self.p_local, dtype=float)
        if p.ndim != 2 or p.shape[1] != 3:
            raise InputError(f"MarkerLayout.p_local: expected shape (n, 3), got {p.shape}")
        if not (len(names) == len(s) == len(p)):
            raise InputError(
                f"MarkerLayout: {len(names)} names, {len(s)} arc lengths and {len(p)} offsets;"
                " expected one of each per marker"
            )
        if len(set(names)) != len(names):
            raise InputError(f"MarkerLayout.names: expected unique names, got {names}")
        if not np.all(np.isfinite(s)) or not np.all(np.isfinite(p)) or min(s, default=0) < 0:
            raise InputError("MarkerLayout: expected finite offsets and arc lengths >= 0")
        object.__setattr__(self, "names", names)
        object.__setattr__(self, "s", s)
        object.__setattr__(self, "p_local", tuple(tuple(float(v) for v in row) for row in p))

    def __len__(self) -> int:
        return len(self.names)

    @property
    def s_array(self) -> np.ndarray:
        """Arc lengths as an array ``(n,)`` (m)."""
        return np.asarray(self.s)

    @property
    def p_array(self) -> np.ndarray:
        """Local offsets as an array ``(n, 3)`` (m)."""
        return np.asarray(self.p_local).reshape(-1, 3)

    @classmethod
    def rings(
        cls,
        s: object,
        radius: float = 12e-3,
        angles_deg: object = None,
        prefix: str = "Rod:M",
    ) -> MarkerLayout:
        """Markers at ``radius`` from the centreline, at ``angles_deg`` about the rod axis
        (default: evenly spread over the markers, 0, 72, 144, ... for five)."""
        s = np.atleast_1d(np.asarray(s, dtype=float))
        if angles_deg is None:
            angles_deg = np.arange(len(s)) * 360.0 / len(s)
        a = np.deg2rad(np.asarray(angles_deg, dtype=float))
        p = np.stack([np.zeros_like(a), radius * np.cos(a), radius * np.sin(a)], axis=1)
        return cls(tuple(f"{prefix}{i + 1}" for i in range(len(s))), tuple(s), tuple(map(tuple, p)))

    def to_dict(self) -> dict:
        return {
            "names": list(self.names),
            "s": list(self.s),
            "p_local": [list(p) for p in self.p_local],
        }

    @classmethod
    def from_dict(cls, d: dict) -> MarkerLayout:
        try:
            return cls(tuple(d["names"]), tuple(d["s"]), tuple(tuple(p) for p in d["p_local"]))
        except KeyError as exc:
            raise InputError(f"marker layout: missing key {exc}") from exc


def _three_segment_layouts() -> dict[str, MarkerLayout]:
    L = 0.24
    return {
        # default: one marker at the end of the first segment, one on the second and three
        # on the distal segment (which only its own markers see), off-axis
        # (docs/groundtruth.md: well posed, and robust to the PCAS model error)
        "tip-weighted": MarkerLayout.rings(np.array([80.0, 140.0, 180.0, 210.0, 240.0]) * 1e-3),
        # off-axis and spread along the rod, every 48 mm (well posed, SPEC section 6)
        "spread": MarkerLayout.rings(np.linspace(L / 5, L, 5)),
        # the paper's reading: five markers 20 mm apart from the tip, off-axis
        "tip-crowded": MarkerLayout.rings(L - 0.02 * np.arange(4, -1, -1)),
        # on the centreline: torsion does not move them, eq. (7) is singular
        "centreline": MarkerLayout.rings(np.linspace(L / 5, L, 5), radius=0.0),
    }


#: Marker layouts offered for the three-segment manipulator.
MARKER_LAYOUTS: dict[str, MarkerLayout] = _three_segment_layouts()
#: The layout of :meth:`Manipulator.three_segment` and of the simulator's rig.
DEFAULT_MARKER_LAYOUT = "tip-weighted"


@dataclass(frozen=True)
class Manipulator:
    """A sensorised PCAS manipulator as the rig is built.

    Parameters
    ----------
    lengths : tuple of float
        Segment lengths (m).
    sensor_s : tuple of float
        Arc length of each segment's sensor from the base (m); one sensor per segment.
    markers : MarkerLayout or None
        Labelled markers for eq. (7) (several segments); ``None`` for a single segment
        tracked by its ``tip_body`` rigid body (eq. (6)).
    base_body, tip_body : str
        Names of the Motive rigid bodies on the clamp and on the tip.
    max_strain : float, optional
        Largest strain magnitude the rod can take, per component (rad/m): the bound of the
        eq. (7) fit (:attr:`strain_bound`). By default half a turn per segment,
        ``pi / L_i``: no segment twists or bends through more than 180 degrees about one
        axis.
    """

    lengths: tuple[float, ...]
    sensor_s: tuple[float, ...]
    markers: MarkerLayout | None = None
    base_body: str = "Base"
    tip_body: str | None = "Tip"
    name: str = field(default="manipulator")
    max_strain: float | None = None

    def __post_init__(self) -> None:
        if self.max_strain is not None:
            try:
                m = float(self.max_strain)
            except (TypeError, ValueError):
                m = float("nan")
            if not np.isfinite(m) or m <= 0:
                raise InputError(
                    f"Manipulator.max_strain: expected a positive number (rad/m), "
                    f"got {self.max_strain!r}"
                )
            object.__setattr__(self, "max_strain", m)
        object.__setattr__(self, "lengths", positive_lengths(self.lengths))
        s = tuple(float(v) for v in np.atleast_1d(np.asarray(self.sensor_s, dtype=float)))
        if len(s) != len(self.lengths):
            raise InputError(
                f"Manipulator.sensor_s: expected one sensor per segment ({len(self.lengths)}),"
                f" got {len(s)}"
            )
        total = float(np.sum(self.lengths))
        if any(v < 0 or v > total for v in s):
            raise InputError(f"Manipulator.sensor_s: expected values in [0, {total:g}] m, got {s}")
        object.__setattr__(self, "sensor_s", s)
        if self.markers is not None and any(v > total + 1e-12 for v in self.markers.s):
            raise InputError(f"Manipulator.markers: arc lengths beyond the rod's {total:g} m")

    @property
    def rod(self) -> Rod:
        return Rod(self.lengths)

    @property
    def n_segments(self) -> int:
        return len(self.lengths)

    @property
    def strain_bound(self) -> np.ndarray:
        """Bound on ``|q|`` per segment and component ``(N, 3)`` (rad/m): ``max_strain``,
        or ``pi / L_i`` when it is not given."""
        L = np.asarray(self.lengths, dtype=float)
        b = np.full(L.size, self.max_strain) if self.max_strain is not None else np.pi / L
        return np.repeat(b[:, None], 3, axis=1)

    # ------------------------------------------------------------------ presets
    @classmethod
    def one_segment(cls, length: float = 0.05) -> Manipulator:
        """The paper's single-segment rod: 50 mm, sensor at mid-segment, tip rigid body."""
        return cls((length,), (length / 2,), None, name="one-segment")

    @classmethod
    def three_segment(
        cls, length: float = 0.08, markers: str | MarkerLayout = DEFAULT_MARKER_LAYOUT
    ) -> Manipulator:
        """The paper's three-segment rod: 3 x 80 mm, sensors at mid-segment, five markers."""
        layout = MARKER_LAYOUTS[markers] if isinstance(markers, str) else markers
        lengths = (length,) * 3
        sensors = tuple(length * (i + 0.5) for i in range(3))
        return cls(lengths, sensors, layout, tip_body=None, name="three-segment")

    # ------------------------------------------------------------------ JSON
    def to_dict(self) -> dict:
        return {
            "format": "hallnb-manipulator 1",
            "name": self.name,
            "lengths_m": list(self.lengths),
            "sensor_s_m": list(self.sensor_s),
            "markers": None if self.markers is None else self.markers.to_dict(),
            "base_body": self.base_body,
            "tip_body": self.tip_body,
            "max_strain_rad_per_m": self.max_strain,
        }

    @classmethod
    def from_dict(cls, d: dict, source: str = "manipulator description") -> Manipulator:
        try:
            markers = None if d.get("markers") is None else MarkerLayout.from_dict(d["markers"])
            return cls(
                tuple(d["lengths_m"]),
                tuple(d["sensor_s_m"]),
                markers,
                base_body=d.get("base_body", "Base"),
                tip_body=d.get("tip_body"),
                name=d.get("name", "manipulator"),
                max_strain=d.get("max_strain_rad_per_m"),
            )
        except KeyError as exc:
            raise InputError(f"{source}: missing key {exc}") from exc
        except InputError as exc:
            raise InputError(f"{source}: {exc}") from exc

    def save(self, path: str | Path) -> Path:
        path = Path(path)
        path.write_text(json.dumps(self.to_dict(), indent=2) + "\n")
        return path

    @classmethod
    def load(cls, path: str | Path) -> Manipulator:
        path = Path(path)
        try:
            d = json.loads(path.read_text())
        except FileNotFoundError as exc:
            raise InputError(f"{path}: no manipulator description (manipulator.json)") from exc
        except json.JSONDecodeError as exc:
            raise InputError(f"{path}: line {exc.lineno}: not valid JSON ({exc.msg})") from exc
        return cls.from_dict(d, source=str(path))
