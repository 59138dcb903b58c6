"""Is the rig wired right? A few seconds of a board at rest, checked row by row.

:func:`check_rig` reads a board (any pyserial URL: ``/dev/ttyACM0``, ``hallsim://``,
``hallemu://``) for ``seconds`` with the rod at rest, and :func:`evaluate` turns what it
read into a :class:`RigCheck`: one :class:`CheckRow` per check, each ``PASS``, ``WARN`` or
``FAIL`` with the measured value, the expected one and what to do. ``hallnb check`` prints
the table; notebook 07 shows it. The checks, in order (docs/acquisition.md, "Checking a
new rig"):

- the banner: protocol version, the sensor settings, the sensor count and addresses
  against ``manipulator.json``;
- the stream: the board's rate against the banner's, damaged lines, missing frames,
  resets, stalls; per sensor the ``! i2c`` lines naming it and its status bytes (ERROR,
  RS, SED);
- per sensor at rest: the noise per axis against the datasheet's for the banner's
  settings (:attr:`hallnb.physics.mlx90393.MLX90393Settings.datasheet_noise_rms`); whether
  the rod rested; the field against what ``manipulator.json``'s ``magnet_layout`` predicts
  at zero strain (magnitude and direction: a flipped or missing magnet, one too close
  that saturates, one too far to stand out of the Earth's field);
- per sensor, the headroom: the largest field component over the strains the rod may take
  (``max_strain_rad_per_m``, else Table I's +-30 rad/m) against the sensor's range at its
  gain.

The thresholds and the rows are in :mod:`hallnb.rig.board.grading`; each row's ``expected``
column states the threshold it used.
"""

from __future__ import annotations

import importlib
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from hallnb.errors import InputError, ProtocolError
from hallnb.kernels.manipulator import Manipulator
from hallnb.rig.board.banner import Banner
from hallnb.rig.board.reader import ReaderCounters

PASS, WARN, FAIL = "PASS", "WARN", "FAIL"
_RANK = {PASS: 0, WARN: 1, FAIL: 2}


# ============================================================================ reading
@dataclass
class BoardReading:
    """What a board sent during a check (arrays over the accepted frames).

    Attributes
    ----------
    port : str
        The port read.
    seconds : float
        The time the check was given (s).
    elapsed_s : float
        Wall time spent reading, port opening and banner wait included (s).
    banner : Banner or None
        The last banner; None if none came.
    error : str or None
        Why reading stopped early (no banner, the port failed), or None.
    seq, t_us : (n,) int64
        Unwrapped sequence counter and board time (us).
    segment : (n,) int64
        The segment of each frame (+1 at each reset).
    status : (n, S) int64
        Status bytes.
    counts : (n, S, 3) int64
        Counts after the RES offset.
    B : (n, S, 3) float
        Field (T), the banner's scale.
    t_host : (n,) float
        Host time (s since the port opened) at which each frame was read.
    diagnostics : list of str
        The ``! `` lines, without the ``! ``.
    counters : ReaderCounters
        The reader's counters at the end (before the last, cut line).
    stalls : int
        Silences longer than the driver's stall timeout.
    """

    port: str
    seconds: float
    elapsed_s: float = 0.0
    banner: Banner | None = None
    error: str | None = None
    seq: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    t_us: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    segment: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    status: np.ndarray = field(default_factory=lambda: np.zeros((0, 0), np.int64))
    counts: np.ndarray = field(default_factory=lambda: np.zeros((0, 0, 3), np.int64))
    B: np.ndarray = field(default_factory=lambda: np.zeros((0, 0, 3)))
    t_host: np.ndarray = field(default_factory=lambda: np.zeros(0))
    diagnostics: list[str] = field(default_factory=list)
    counters: ReaderCounters = field(default_factory=ReaderCounters)
    stalls: int = 0

    @property
    def n_frames(self) -> int:
        """Accepted frames."""
        return int(self.seq.size)


