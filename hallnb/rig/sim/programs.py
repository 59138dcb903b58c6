"""Actuation programs: the segment strains the tendons impose over time.

A program is a smooth function of time (mocap clock, s) that gives every segment's
commanded mean strain ``u (T, N, 3)`` (rad/m; torsion, bending y, bending z) and the
rotation of the clamp in the world (identity except for ``rotate``). The take seed varies
amplitudes, periods and phases; the shapes are those of the paper's experiments
(Sec. III-B, Sec. IV, Table III, Fig. 7). Outside ``[0, duration]`` the rod rests.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from hallnb.errors import InputError
from hallnb.kernels.lie import exp_so3
from hallnb.paper import TABLE1_RANGES

#: Programs per number of segments.
PROGRAMS: dict[int, tuple[str, ...]] = {
    1: ("train", "twist-circle", "rate", "rotate"),
    3: ("train", "cs-y", "cs-yz", "c-torsion", "s-torsion", "combined", "rate", "rotate"),
}

#: Strain limit of the training program (rad/m): Table I's range, approached softly.
TRAIN_LIMIT = TABLE1_RANGES["strain"][1]
#: Standard deviation of the training signal before the soft limit, as a fraction of it.
TRAIN_SPREAD = 0.4
#: Frequency band of the training signal (Hz): slow tendon motion.
TRAIN_BAND_HZ = (0.02, 0.35)
#: Sinusoids per training channel.
TRAIN_N_SINES = 8
#: Test-program amplitudes (rad/m): bending, torsion (stated guesses, inside Table I).
TEST_BENDING = {1: 20.0, 3: 12.0}
TEST_TORSION = {1: 20.0, 3: 10.0}
RAMP_S = 1.0
#: Straight rest at the start of a training take (s), at most a fifth of the take: the
#: reference pose from which the ground truth calibrates the base frame (Sec. III-B).
TRAIN_REST_S = 3.0


def default_seconds(program: str, segments: int) -> float:
    """Natural length of a program (s): 300 / 1500 s for training (the paper's 5 and 25
    minutes), the schedule's length for the test programs."""
    if program == "train":
        return 300.0 if segments == 1 else 1500.0
    return float(sum(d for d, _ in _schedule(program, segments, None)))


def _smooth_step(x: np.ndarray) -> np.ndarray:
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3 - 2 * x)


def _window(tau: np.ndarray, dur: float) -> np.ndarray:
    """1 inside, smooth ramps of RAMP_S at both ends (of a phase of length dur)."""
    r = min(RAMP_S, dur / 4)
    return _smooth_step(tau / r) * _smooth_step((dur - tau) / r)


def _bend(n: int, signs: np.ndarray, ky: np.ndarray, kz: np.ndarray) -> np.ndarray:
    out = np.zeros((*ky.shape, n, 3))
    out[..., 1] = ky[..., None] * signs
    out[..., 2] = kz[..., None] * signs
    return out


def _schedule(program: str, n: int, rng: np.random.Generator | None) -> list[_Phase]:
    """A test program as a list of phases.

    Parameters
    ----------
    program : str
        A test program of :data:`PROGRAMS` (not ``train``).
    n : int
        Number of segments (1 or 3).
    rng : numpy.random.Generator or None
        The take's generator, which varies amplitudes, periods and phases; None: the
        nominal schedule, without the take's variations.

    Returns
    -------
    list of (float, callable)
        ``(duration, f)`` per phase: its length (s) and ``f(tau) -> u (T, N, 3)``, the
        strains (rad/m) at times ``tau (T,)`` (s) from the phase's start.
    """
    jit = _jitter(rng)
    shapes = _Shapes(n, TEST_BENDING[n] * jit(), TEST_TORSION[n] * jit())
    build = _SCHEDULES.get(program)
    if build is None:
        raise InputError(f"program: unknown test program {program!r}")
    return build(shapes, jit, rng, program)


def _jitter(rng: np.random.Generator | None) -> Callable[[], float]:
    """A draw of a factor 1 +- 10 % per call (always 1 without ``rng``)."""
    return lambda: 1.0 if rng is None else 1.0 + 0.1 * rng.uniform(-1, 1)


