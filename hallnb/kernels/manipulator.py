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
from typing import Any

import numpy as np

from hallnb.errors import InputError
from hallnb.kernels._json import (
    LENGTH_RANGE_M,
    MAX_STRAIN_LIMIT,
    _json_list,
    _json_number,
    _json_numbers,
    _json_object,
    _json_str,
    _json_triples,
    _offset_norm,
    _refuse_unknown_keys,
    _show,
    _within,
)
from hallnb.kernels.checks import positive_lengths
from hallnb.kernels.placement import BodyOffset, MagnetPlacement
from hallnb.kernels.rod import Rod

#: The ``format`` field of ``manipulator.json`` (docs/data.md).
MANIPULATOR_FORMAT = "hallnb-manipulator 1"
#: The keys of ``manipulator.json``'s object; any other is refused (docs/data.md).
MANIPULATOR_KEYS = (
    "format",
    "name",
    "lengths_m",
    "sensor_s_m",
    "markers",
    "base_body",
    "tip_body",
    "max_strain_rad_per_m",
    "rigid_bodies",
    "magnet_layout",
)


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
        """Number of markers."""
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
        """Markers on rings about the centreline.

        Parameters
        ----------
        s : (n,) array
            Arc length of each marker's cross-section (m).
        radius : float
            Distance of every marker from the centreline (m).
        angles_deg : (n,) array, optional
            Angle of each marker about the rod's local x axis, from local y towards
            local z (degrees); default: evenly spread, 0, 72, 144, ... for five.
        prefix : str
            Names are ``prefix`` followed by 1, 2, ...

        Returns
        -------
        MarkerLayout
        """
        s = np.atleast_1d(np.asarray(s, dtype=float))
        if angles_deg is None:
            angles_deg = np.arange(len(s)) * 360.0 / len(s)
        a = np.deg2rad(np.asarray(angles_deg, dtype=float))
        p = np.stack([np.zeros_like(a), radius * np.cos(a), radius * np.sin(a)], axis=1)
        return cls(tuple(f"{prefix}{i + 1}" for i in range(len(s))), tuple(s), tuple(map(tuple, p)))

    def to_dict(self) -> dict:
        """The layout as its JSON object.

        Returns
        -------
        dict
            ``{"names": [...], "s": [...] (m), "p_local": [[x, y, z], ...] (m)}``.
        """
        return {
            "names": list(self.names),
            "s": list(self.s),
            "p_local": [list(p) for p in self.p_local],
        }

    @classmethod
    def from_dict(cls, d: object, source: str = "markers") -> MarkerLayout:
        """A layout from its JSON object (:meth:`to_dict`).

        Parameters
        ----------
        d : object
            The parsed JSON value.
        source : str
            Where it came from, named in error messages with the field
            (``markers.s[2]``).

        Returns
        -------
        MarkerLayout

        Raises
        ------
        InputError
            For a missing or ill-typed field.
        """
        keys = ("names", "s", "p_local")
        d = _json_object(d, source, "an object with names, s and p_local", keys, 3)
        names = _json_list(d["names"], f"{source}.names", "strings")
        for i, n in enumerate(names):
            if not isinstance(n, str):
                raise InputError(f"{source}.names[{i}]: expected a string, got {_show(n)}")
        s = _json_list(d["s"], f"{source}.s", "numbers of metres >= 0")
        s = [
            _json_number(v, f"{source}.s[{i}]", "a number of metres >= 0", 0.0)
            for i, v in enumerate(s)
        ]
        rows = _json_list(d["p_local"], f"{source}.p_local", "[x, y, z] offsets in metres")
        p_local = _json_triples(
            rows, f"{source}.p_local", "3 numbers [x, y, z] (m)", "a number (m)"
        )
        for i, p in enumerate(p_local):
            _offset_norm(p, f"{source}.p_local[{i}]", "a marker position in its cross-section")
        try:
            return cls(tuple(names), tuple(s), tuple(p_local))
        except InputError as exc:
            raise InputError(f"{source}: {exc}") from exc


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
        # only two on the distal segment, one near its start and one at the tip (as rigs
        # are often marked): the distal torsion is poorly determined
        "two-distal": MarkerLayout.rings(np.array([80.0, 110.0, 140.0, 170.0, 240.0]) * 1e-3),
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
    rigid_bodies : dict of str to BodyOffset, optional
        Measured offsets of the rigid bodies (``base_body``, ``tip_body``) from the rod
        frames they stand for; a body left out is calibrated from the take
        (docs/groundtruth.md). Stored as sorted ``(name, BodyOffset)`` pairs.
    magnet_layout : tuple of MagnetPlacement, optional
        The designed magnet of each sensor, one per sensor (a single placement stands
        for all); ``None`` where the rig's file does not give it (the calibrated
        inversion of notebook 06 needs it).
    """

    lengths: tuple[float, ...]
    sensor_s: tuple[float, ...]
    markers: MarkerLayout | None = None
    base_body: str = "Base"
    tip_body: str | None = "Tip"
    name: str = field(default="manipulator")
    max_strain: float | None = None
    rigid_bodies: tuple[tuple[str, BodyOffset], ...] = ()
    magnet_layout: tuple[MagnetPlacement, ...] | None = None

    def __post_init__(self) -> None:
        bodies = self.rigid_bodies
        items = bodies.items() if isinstance(bodies, dict) else tuple(bodies or ())
        pairs = []
        for name, off in items:
            if name not in (self.base_body, self.tip_body):
                known = [b for b in (self.base_body, self.tip_body) if b is not None]
                raise InputError(
                    f"Manipulator.rigid_bodies: expected offsets of {known}, got one for {name!r}"
                )
            if not isinstance(off, BodyOffset):
                raise InputError(
                    f"Manipulator.rigid_bodies[{name!r}]: expected a BodyOffset, got "
                    f"{type(off).__name__}"
                )
            pairs.append((str(name), off))
        object.__setattr__(self, "rigid_bodies", tuple(sorted(pairs, key=lambda x: x[0])))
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
        if self.magnet_layout is not None:
            mags = (
                (self.magnet_layout,)
                if isinstance(self.magnet_layout, MagnetPlacement)
                else tuple(self.magnet_layout)
            )
            if len(mags) == 1:
                mags = mags * len(s)
            if len(mags) != len(s) or not all(isinstance(m, MagnetPlacement) for m in mags):
                raise InputError(
                    f"Manipulator.magnet_layout: expected one MagnetPlacement per sensor "
                    f"({len(s)}) or one for all, got {len(mags)}"
                )
            object.__setattr__(self, "magnet_layout", mags)

    @property
    def rod(self) -> Rod:
        """The PCAS rod of these segment lengths."""
        return Rod(self.lengths)

    def body_offset(self, name: str | None) -> np.ndarray | None:
        """The measured pose of a rigid body in its rod frame.

        Parameters
        ----------
        name : str or None
            The body's name (:attr:`base_body` or :attr:`tip_body`).

        Returns
        -------
        (4, 4) array or None
            The pose (translation in m), or None when ``manipulator.json`` does not give
            it.
        """
        for n, off in self.rigid_bodies:
            if n == name:
                return off.matrix
        return None

    @property
    def n_segments(self) -> int:
        """Number of segments ``N``."""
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
        """The paper's single-segment rod: 50 mm, sensor at mid-segment, tip rigid body.

        Parameters
        ----------
        length : float
            Segment length (m).

        Returns
        -------
        Manipulator
        """
        return cls((length,), (length / 2,), None, name="one-segment")

    @classmethod
    def three_segment(
        cls, length: float = 0.08, markers: str | MarkerLayout = DEFAULT_MARKER_LAYOUT
    ) -> Manipulator:
        """The paper's three-segment rod: 3 x 80 mm, sensors at mid-segment, five markers.

        Parameters
        ----------
        length : float
            Length of each segment (m).
        markers : str or MarkerLayout
            A name of :data:`MARKER_LAYOUTS` or a layout.

        Returns
        -------
        Manipulator
        """
        layout = MARKER_LAYOUTS[markers] if isinstance(markers, str) else markers
        lengths = (length,) * 3
        sensors = tuple(length * (i + 0.5) for i in range(3))
        return cls(lengths, sensors, layout, tip_body=None, name="three-segment")

    # ------------------------------------------------------------------ JSON
    def to_dict(self) -> dict:
        """The manipulator as the JSON object of ``manipulator.json`` (docs/data.md).

        Returns
        -------
        dict
        """
        d: dict[str, Any] = {
            "format": MANIPULATOR_FORMAT,
            "name": self.name,
            "lengths_m": list(self.lengths),
            "sensor_s_m": list(self.sensor_s),
            "markers": None if self.markers is None else self.markers.to_dict(),
            "base_body": self.base_body,
            "tip_body": self.tip_body,
            "max_strain_rad_per_m": self.max_strain,
        }
        if self.rigid_bodies:
            d["rigid_bodies"] = {n: off.to_dict() for n, off in self.rigid_bodies}
        if self.magnet_layout is not None:
            d["magnet_layout"] = [m.to_dict() for m in self.magnet_layout]
        return d

    @classmethod
    def from_dict(cls, d: object, source: str = "manipulator description") -> Manipulator:
        """A manipulator from its JSON object (docs/data.md).

        Every field's type is checked (``true`` is not a length) and ``format``, when
        present, must be :data:`MANIPULATOR_FORMAT`.

        Parameters
        ----------
        d : object
            The parsed JSON value.
        source : str
            Where it came from, named in error messages with the field.

        Returns
        -------
        Manipulator

        Raises
        ------
        InputError
            For a missing or ill-typed field, or values that do not make a manipulator.
        """
        if not isinstance(d, dict):
            kind = "a list" if isinstance(d, list) else _show(d)
            raise InputError(f"{source}: expected a JSON object, got {kind}")
        where = f"{source}: "
        fmt = d.get("format", MANIPULATOR_FORMAT)
        if fmt != MANIPULATOR_FORMAT or not isinstance(fmt, str):
            raise InputError(f'{where}format: expected "{MANIPULATOR_FORMAT}", got {_show(fmt)}')
        for key in ("lengths_m", "sensor_s_m"):
            if key not in d:
                raise InputError(f"{where}missing key {key!r}")
        lengths = _json_numbers(
            d["lengths_m"],
            f"{where}lengths_m",
            "a positive number of metres",
            "positive numbers of metres",
            0.0,
            strict=True,
        )
        lo, hi = LENGTH_RANGE_M
        for i, v in enumerate(lengths):
            _within(v, f"{where}lengths_m[{i}]", f"a segment length of {lo:g} to {hi:g} m", lo, hi)
        sensor_s = _json_numbers(
            d["sensor_s_m"],
            f"{where}sensor_s_m",
            "a number of metres >= 0",
            "numbers of metres >= 0",
            0.0,
        )
        raw = d.get("markers")
        markers = None if raw is None else MarkerLayout.from_dict(raw, f"{where}markers")
        max_strain = d.get("max_strain_rad_per_m")
        if max_strain is not None:
            max_strain = _json_number(
                max_strain,
                f"{where}max_strain_rad_per_m",
                "a positive number (rad/m) or null",
                0.0,
                strict=True,
            )
            _within(
                max_strain,
                f"{where}max_strain_rad_per_m",
                f"a positive number (rad/m) up to {MAX_STRAIN_LIMIT:g} (a bending radius of "
                "1 mm), or null",
                0.0,
                MAX_STRAIN_LIMIT,
            )
        raw_bodies = {} if d.get("rigid_bodies") is None else d["rigid_bodies"]
        if not isinstance(raw_bodies, dict):
            raise InputError(
                f"{where}rigid_bodies: expected an object of body name to "
                f'{{"R_body_to_frame": ..., "p_m": ...}}, got {_show(raw_bodies)}'
            )
        bodies = {
            b: BodyOffset.from_dict(off, f"{where}rigid_bodies.{b}")
            for b, off in raw_bodies.items()
        }
        raw_magnets = d.get("magnet_layout")
        magnets = None
        if isinstance(raw_magnets, list):
            if not raw_magnets:
                raise InputError(
                    f"{where}magnet_layout: expected one object per sensor or one for all, got []"
                )
            magnets = tuple(
                MagnetPlacement.from_dict(m, f"{where}magnet_layout[{i}]")
                for i, m in enumerate(raw_magnets)
            )
        elif raw_magnets is not None:
            magnets = (MagnetPlacement.from_dict(raw_magnets, f"{where}magnet_layout"),)
        # last, so that a field's own error (named) comes first
        _refuse_unknown_keys(d, MANIPULATOR_KEYS, where)
        try:
            return cls(
                lengths,
                sensor_s,
                markers,
                base_body=_json_str(d, "base_body", where, "Base"),
                tip_body=_json_str(d, "tip_body", where, None, nullable=True),
                name=_json_str(d, "name", where, "manipulator"),
                max_strain=max_strain,
                rigid_bodies=tuple(bodies.items()),
                magnet_layout=magnets,
            )
        except InputError as exc:
            raise InputError(f"{source}: {exc}") from exc

    def save(self, path: str | Path) -> Path:
        """Write ``manipulator.json`` (:meth:`to_dict`, indented).

        Parameters
        ----------
        path : str or Path
            The file to write.

        Returns
        -------
        Path
            ``path``.
        """
        path = Path(path)
        path.write_text(json.dumps(self.to_dict(), indent=2) + "\n")
        return path

    @classmethod
    def load(cls, path: str | Path) -> Manipulator:
        """Read ``manipulator.json`` (UTF-8, with or without a byte-order mark).

        Parameters
        ----------
        path : str or Path
            The file.

        Returns
        -------
        Manipulator

        Raises
        ------
        InputError
            The file is missing, a folder, not UTF-8 or not JSON, or a field is missing
            or of the wrong type (the message names the file and the field).
        """
        path = Path(path)
        try:
            raw = path.read_bytes()
        except FileNotFoundError as exc:
            raise InputError(f"{path}: no manipulator description (manipulator.json)") from exc
        except IsADirectoryError as exc:
            raise InputError(f"{path}: expected a manipulator.json file, got a folder") from exc
        except OSError as exc:
            raise InputError(f"{path}: cannot read the manipulator description ({exc})") from exc
        try:
            text = raw.decode("utf-8-sig")
        except UnicodeDecodeError as exc:
            line = raw[: exc.start].count(b"\n") + 1
            raise InputError(
                f"{path}: line {line}: expected UTF-8 text, got byte 0x{raw[exc.start]:02x}"
            ) from exc
        try:
            d = json.loads(text)
        except json.JSONDecodeError as exc:
            raise InputError(f"{path}: line {exc.lineno}: not valid JSON ({exc.msg})") from exc
        except RecursionError as exc:
            raise InputError(
                f"{path}: expected a manipulator description, got JSON nested too deep"
            ) from exc
        return cls.from_dict(d, source=str(path))
