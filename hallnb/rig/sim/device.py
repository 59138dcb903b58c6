"""A simulated rig: the manipulator as built, its sensors, its board and its mocap.

Everything that stays the same from one take to the next lives here and is fixed by the
``device_seed``: the fabrication errors of every sensor/magnet pair, the board's clock
drift, where the rod is clamped in the mocap world, how the true strain varies along each
segment, and how the mocap rigid-body frames sit on the rod. Defaults and their sources
are listed in docs/simulator.md.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields, replace

import numpy as np

from hallnb.errors import InputError
from hallnb.kernels.lie import exp_so3
from hallnb.kernels.manipulator import DEFAULT_MARKER_LAYOUT, MARKER_LAYOUTS, Manipulator
from hallnb.physics.magnetics import (
    EARTH_FIELD_WORLD,
    RIG_LAYOUT,
    Layout,
    placement_from_layout,
)
from hallnb.physics.mlx90393 import STATUS_SM, MLX90393Settings

#: Rotation from the rod's base frame (x along the rod) to the mocap world (Y up) when the
#: rod hangs down from its clamp: local x -> world -Y, local y -> world +X, local z -> +Z.
R_HANGING = np.array([[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
#: The same for a rod standing up: local x -> world +Y, local y -> world -X, local z -> +Z.
R_STANDING = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])


@dataclass(frozen=True)
class DeviceParams:
    """Every parameter of a simulated rig (SI units). See docs/simulator.md for sources.

    Fabrication errors are drawn once per device (``device_seed``) from zero-mean normal
    distributions with the standard deviations ``*_std``.
    """

    segments: int = 3
    segment_length: float | None = None  # None: 0.05 m (one segment) or 0.08 m (three)
    marker_layout: str = DEFAULT_MARKER_LAYOUT
    layout: Layout = RIG_LAYOUT
    settings: MLX90393Settings = field(default_factory=MLX90393Settings)
    address_base: int = 0x0C
    # fabrication error of each sensor/magnet pair
    h_std: float = 0.1e-3
    d_std: float = 0.15e-3
    theta_std: float = float(np.deg2rad(2.0))
    polarization_rel_std: float = 0.02
    sensor_rot_std: float = float(np.deg2rad(1.5))
    magnet_rot_std: float = float(np.deg2rad(1.5))
    sensor_s_std: float = 0.3e-3
    # strain profile along each segment (the tendon model, docs/simulator.md)
    profile_slope_bending: float = 0.12
    profile_slope_torsion: float = 0.08
    profile_coef_std: float = 0.04
    n_substeps: int = 8
    n_gap_substeps: int = 4
    # board
    rate_hz: float = 90.0
    clock_drift_ppm: float | None = None  # None: drawn N(0, clock_drift_ppm_std)
    clock_drift_ppm_std: float = 50.0
    micros_at_start: int = 0
    boot_delay_s: float = 0.5
    setup_s: float = 0.03
    timestamp_jitter_us: int = 8
    trigger_spacing_s: float = 100e-6
    status_ok: int = STATUS_SM | 0x02
    error_bit_on_clip: bool = False
    # the operator: the recorder opens the port this long before Motive starts (uniform
    # range, s) and stops this long after the mocap take ends
    open_before_s: tuple[float, float] = (1.0, 3.0)
    serial_tail_s: float = 1.0
    # where the rod is clamped in the mocap world (Y up)
    rod_direction: str = "down"
    clamp_position: tuple[float, float, float] = (0.0, 1.2, 0.0)
    clamp_position_std: float = 5e-3
    clamp_tilt_std: float = float(np.deg2rad(1.0))
    earth_field: tuple[float, ...] = tuple(float(v) for v in EARTH_FIELD_WORLD)
    # mocap
    mocap_rate_hz: float = 100.0
    marker_noise_range: tuple[float, float] = (0.1e-3, 0.3e-3)
    body_marker_noise: float = 0.15e-3
    body_n_markers: int = 4
    base_body_radius: float = 25e-3
    tip_body_radius: float = 12e-3
    # where Motive put the rigid bodies' frames on the rod frames they stand for (drawn per
    # device, docs/simulator.md): pivots anywhere in a ball of body_pivot_max (the markers'
    # centroid); the Tip body's axes turned about a random axis by up to tip_body_turn_max;
    # the Base body's likewise by up to base_body_turn_max (None: that with markers, 0 for
    # one segment, whose bending axes are the clamp's), then by N(0, base_body_rot_std)
    # per axis
    body_pivot_max: float = 10e-3
    tip_body_turn_max: float = float(np.deg2rad(30.0))
    base_body_turn_max: float | None = None
    base_body_rot_std: float = float(np.deg2rad(0.3))
    # the first Frame number of a Motive export (uniform integers in [lo, hi), per take)
    mocap_first_frame: tuple[int, int] = (1000, 200_000)
    marker_occlusion_rate_hz: float = 0.05
    body_occlusion_rate_hz: float = 0.01
    occlusion_median_s: float = 0.1
    occlusion_max_s: float = 1.0

    def __post_init__(self) -> None:
        if self.segments not in (1, 3):
            raise InputError(f"segments: expected 1 or 3, got {self.segments!r}")
        if self.rod_direction not in ("down", "up"):
            raise InputError(f"rod_direction: expected 'down' or 'up', got {self.rod_direction!r}")
        if self.marker_layout not in MARKER_LAYOUTS:
            raise InputError(
                f"marker_layout: expected one of {sorted(MARKER_LAYOUTS)}, "
                f"got {self.marker_layout!r}"
            )
        if not self.rate_hz > 0 or not self.mocap_rate_hz > 0:
            raise InputError("rate_hz, mocap_rate_hz: expected > 0 Hz")
        if not 0 <= int(self.micros_at_start) < 2**32:
            raise InputError(f"micros_at_start: expected a uint32, got {self.micros_at_start}")
        if self.n_substeps < 1 or self.n_gap_substeps < 1:
            raise InputError("n_substeps, n_gap_substeps: expected >= 1")
        lo, hi = self.marker_noise_range
        if not 0 <= lo <= hi:
            raise InputError(f"marker_noise_range: expected 0 <= lo <= hi, got {lo}, {hi}")
        lo, hi = self.mocap_first_frame
        if not 0 <= int(lo) < int(hi):
            raise InputError(f"mocap_first_frame: expected 0 <= lo < hi, got {lo}, {hi}")
        for name in ("body_pivot_max", "tip_body_turn_max", "base_body_rot_std"):
            if not getattr(self, name) >= 0:
                raise InputError(f"{name}: expected >= 0, got {getattr(self, name)!r}")


@dataclass(frozen=True)
class SimDevice:
    """One simulated rig as built: nominal description plus its drawn imperfections.

    Attributes
    ----------
    params : DeviceParams
    device_seed : int
    manipulator : Manipulator
        The nominal description (what ``manipulator.json`` says).
    layouts : tuple of Layout
        The true layout of each pair, fabrication errors included.
    sensor_s : (N,) array
        True arc length of each sensor (m); the nominal one is mid-segment.
    profile : (N, 3, 2) array
        Legendre coefficients (P1, P2) of the strain profile of each segment and strain
        component (docs/simulator.md).
    clock_drift_ppm : float
        Board clock rate error against the mocap clock (ppm).
    R_clamp, p_clamp : (3, 3), (3,) arrays
        Pose of the rod's base frame in the mocap world at rest.
    base_body_offset, tip_body_offset : (4, 4) arrays
        Pose of the Base / Tip rigid-body frames relative to the rod's base / tip frames
        (where Motive put the body frames: pivot at the markers' centroid, axes where the
        user left them); in the truth file only, never in ``manipulator.json``.
    """

    params: DeviceParams
    device_seed: int
    manipulator: Manipulator
    layouts: tuple[Layout, ...]
    sensor_s: np.ndarray
    profile: np.ndarray
    clock_drift_ppm: float
    R_clamp: np.ndarray
    p_clamp: np.ndarray
    base_body_offset: np.ndarray
    tip_body_offset: np.ndarray

    @property
    def n_segments(self) -> int:
        return self.manipulator.n_segments

    @property
    def addresses(self) -> tuple[int, ...]:
        return tuple(self.params.address_base + i for i in range(self.n_segments))

    @property
    def settings(self) -> MLX90393Settings:
        return self.params.settings

    @property
    def earth_field(self) -> np.ndarray:
        return np.asarray(self.params.earth_field, dtype=float)

    def fabrication_dict(self) -> dict[str, np.ndarray]:
        """The true layouts as arrays (one row per pair), for the truth file."""
        names = ("h", "d", "theta", "polarization", "sensor_rotvec", "magnet_rotvec")
        out = {k: np.array([getattr(x, k) for x in self.layouts]) for k in names}
        return {**out, "sensor_s": np.asarray(self.sensor_s)}


def _in_ball(rng: np.random.Generator, radius: float) -> np.ndarray:
    """A point drawn uniformly in a ball of ``radius`` about the origin ``(3,)``."""
    d = rng.normal(size=3)
    return d / np.linalg.norm(d) * radius * rng.uniform() ** (1 / 3)


def _turn(rng: np.random.Generator, max_angle: float) -> np.ndarray:
    """A rotation about a uniformly drawn axis by an angle uniform in [0, max_angle]."""
    axis = rng.normal(size=3)
    return exp_so3(axis / np.linalg.norm(axis) * rng.uniform(0, max_angle))


def _body_offsets(
    rng: np.random.Generator, p: DeviceParams, markers: bool
) -> tuple[np.ndarray, np.ndarray]:
    """Poses of the Base and Tip rigid bodies in the rod's base and tip frames (4, 4)."""
    base, tip = np.eye(4), np.eye(4)
    turn = p.base_body_turn_max
    if turn is None:
        turn = p.tip_body_turn_max if markers else 0.0
    base[:3, :3] = _turn(rng, turn) @ exp_so3(rng.normal(size=3) * p.base_body_rot_std)
    base[:3, 3] = _in_ball(rng, p.body_pivot_max)
    tip[:3, :3] = _turn(rng, p.tip_body_turn_max)
    tip[:3, 3] = _in_ball(rng, p.body_pivot_max)
    return base, tip