#: One phase of a schedule: duration (s) and ``f(tau) -> u (T, N, 3)`` (rad/m).
_Phase = tuple[float, Callable[[np.ndarray], np.ndarray]]


@dataclass(frozen=True)
class _Shapes:
    """The phase shapes of the test programs, for ``n`` segments at bending amplitude ``A``
    and torsion amplitude ``At`` (rad/m)."""

    n: int
    A: float
    At: float

    @property
    def ones(self) -> np.ndarray:
        """All segments alike (a C shape)."""
        return np.ones(self.n)

    @property
    def s_signs(self) -> np.ndarray:
        """The proximal half one way, the distal half the other (an S shape)."""
        return np.where(np.arange(self.n) < self.n / 2, 1.0, -1.0)

    def zeros(self, tau: np.ndarray) -> np.ndarray:
        """The straight rod ``(T, N, 3)`` at times ``tau (T,)``."""
        return np.zeros((*tau.shape, self.n, 3))

    @property
    def rest(self) -> _Phase:
        """Two seconds straight."""
        return (2.0, self.zeros)

    def torsion(self, P: float, amp: float) -> Callable[[np.ndarray], np.ndarray]:
        """Torsion of every segment, ``amp sin(2 pi tau / P)``."""
        n = self.n

        def f(tau):
            u = np.zeros((*tau.shape, n, 3))
            u[..., 0] = (amp * np.sin(2 * np.pi * tau / P))[..., None]
            return u

        return f

    def bend_axis(
        self, P: float, signs: np.ndarray, axis_angle: float
    ) -> Callable[[np.ndarray], np.ndarray]:
        """Bending ``A sin(2 pi tau / P)`` about an axis at ``axis_angle`` (rad) from y."""
        n, A = self.n, self.A
        c, s = np.cos(axis_angle), np.sin(axis_angle)

        def f(tau):
            k = A * np.sin(2 * np.pi * tau / P)
            return _bend(n, signs, c * k, s * k)

        return f

    def circle(
        self, P: float, signs: np.ndarray, direction: float, dur: float, amp: float = 1.0
    ) -> Callable[[np.ndarray], np.ndarray]:
        """Bending of magnitude ``A amp`` whose direction turns once per ``P`` (s), ramped
        in and out over a phase of ``dur`` (s)."""
        n, A = self.n, self.A

        def f(tau):
            a = A * amp * _window(tau, dur)
            phi = direction * 2 * np.pi * tau / P
            return _bend(n, signs, a * np.cos(phi), a * np.sin(phi))

        return f


def _plus(f: Callable, g: Callable) -> Callable[[np.ndarray], np.ndarray]:
    """The sum of two phase shapes."""
    return lambda tau: f(tau) + g(tau)


def _twist_circle(
    sh: _Shapes, jit: Callable[[], float], rng: np.random.Generator | None, program: str
) -> list[_Phase]:
    """One segment: torsion back and forth, then a circle each way."""
    P = 10.0 * jit()
    Pc = 8.0 * jit()
    return [
        sh.rest,
        (2 * P, sh.torsion(P, sh.At)),
        sh.rest,
        (2 * Pc + 2, sh.circle(Pc, sh.ones, +1, 2 * Pc + 2)),
        (2 * Pc + 2, sh.circle(Pc, sh.ones, -1, 2 * Pc + 2)),
        sh.rest,
    ]


def _cs_y(
    sh: _Shapes, jit: Callable[[], float], rng: np.random.Generator | None, program: str
) -> list[_Phase]:
    """C, then S bending about y (Table III, first row)."""
    P = 8.0 * jit()
    return [
        sh.rest,
        (3 * P, sh.bend_axis(P, sh.ones, 0.0)),
        sh.rest,
        (3 * P, sh.bend_axis(P, sh.s_signs, 0.0)),
        sh.rest,
    ]


