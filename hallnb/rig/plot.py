"""What the sensors saw: the field of each sensor against time, and how much it varied.

:func:`plot_fields` draws a whole take after the fact (from a
:class:`~hallnb.rig.board.capture.Capture` or arrays). :class:`LiveFieldPlot` draws the last
seconds while :func:`hallnb.rig.board.recorder.record` runs: pass its
:meth:`~LiveFieldPlot.on_event` and :meth:`~LiveFieldPlot.on_progress` to
``record`` (notebook 02 does so only in an interactive session,
:func:`hallnb.face.interactive.is_interactive`)::

    live = LiveFieldPlot()
    record_take(port, 10, out, on_event=live.on_event, progress=live.on_progress)

:func:`field_variation` is the distance of each sensor's (averaged) field vector from a
reference, for the Earth-field check of Sec. III (orientation alone against deformation).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import numpy as np

from hallnb.errors import InputError
from hallnb.rig.board.capture import Capture
from hallnb.rig.board.reader import BannerEvent, Frame

_AXES = ("x", "y", "z")
_COLOURS = ("tab:red", "tab:green", "tab:blue")


def _draw(fig: Any, t: np.ndarray, B: np.ndarray, title: str | None) -> Any:
    """Draw ``B (n, S, 3)`` tesla against ``t (n,)`` s on ``fig``, one row per sensor (mT)."""
    fig.clear()
    n_s = B.shape[1]
    fig.set_size_inches(8, 1.1 + 1.6 * n_s)
    axes = fig.subplots(n_s, 1, sharex=True, squeeze=False)[:, 0]
    for i, ax in enumerate(axes):
        for j in range(3):
            ax.plot(t, B[:, i, j] * 1e3, color=_COLOURS[j], lw=0.8, label=f"B{_AXES[j]}")
        ax.set_ylabel(f"sensor {i + 1}\nB (mT)")
        ax.grid(alpha=0.3)
    axes[0].legend(loc="upper right", ncol=3, fontsize="small")
    axes[-1].set_xlabel("board time (s)")
    if title:
        axes[0].set_title(title)
    return fig


def plot_fields(
    capture: Capture | np.ndarray,
    B: np.ndarray | None = None,
    *,
    max_points: int = 20_000,
    title: str | None = None,
) -> Any:
    """The field components of every sensor against board time, one panel per sensor.

    Parameters
    ----------
    capture : Capture or (n,) array
        A capture (its ``t_board_s`` and ``B`` are used), or the times (s).
    B : (n, n_sensors, 3) array, optional
        The field in tesla, when ``capture`` is the times.
    max_points : int
        At most this many points per line (every k-th frame beyond it).
    title : str, optional

    Returns
    -------
    matplotlib.figure.Figure
        Field in mT (x, y, z in red, green, blue).
    """
    import matplotlib.pyplot as plt

    if isinstance(capture, Capture):
        if B is not None:
            raise InputError("plot_fields: pass a Capture or (t, B), not both")
        t, B = capture.t_board_s, capture.B
    else:
        t = np.asarray(capture, dtype=float)
        if B is None:
            raise InputError("plot_fields: expected a Capture, or times and B (n, n_sensors, 3)")
        B = np.asarray(B, dtype=float)
    if t.ndim != 1 or B.ndim != 3 or B.shape[0] != t.shape[0] or B.shape[2] != 3:
        raise InputError(
            f"plot_fields: expected t (n,) and B (n, n_sensors, 3), got {t.shape} and {B.shape}"
        )
    if B.shape[1] == 0:
        raise InputError("plot_fields: B has no sensors")
    step = max(1, -(-t.size // int(max_points)))
    return _draw(plt.figure(), t[::step], B[::step], title)


class LiveFieldPlot:
    """A figure of the last ``window_s`` seconds of field, redrawn while recording.

    Parameters
    ----------
    window_s : float
        Board seconds shown.
    refresh_s : float
        Shortest wall time between redraws.
    display : callable, optional
        ``display(fig)`` shows the figure the first time and returns a handle with
        ``update(fig)``; default: IPython's ``display(..., display_id=True)`` when in
        IPython, else nothing is shown (the figure is still drawn).
    """

    def __init__(
        self,
        window_s: float = 10.0,
        refresh_s: float = 0.5,
        display: Callable[[Any], Any] | None = None,
    ) -> None:
        if not window_s > 0 or not refresh_s >= 0:
            raise InputError(
                f"LiveFieldPlot: expected window_s > 0 and refresh_s >= 0, got "
                f"{window_s!r}, {refresh_s!r}"
            )
        import matplotlib.figure

        self.window_s = float(window_s)
        self.refresh_s = float(refresh_s)
        self.figure = matplotlib.figure.Figure(figsize=(8, 4))
        self._display = display if display is not None else _ipython_display()
        self._handle: Any = None
        self._t: list[float] = []
        self._B: list[np.ndarray] = []
        self._last = -np.inf
        self.draws = 0

    def on_event(self, ev: object) -> None:
        """Keep the frames (pass as ``record(..., on_event=...)``); a reset starts over."""
        if isinstance(ev, Frame):
            self._t.append(ev.t_board_s)
            self._B.append(ev.B)
        elif isinstance(ev, BannerEvent) and ev.reset:
            self._t.clear()
            self._B.clear()

    def on_progress(self, _progress: object = None) -> None:
        """Redraw if ``refresh_s`` has passed (pass as ``record(..., progress=...)``)."""
        now = time.monotonic()
        if now - self._last >= self.refresh_s:
            self._last = now
            self.redraw()

    def data(self) -> tuple[np.ndarray, np.ndarray]:
        """``(t (n,), B (n, n_sensors, 3))`` of the window now shown."""
        if not self._t:
            return np.empty(0), np.empty((0, 0, 3))
        t = np.asarray(self._t)
        keep = t >= t[-1] - self.window_s
        first = int(np.argmax(keep))
        del self._t[:first], self._B[:first]  # older frames are never shown again
        return t[first:], np.stack(self._B)

    def redraw(self) -> None:
        t, B = self.data()
        if t.size == 0:
            return
        _draw(self.figure, t, B, f"last {self.window_s:g} s: {t.size} frames")
        self.draws += 1
        if self._display is None:
            return
        if self._handle is None:
            self._handle = self._display(self.figure)
        elif hasattr(self._handle, "update"):
            self._handle.update(self.figure)


def _ipython_display() -> Callable[[Any], Any] | None:
    import sys

    ipython = sys.modules.get("IPython")
    if ipython is None or ipython.get_ipython() is None:
        return None
    from IPython.display import display

    return lambda fig: display(fig, display_id=True)


def field_variation(B: np.ndarray, ref: np.ndarray | None = None, window: int = 1) -> np.ndarray:
    """Distance of each sensor's field from a reference, ``|mean_w B(t) - ref|``.

    The paper's Earth-field check (Sec. III-B) compares the field change that orientation
    alone causes (about 37 uT) with the average change that deformation causes (about
    1500 uT); this is the change, per sample and sensor. Take its maximum over a take
    with the rod turned but not deformed, and its mean over a take with deformation.

    Parameters
    ----------
    B : (n, n_sensors, 3) array
        Field in tesla (a capture's ``B``).
    ref : (n_sensors, 3) array, optional
        The reference field (T), e.g. the rod at rest; default: the mean of the first
        ``window`` samples.
    window : int
        Moving mean over this many consecutive samples before the distance (>= 1), so
        that sensor noise does not count as variation.

    Returns
    -------
    (n - window + 1, n_sensors) array
        Distances in tesla.
    """
    B = np.asarray(B, dtype=float)
    if B.ndim != 3 or B.shape[2] != 3:
        raise InputError(f"field_variation: expected B (n, n_sensors, 3), got {B.shape}")
    window = int(window)
    if not 1 <= window <= B.shape[0]:
        raise InputError(f"field_variation: window must be 1..{B.shape[0]}, got {window}")
    c = np.cumsum(np.concatenate([np.zeros((1, *B.shape[1:])), B]), axis=0)
    mean = (c[window:] - c[:-window]) / window
    ref = mean[0] if ref is None else np.asarray(ref, dtype=float)
    if ref.shape != B.shape[1:]:
        raise InputError(f"field_variation: expected ref {B.shape[1:]}, got {ref.shape}")
    return np.linalg.norm(mean - ref, axis=-1)


def earth_field_check(
    B_turned: np.ndarray, B_deformed: np.ndarray, window: int = 45
) -> tuple[np.ndarray, np.ndarray]:
    """The paper's Earth-field check (Sec. III-B): orientation alone against deformation.

    Parameters
    ----------
    B_turned : (n, n_sensors, 3) array
        Field (T) of a take in which the undeformed rod is turned (the simulator's
        ``rotate`` program), starting at rest in the usual orientation.
    B_deformed : (m, n_sensors, 3) array
        Field (T) of a take with deformation (the training take), same device.
    window : int
        Samples averaged against the sensor noise (45: 0.5 s at 90 Hz).

    Returns
    -------
    orientation, deformation : (n_sensors,) arrays
        Tesla: the largest change of the averaged field over ``B_turned`` from its first
        ``window`` samples (the rest value), and the mean change of ``B_deformed``
        (unaveraged) from that same rest value. The paper saw about 37 uT and 1500 uT.
    """
    B_turned = np.asarray(B_turned, dtype=float)
    rest = B_turned[:window].mean(0)
    orientation = field_variation(B_turned, rest, window=window).max(0)
    deformation = field_variation(B_deformed, rest).mean(0)
    return orientation, deformation