def check_seed(seed: object, name: str) -> int:
    """A seed as an ``int``: a non-negative integer (not a bool, not a float).

    Parameters
    ----------
    seed : object
        The value given.
    name : str
        What it is, named in the error.

    Returns
    -------
    int
    """
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise InputError(f"{name}: expected a non-negative integer, got {seed!r}")
    return int(seed)


def make_device(segments: int, device_seed: int = 0, **overrides: object) -> SimDevice:
    """Build a simulated rig: ``segments`` (1 or 3), fabrication errors from ``device_seed``.

    Parameters
    ----------
    segments : int
        1 (the paper's 50 mm rod with a Tip rigid body) or 3 (3 x 80 mm, five markers).
    device_seed : int
        Seed of everything that belongs to the device rather than to a take.
    **overrides
        Any field of :class:`DeviceParams` (for example ``micros_at_start=2**32 - 10**6``,
        ``clock_drift_ppm=0.0``, ``h_std=0.0``).

    Returns
    -------
    SimDevice
        The rig as built, its imperfections drawn in a fixed order from ``device_seed``.
    """
    device_seed = check_seed(device_seed, "device_seed")
    params = _device_params(segments, overrides)
    rng = np.random.default_rng([device_seed, 0xDE71CE])
    man = _nominal_manipulator(params)
    n = man.n_segments
    layouts = tuple(_fabricated_layout(rng, params) for _ in range(n))
    sensor_s = np.asarray(man.sensor_s) + rng.normal(size=n) * params.sensor_s_std
    profile = _strain_profile(rng, params, n)
    drift = _clock_drift(rng, params)
    R_clamp, p_clamp = _clamp_pose(rng, params)
    base_off, tip_off = _body_offsets(rng, params, man.markers is not None)
    return SimDevice(
        params=params,
        device_seed=int(device_seed),
        manipulator=man,
        layouts=layouts,
        sensor_s=sensor_s,
        profile=profile,
        clock_drift_ppm=float(drift),
        R_clamp=R_clamp,
        p_clamp=p_clamp,
        base_body_offset=base_off,
        tip_body_offset=tip_off,
    )