def read_board(
    port: str,
    seconds: float = 10.0,
    *,
    baudrate: int | None = None,
    reset: bool = True,
    stall_timeout: float = 1.0,
) -> BoardReading:
    """Read a board for ``seconds``, opening the port and waiting for its banner included.

    Parameters
    ----------
    port : str
        Device path or pyserial URL.
    seconds : float
        The whole time to spend (s), > 0.
    baudrate : int, optional
        Default :data:`hallnb.rig.board.driver.DEFAULT_BAUD`.
    reset : bool
        Toggle DTR if no banner comes by itself within half the banner wait.
    stall_timeout : float
        Silence that counts as a stall (s).

    Returns
    -------
    BoardReading
        With ``error`` set (and no frames) when the port does not open or no banner comes.
    """
    if not (np.isfinite(seconds) and seconds > 0):
        raise InputError(f"seconds: expected a duration > 0 s, got {seconds!r}")
    t0 = time.monotonic()  # the driver's imports (pandas, for the reader) count as opening
    from hallnb.rig.board.driver import DEFAULT_BAUD, Disconnected, Driver
    from hallnb.rig.board.reader import BannerEvent, Diagnostic, Frame

    out = BoardReading(port=port, seconds=float(seconds))
    frames: list[tuple] = []
    drv = Driver(
        port,
        DEFAULT_BAUD if baudrate is None else int(baudrate),
        reset=reset,
        banner_timeout=max(0.2, 0.6 * seconds),
        stall_timeout=min(stall_timeout, max(0.1, seconds / 3)),
    )
    try:
        drv.connect()
        out.banner = drv.wait_banner()
        left = seconds - (time.monotonic() - t0)
        for ev in drv.events(seconds=max(0.0, left)):
            if isinstance(ev, Frame):
                frames.append((ev, time.monotonic() - t0))
            elif isinstance(ev, BannerEvent):
                out.banner = ev.banner
            elif isinstance(ev, Diagnostic):
                out.diagnostics.append(ev.text)
            elif isinstance(ev, Disconnected):  # (stalls: the driver counts them)
                out.error = f"the port failed: {ev.reason}"
    except ProtocolError as exc:
        out.error = str(exc)
    finally:
        out.counters = drv.counters.copy()
        out.stalls = drv.stalls
        drv.close()
        out.elapsed_s = time.monotonic() - t0
    _fill_frames(out, frames)
    return out


def _fill_frames(out: BoardReading, frames: list[tuple]) -> None:
    """The frames of the last sensor count (a reset may change it) as arrays."""
    if not frames:
        return
    n = len(frames[-1][0].status)
    frames = [(f, t) for f, t in frames if len(f.status) == n]
    out.seq = np.array([f.seq for f, _ in frames], np.int64)
    out.t_us = np.array([f.t_us for f, _ in frames], np.int64)
    out.segment = np.array([f.segment for f, _ in frames], np.int64)
    out.status = np.array([f.status for f, _ in frames], np.int64).reshape(-1, n)
    out.counts = np.array([f.counts for f, _ in frames], np.int64).reshape(-1, n, 3)
    out.B = np.array([f.B for f, _ in frames], float).reshape(-1, n, 3)
    out.t_host = np.array([t for _, t in frames], float)


# ============================================================================ the result
@dataclass(frozen=True)
class CheckRow:
    """One check: what was measured against what was expected.

    Parameters
    ----------
    check : str
        What is checked (``banner``, ``rate``, ``noise``, ...).
    sensor : int or None
        The sensor (1 = the first in the banner), or None for the whole board.
    status : {"PASS", "WARN", "FAIL"}
    measured, expected : str
        The values, with units.
    action : str
        What to do about it ("" when it passes).
    """

    check: str
    sensor: int | None
    status: str
    measured: str
    expected: str
    action: str = ""