def _cs_yz(
    sh: _Shapes, jit: Callable[[], float], rng: np.random.Generator | None, program: str
) -> list[_Phase]:
    """C, then S bending about y and z: diagonal and circling (Table III, second row)."""
    P = 8.0 * jit()
    Pc = 10.0 * jit()
    return [
        sh.rest,
        (2 * P, sh.bend_axis(P, sh.ones, np.pi / 4)),
        (2 * Pc + 2, sh.circle(Pc, sh.ones, +1, 2 * Pc + 2)),
        sh.rest,
        (2 * P, sh.bend_axis(P, sh.s_signs, -np.pi / 4)),
        (2 * Pc + 2, sh.circle(Pc, sh.s_signs, -1, 2 * Pc + 2)),
        sh.rest,
    ]


def _circle_torsion(
    sh: _Shapes, jit: Callable[[], float], rng: np.random.Generator | None, program: str
) -> list[_Phase]:
    """C (``c-torsion``) or S (``s-torsion``) circling with torsion (Table III)."""
    signs = sh.ones if program == "c-torsion" else sh.s_signs
    Pc, Pt = 10.0 * jit(), 7.0 * jit()
    dur = 4 * Pc + 2
    return [sh.rest, (dur, _plus(sh.circle(Pc, signs, +1, dur), sh.torsion(Pt, sh.At))), sh.rest]


def _combined(
    sh: _Shapes, jit: Callable[[], float], rng: np.random.Generator | None, program: str
) -> list[_Phase]:
    """Every segment bends in its own rotating direction, with torsion: incommensurate
    periods so that the shapes do not repeat (Table III, last row)."""
    r = np.random.default_rng(0) if rng is None else rng
    periods = 6.0 + 6.0 * r.uniform(size=(sh.n, 3))
    phases = r.uniform(0, 2 * np.pi, size=(sh.n, 3))
    amps = np.array([sh.At, sh.A, sh.A])
    dur = 60.0

    def f(tau):
        w = _window(tau, dur)[..., None, None]
        return w * amps * np.sin(2 * np.pi * tau[..., None, None] / periods + phases)

    return [sh.rest, (dur, f), sh.rest]


def _rate(
    sh: _Shapes, jit: Callable[[], float], rng: np.random.Generator | None, program: str
) -> list[_Phase]:
    """The same bending about y at several speeds (Fig. 7)."""
    phases = []
    for P in (8.0, 4.0, 2.0, 1.0, 0.5):
        phases += [(3 * P, sh.bend_axis(P, sh.ones, 0.0)), (1.0, sh.rest[1])]
    return [sh.rest, *phases, sh.rest]


def _rotate(
    sh: _Shapes, jit: Callable[[], float], rng: np.random.Generator | None, program: str
) -> list[_Phase]:
    """The rod straight for 40 s while the clamp turns (:meth:`Motion.clamp_rotation`)."""
    return [(40.0, sh.zeros)]


#: The schedule of each test program.
_SCHEDULES: dict[str, Callable[..., list[_Phase]]] = {
    "twist-circle": _twist_circle,
    "cs-y": _cs_y,
    "cs-yz": _cs_yz,
    "c-torsion": _circle_torsion,
    "s-torsion": _circle_torsion,
    "combined": _combined,
    "rate": _rate,
    "rotate": _rotate,
}