def _device_params(segments: int, overrides: dict[str, object]) -> DeviceParams:
    """The rig's parameters: the defaults with ``overrides``, each a field's name."""
    names = {f.name for f in fields(DeviceParams)}
    bad = sorted(set(overrides) - names)
    if bad:
        raise InputError(
            f"make_device: unknown parameter(s) {bad}; expected fields of DeviceParams"
        )
    return DeviceParams(segments=int(segments), **overrides)  # type: ignore[arg-type]


def _nominal_manipulator(params: DeviceParams) -> Manipulator:
    """The rig's nominal description: one 50 mm segment or three of 80 mm by default."""
    if params.segments == 1:
        man = Manipulator.one_segment(params.segment_length or 0.05)
    else:
        man = Manipulator.three_segment(params.segment_length or 0.08, params.marker_layout)
    return replace(man, magnet_layout=(placement_from_layout(params.layout),))


def _fabricated_layout(rng: np.random.Generator, params: DeviceParams) -> Layout:
    """One sensor/magnet pair as built: the nominal layout with its fabrication errors."""
    nominal = params.layout
    return replace(
        nominal,
        h=max(0.0, nominal.h + rng.normal() * params.h_std),
        d=nominal.d + rng.normal() * params.d_std,
        theta=float(np.clip(nominal.theta + rng.normal() * params.theta_std, 0, np.pi / 2)),
        polarization=nominal.polarization * (1 + rng.normal() * params.polarization_rel_std),
        sensor_rotvec=tuple(
            np.asarray(nominal.sensor_rotvec) + rng.normal(size=3) * params.sensor_rot_std
        ),
        magnet_rotvec=tuple(
            np.asarray(nominal.magnet_rotvec) + rng.normal(size=3) * params.magnet_rot_std
        ),
    )


