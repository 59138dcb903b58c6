"""Board sessions: a capture cut at the board's resets, each session aligned on the mocap
frames on its own, and the check that a take's ``serial.log`` and ``motive.csv`` are of
one recording (docs/groundtruth.md, "Board resets" and "Is it the same take?")."""

from __future__ import annotations

import itertools
import warnings
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from hallnb.data._take_strains import _MocapStrains, _refuse_or_warn
from hallnb.data.clock import ClockMap, estimate_clock_map
from hallnb.errors import HallnbWarning, InputError
from hallnb.kernels.manipulator import Manipulator


@dataclass(frozen=True, eq=False)
class BoardSession:
    """The sensor lines between two resets of the board (``serial.log``, docs/data.md).

    A reset (a second banner, or ``seq`` running backwards) restarts the board's
    ``seq`` and ``micros()``, so each session has its own clock map to Motive's.

    Attributes
    ----------
    rows : (k,) int array
        The session's frames in the capture (``read_capture``'s order).
    line : int or None
        The 1-based line of ``serial.log`` where the reset that starts it is (its banner;
        its first data line after a reset without one); None for the first session.
    span_s : float
        Board time from its first line to its last (s).
    clock : ClockMap or None
        Its clock map; None where it is too short to align (:data:`MIN_SESSION_S`).
    """

    rows: np.ndarray
    line: int | None
    span_s: float
    clock: ClockMap | None = None

    def where(self) -> str:
        """``"board reset at line N"`` (or ``"the first board session"``).

        Returns
        -------
        str
        """
        return (
            "the first board session" if self.line is None else f"board reset at line {self.line}"
        )


#: Shortest board session (s) that :func:`process_take` aligns on its own after a reset;
#: a shorter one is left out of the table with a warning.
MIN_SESSION_S = 10.0


#: Below this correlation of the field with its model in the tracked strains
#: (:attr:`ClockMap.correlation`) :func:`process_take` refuses a take unless forced.
MIN_CLOCK_CORRELATION = 0.95


#: Below this correlation :func:`process_take` warns (docs/groundtruth.md).
WARN_CLOCK_CORRELATION = 0.98


#: Above this hold-out misfit of the field model (:attr:`ClockMap.holdout_misfit`)
#: :func:`process_take` refuses a take unless forced: its ``serial.log`` and ``motive.csv``
#: are not of the same take (docs/groundtruth.md, measured on the simulator).
MAX_HOLDOUT_MISFIT = 0.5


#: Above this hold-out misfit :func:`process_take` warns.
WARN_HOLDOUT_MISFIT = 0.3


#: The hold-out misfit is checked on takes (board sessions) whose sensor lines and mocap
#: frames both span at least this long (s); on shorter ones a take's own files fail it
#: too (docs/groundtruth.md).
MIN_HOLDOUT_S = 10.0


#: The largest hold-out misfit of a take's own files measured on the simulator, and the
#: smallest of the files of two takes whose motions are not alike (docs/groundtruth.md),
#: quoted in the messages.
RIGHT_HOLDOUT_MAX = 0.22


WRONG_HOLDOUT_MIN = 0.57