@dataclass(frozen=True)
class RigCheck:
    """The rows of a rig check and what they were computed from.

    Attributes
    ----------
    rows : tuple of CheckRow
    reading : BoardReading
    manipulator : Manipulator or None
    B_rest : (S, 3) array or None
        The median field at rest per sensor (T).
    noise : (S, 3) array or None
        The measured noise per sensor and axis (T).
    """

    rows: tuple[CheckRow, ...]
    reading: BoardReading
    manipulator: Manipulator | None = None
    B_rest: np.ndarray | None = None
    noise: np.ndarray | None = None

    @property
    def ok(self) -> bool:
        """True when no row fails."""
        return all(r.status != FAIL for r in self.rows)

    @property
    def worst(self) -> str:
        """The worst status of all rows."""
        return max((r.status for r in self.rows), key=_RANK.__getitem__, default=PASS)

    def failed(self) -> list[CheckRow]:
        """The rows that fail."""
        return [r for r in self.rows if r.status == FAIL]

    def warned(self) -> list[CheckRow]:
        """The rows that warn."""
        return [r for r in self.rows if r.status == WARN]

    def find(self, check: str, sensor: int | None = None) -> list[CheckRow]:
        """The rows of one check (of one sensor, where given)."""
        return [r for r in self.rows if r.check == check and (sensor is None or r.sensor == sensor)]

    def to_dataframe(self):
        """The rows as a pandas DataFrame (columns as :class:`CheckRow`'s fields).

        Returns
        -------
        pandas.DataFrame
        """
        import pandas as pd

        return pd.DataFrame(
            [
                {
                    "check": r.check,
                    "sensor": "" if r.sensor is None else r.sensor,
                    "result": r.status,
                    "measured": r.measured,
                    "expected": r.expected,
                    "what to do": r.action,
                }
                for r in self.rows
            ]
        )

    def table(self, width: int = 0) -> str:
        """The rows as a text table, then a summary line.

        Parameters
        ----------
        width : int
            Cut the ``what to do`` column to fit this many characters per line (0: no
            limit).

        Returns
        -------
        str
        """
        head = ("check", "sensor", "result", "measured", "expected", "what to do")
        cells = [
            (r.check, "" if r.sensor is None else str(r.sensor), r.status, r.measured, r.expected)
            for r in self.rows
        ]
        w = [max([len(h)] + [len(c[i]) for c in cells]) for i, h in enumerate(head[:5])]

        def line(c: tuple, action: str) -> str:
            text = "  ".join(v.ljust(w[i]) for i, v in enumerate(c)) + "  " + action
            if width and len(text) > width:
                text = text[: max(width - 3, 0)] + "..."
            return text.rstrip()

        out = [line(head[:5], head[5])]
        out += [line(c, r.action) for c, r in zip(cells, self.rows)]
        n = {s: sum(r.status == s for r in self.rows) for s in (PASS, WARN, FAIL)}
        rd = self.reading
        out.append(
            f"{rd.port}: {rd.n_frames} frames in {rd.elapsed_s:.1f} s; {n[PASS]} pass, "
            f"{n[WARN]} warn, {n[FAIL]} fail: {'FAIL' if n[FAIL] else 'OK'}"
        )
        return "\n".join(out)

    def __str__(self) -> str:
        return self.table()


# ============================================================================ the checks
def check_rig(
    port: str,
    manipulator: Manipulator | str | Path | None = None,
    seconds: float = 10.0,
    *,
    baudrate: int | None = None,
    reset: bool = True,
) -> RigCheck:
    """Read a board at rest for ``seconds`` and check it (module doc).

    Parameters
    ----------
    port : str
        Device path or pyserial URL.
    manipulator : Manipulator, path or None
        The rig (``manipulator.json``); None: for ``hallsim://`` the simulated device's,
        otherwise the checks against the rig file are skipped (a WARN row says so).
    seconds : float
        How long to read, port opening and banner included (s).
    baudrate : int, optional
        The port's baud rate.
    reset : bool
        Toggle DTR if the banner does not come by itself.

    Returns
    -------
    RigCheck
    """
    man = None if manipulator is None else _manipulator(manipulator, port)  # a bad file: now
    # the field model (Magpylib, a slow import) loads while the board is read
    threading.Thread(target=importlib.import_module, args=(_MAGNETICS,), daemon=True).start()
    reading = read_board(port, seconds, baudrate=baudrate, reset=reset)
    if man is None:  # the simulated device's (its simulator is loaded by now)
        man = _manipulator(None, port)
    from hallnb.rig.board.grading import evaluate

    return evaluate(reading, man)


_MAGNETICS = "hallnb.physics.magnetics"


def _manipulator(manipulator: Manipulator | str | Path | None, port: str) -> Manipulator | None:
    if isinstance(manipulator, Manipulator):
        return manipulator
    if manipulator is not None:
        return Manipulator.load(manipulator)
    if port.startswith("hallsim://"):
        from hallnb.rig.board.protocol_hallsim import parse_url
        from hallnb.rig.sim import make_device

        o = parse_url(port)
        return make_device(o["segments"], o["device_seed"]).manipulator
    return None