def _strain_profile(rng: np.random.Generator, params: DeviceParams, n: int) -> np.ndarray:
    """Legendre coefficients ``(n, 3, 2)`` of the strain profile along each segment."""
    # P1 slope (taper + tendon friction) and P2 curvature
    slope = np.array(
        [params.profile_slope_torsion, params.profile_slope_bending, params.profile_slope_bending]
    )
    profile = np.empty((n, 3, 2))
    profile[..., 0] = slope + rng.normal(size=(n, 3)) * params.profile_coef_std
    profile[..., 1] = rng.normal(size=(n, 3)) * params.profile_coef_std
    return profile


def _clock_drift(rng: np.random.Generator, params: DeviceParams) -> float:
    """The board clock's rate error (ppm): the given one, else the drawn one (drawn always)."""
    drift_drawn = rng.normal() * params.clock_drift_ppm_std
    return drift_drawn if params.clock_drift_ppm is None else params.clock_drift_ppm


def _clamp_pose(rng: np.random.Generator, params: DeviceParams) -> tuple[np.ndarray, np.ndarray]:
    """Rotation ``(3, 3)`` and position ``(3,)`` (m) of the rod's base frame in the world."""
    R0 = R_HANGING if params.rod_direction == "down" else R_STANDING
    R_clamp = exp_so3(rng.normal(size=3) * params.clamp_tilt_std) @ R0
    p_clamp = np.asarray(params.clamp_position) + rng.normal(size=3) * params.clamp_position_std
    return R_clamp, p_clamp