@dataclass(frozen=True)
class Motion:
    """A program made concrete by a take seed; evaluate with :meth:`strains` and
    :meth:`clamp_rotation` at any times (s, mocap clock)."""

    program: str
    n_segments: int
    duration: float
    schedule: tuple = ()
    # training program: (N, 3, K) frequencies (Hz), phases (rad), amplitudes (rad/m)
    freqs: np.ndarray | None = None
    phases: np.ndarray | None = None
    amps: np.ndarray | None = None
    stretch: float = 1.0
    rotate_params: tuple[float, ...] = ()

    def strains(self, t: np.ndarray) -> np.ndarray:
        """Commanded segment-mean strains ``u (T, N, 3)`` (rad/m) at times ``t (T,)``."""
        t = np.asarray(t, dtype=float)
        n = self.n_segments
        inside = (t >= 0) & (t <= self.duration)
        if self.program == "train":
            amps, freqs, phases = self.amps, self.freqs, self.phases
            if amps is None or freqs is None or phases is None:
                raise InputError("Motion 'train': expected its freqs, phases and amps")
            rest = min(TRAIN_REST_S, 0.2 * self.duration)
            ta = t - rest
            x = np.einsum(
                "nck,tnck->tnc",
                amps,
                np.sin(2 * np.pi * freqs * ta[:, None, None, None] + phases),
            )
            u = TRAIN_LIMIT * np.tanh(x / TRAIN_LIMIT)
            w = _window(ta, self.duration - rest) * inside * (ta >= 0)
            return u * w[:, None, None]
        u = np.zeros((t.size, n, 3))
        tau = t / self.stretch
        start = 0.0
        for dur, f in self.schedule:
            m = (tau >= start) & (tau < start + dur) & inside
            if np.any(m):
                u[m] = f(tau[m] - start)
            start += dur
        return u

    def clamp_rotation(self, t: np.ndarray) -> np.ndarray:
        """Rotation ``(T, 3, 3)`` of the clamp in the world, applied about the clamp
        point (identity unless the program is ``rotate``)."""
        t = np.asarray(t, dtype=float)
        R = np.broadcast_to(np.eye(3), (t.size, 3, 3)).copy()
        if self.program != "rotate":
            return R
        yaw_amp, tilt_amp, tilt_az = self.rotate_params
        tau = np.clip(t / self.stretch, 0.0, 40.0)
        # 0-20 s: turn about the vertical (world Y) to +yaw and back through -yaw;
        # 20-40 s: tilt the rod by tilt_amp in a direction that turns once around
        yaw = yaw_amp * np.sin(2 * np.pi * np.clip(tau, 0, 20) / 20) * _window(tau, 20)
        tw = _window(np.clip(tau - 20, 0, 20), 20) * (tau > 20)
        az = tilt_az + 2 * np.pi * np.clip(tau - 20, 0, 20) / 20
        rv = np.zeros((t.size, 3))
        rv[:, 1] = yaw
        rv[:, 0] = tilt_amp * tw * np.cos(az)
        rv[:, 2] = tilt_amp * tw * np.sin(az)
        return exp_so3(rv)


def make_motion(
    program: str, n_segments: int, seconds: float | None, rng: np.random.Generator
) -> Motion:
    """Draw a concrete :class:`Motion` of ``program`` for a take (its ``rng``).

    ``seconds`` None gives the program's natural length; for a test program another
    length stretches (or compresses) its schedule in time.
    """
    if program not in PROGRAMS[n_segments]:
        raise InputError(
            f"program: expected one of {', '.join(PROGRAMS[n_segments])} for {n_segments} "
            f"segment(s), got {program!r}"
        )
    natural = default_seconds(program, n_segments)
    try:
        duration = float(natural if seconds is None else seconds)
    except (TypeError, ValueError, OverflowError):
        duration = float("nan")
    if not 0 < duration < np.inf:
        raise InputError(f"seconds: expected a finite duration > 0 (s), got {seconds!r}")
    if program == "train":
        shape = (n_segments, 3, TRAIN_N_SINES)
        lo, hi = np.log(TRAIN_BAND_HZ[0]), np.log(TRAIN_BAND_HZ[1])
        freqs = np.exp(rng.uniform(lo, hi, size=shape))
        phases = rng.uniform(0, 2 * np.pi, size=shape)
        amps = rng.rayleigh(size=shape)
        # each channel's standard deviation set to TRAIN_SPREAD * TRAIN_LIMIT
        amps *= TRAIN_SPREAD * TRAIN_LIMIT / np.sqrt(0.5 * np.sum(amps**2, -1, keepdims=True))
        return Motion(program, n_segments, duration, freqs=freqs, phases=phases, amps=amps)
    sched = tuple(_schedule(program, n_segments, rng))
    rot: tuple[float, ...] = ()
    if program == "rotate":
        rot = (
            float(np.deg2rad(150.0) * (1 + 0.1 * rng.uniform(-1, 1))),
            float(np.deg2rad(30.0) * (1 + 0.1 * rng.uniform(-1, 1))),
            float(rng.uniform(0, 2 * np.pi)),
        )
    natural = float(sum(d for d, _ in sched))
    return Motion(
        program, n_segments, duration, schedule=sched, stretch=duration / natural, rotate_params=rot
    )