def _check_correlation(
    clock: ClockMap,
    serial: Path,
    motive: Path,
    limits: tuple[float, float],
    force: bool,
    session: str,
    span_s: float,
) -> None:
    """Refuse (or, forced, warn about) a take whose field does not follow its strains, or
    whose field model does not carry over from one part of the take to another (the two
    files are not of the same take); warn where either is short of the usual."""
    r, h = clock.correlation, clock.holdout_misfit
    if span_s < MIN_HOLDOUT_S:  # too short for the test: a take's own files fail it too
        h = float("nan")
    min_correlation, h_max = limits
    refuse, warn = [], []
    if np.isfinite(r) and r < min_correlation:
        refuse.append(
            f"the field does not follow the tracked strains (expected a correlation of at "
            f"least {min_correlation:g} of the field with its model in the strains at the "
            f"clock map, got {r:.3f})"
        )
    elif np.isfinite(r) and r < WARN_CLOCK_CORRELATION:
        warn.append(
            f"the field follows the tracked strains less well than usual (correlation "
            f"{r:.3f}, below {WARN_CLOCK_CORRELATION:g})"
        )
    holdout = (
        f"an affine model of the field in the tracked strains, fitted on two thirds of the "
        f"take, leaves {h:.0%} of the field's variance in the other third unexplained"
    )
    if np.isfinite(h) and h > h_max:
        refuse.append(
            f"{holdout} (expected at most {h_max:.0%}; on the simulator a take's own files "
            f"leave at most {RIGHT_HOLDOUT_MAX:.0%}, the files of two takes {WRONG_HOLDOUT_MIN:.0%}"
            " or more unless their motions are alike; docs/groundtruth.md)"
        )
    elif np.isfinite(h) and h > min(WARN_HOLDOUT_MISFIT, h_max):
        warn.append(f"{holdout} (usually at most {WARN_HOLDOUT_MISFIT:.0%})")
    if not refuse and not warn:
        return
    tail = ": are they of the same take?" if refuse else "; check that they are of the same take"
    what = f"{serial}{session} and {motive}: " + "; ".join(refuse + warn) + tail
    _refuse_or_warn(what, bool(refuse), force, stacklevel=3)


def _board_sessions(cap, t_board: np.ndarray, serial: Path) -> list[BoardSession]:
    """The capture cut at every board reset (``cap.segment`` changes), each session with
    the line of ``serial.log`` where its reset is."""
    seg = np.asarray(cap.segment)
    n = seg.size
    starts = np.flatnonzero(np.diff(seg) != 0) + 1 if n else np.zeros(0, int)
    bounds = [0, *starts.tolist(), n]
    lines = _reset_lines(cap, starts, serial) if starts.size else []
    out = []
    for i, (a, b) in enumerate(itertools.pairwise(bounds)):
        span = float(t_board[b - 1] - t_board[a]) if b > a else 0.0
        out.append(BoardSession(np.arange(a, b), None if i == 0 else lines[i - 1], span))
    return out


def _reset_lines(cap, starts: np.ndarray, serial: Path) -> list[int | None]:
    """The 1-based line of ``serial.log`` of each reset before the frames ``starts``: the
    last banner between the previous session's first line and the session's first data
    line, or that data line itself (a reset whose banner was lost)."""
    data = serial.read_bytes()
    out: list[int | None] = []
    pos = 0
    for k in starts:
        # the first frame of a session: seq and t_us as printed (unwrapping starts there)
        at = data.find(b"$%d,%d," % (int(cap.seq[k]), int(cap.t_us[k])), pos)
        if at < 0:
            out.append(None)
            continue
        banner = data.rfind(b"# hallnb-fw", pos, at)
        mark = banner if banner >= 0 else at
        out.append(data.count(b"\n", 0, mark) + 1)
        pos = at + 1
    return out


def _align_sessions(
    man: Manipulator,
    st: _MocapStrains,
    t_board: np.ndarray,
    B: np.ndarray,
    t_mocap: np.ndarray,
    sessions: list[BoardSession],
    clock_args: tuple,
    limits: tuple[float, float],
    force: bool,
    serial: Path,
    motive: Path,
) -> list[BoardSession]:
    """Each board session's own clock map (docs/groundtruth.md, "Board resets"): sessions
    of :data:`MIN_SESSION_S` or more are aligned on the mocap frames from where the
    previous one ended; shorter ones are left out with a warning."""
    done = []
    lower = float(t_mocap[0])  # no session starts before the previous one ended
    for s in sessions:
        if s.span_s < MIN_SESSION_S:
            warnings.warn(
                f"{serial}: {s.where() if s.line is not None else 'before the first reset'}: "
                f"the {s.span_s:.1f} s of sensor lines of this board session "
                f"({s.rows.size} samples) are too short to align on their own (at least "
                f"{MIN_SESSION_S:g} s) and are left out of the table",
                HallnbWarning,
                stacklevel=3,
            )
            done.append(s)
            lower += s.span_s
            continue
        m0 = int(np.searchsorted(t_mocap, lower - 1.0))
        if t_mocap.size - m0 < 10:
            raise InputError(
                f"{serial}: {s.where()}: {motive} ends before this board session starts"
            )
        sub = replace(st, q=st.q[m0:], motion=st.motion[m0:])
        ts = t_board[s.rows]
        cm = _estimate_take_clock(man, sub, ts, B[s.rows], t_mocap[m0:], *clock_args)
        label = f" ({s.where()}, board session {len(done) + 1} of {len(sessions)})"
        span = min(s.span_s, float(np.ptp(t_mocap)))
        _check_correlation(cm, serial, motive, limits, force, label, span)
        done.append(replace(s, clock=cm))
        lower = float(cm.to_mocap(ts[-1]))
    if all(s.clock is None for s in done):
        raise InputError(
            f"{serial}: {sessions[1].where()}: no board session is long enough to align on "
            f"its own (at least {MIN_SESSION_S:g} s; got "
            f"{', '.join(f'{s.span_s:.1f}' for s in sessions)} s)"
        )
    return done


def _session_times(
    sessions: list[BoardSession], t_board: np.ndarray
) -> tuple[ClockMap, np.ndarray, np.ndarray, np.ndarray]:
    """The rows of the aligned sessions, their Motive times through each session's own map,
    and their times on the first aligned session's board clock (the table's ``t``: one
    clock for the whole take, increasing across the resets), with that session's map."""
    aligned = [(s.rows, s.clock) for s in sessions if s.clock is not None]
    ref = aligned[0][1]
    rows = np.concatenate([r for r, _ in aligned])
    tq = np.concatenate([c.to_mocap(t_board[r]) for r, c in aligned])
    t_table = ref.to_board(tq)
    return ref.with_first_line(float(t_table[0])), rows, t_table, tq


def _session_of_rows(sessions: list[BoardSession], rows: np.ndarray) -> np.ndarray:
    """The 0-based board session of each capture row in ``rows`` (the sessions cut the
    capture in order)."""
    of = np.concatenate([np.full(s.rows.size, i, np.int16) for i, s in enumerate(sessions)])
    return of[rows]


def _checked_limit(value: float, name: str, lo: float, hi: float, expected: str) -> float:
    """A limit of the same-take check (``min_correlation``, ``max_holdout_misfit``) as a
    float in ``[lo, hi]``, or an :class:`InputError` saying what was ``expected``."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        v = float("nan")
    if not lo <= v <= hi:
        raise InputError(f"{name}: expected {expected}, got {value!r}")
    return v


def _estimate_take_clock(
    man: Manipulator,
    st: _MocapStrains,
    t_board: np.ndarray,
    B: np.ndarray,
    t_mocap: np.ndarray,
    clock_max_strain: float,
    drift_ppm: float | None,
    drift_from: str | None,
    clock_options: dict | None,
) -> ClockMap:
    """The clock map of a take: the field matched to a polynomial in the strains of each
    sensor's own segment (:func:`estimate_clock_map`)."""
    seg_of_sensor, _ = man.rod.segment_of(np.asarray(man.sensor_s, dtype=float))
    q_m = st.q
    feats = q_m.reshape(q_m.shape[0], -1).copy()
    # frames with implausible strains (a wrong minimum) would only blur the model
    feats[np.any(np.abs(feats) > clock_max_strain, axis=1)] = np.nan
    opts = {
        "features": feats,
        "feature_groups": [[3 * j, 3 * j + 1, 3 * j + 2] for j in seg_of_sensor],
        "drift_ppm": drift_ppm,
        "drift_from": drift_from,
        **(clock_options or {}),
    }
    return estimate_clock_map(t_board, B, t_mocap, st.motion, **opts)
