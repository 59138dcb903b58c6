"""The figures of the face: the live plot of ``hallnb live --plot``. The only face module
that imports matplotlib.
"""

from __future__ import annotations

import matplotlib.pyplot as plt
import numpy as np


class LivePlot:
    """Tip position (estimated, true) and strains over time, redrawn a few times a second
    (``hallnb live --plot``).

    Parameters
    ----------
    n_seg : int
        Segments of the rod.
    with_truth : bool
        Draw the simulator's true tip as well (a ``hallsim://`` board).
    window : int
        Samples kept and drawn.
    """

    def __init__(self, n_seg: int, with_truth: bool, window: int = 900) -> None:
        plt.ion()
        self.fig, (self.ax_tip, self.ax_q) = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
        self.ax_tip.set_ylabel("tip (mm)")
        self.ax_q.set_ylabel("strain (rad/m)")
        self.ax_q.set_xlabel("board time (s)")
        self.window = window
        self.t: list[float] = []
        self.tip: list[np.ndarray] = []
        self.true: list[np.ndarray] = []
        self.q: list[np.ndarray] = []
        self.with_truth = with_truth
        self.n_seg = n_seg

    def add(self, t: float, tip: np.ndarray, q: np.ndarray, true: np.ndarray | None) -> None:
        """Append one sample: board time ``t`` (s), ``tip`` (3,) m, strains ``q`` (N, 3)
        rad/m and the true tip (3,) m or None."""
        for lst, v in ((self.t, t), (self.tip, tip), (self.q, q.ravel()), (self.true, true)):
            lst.append(v)
            del lst[: max(0, len(lst) - self.window)]

    def draw(self) -> None:
        """Redraw the window's samples."""
        t = np.asarray(self.t)
        self.ax_tip.cla()
        self.ax_q.cla()
        tip = 1e3 * np.asarray(self.tip)
        for a, c in enumerate("rgb"):
            self.ax_tip.plot(t, tip[:, a], c, label=f"{'xyz'[a]} est")
            if self.with_truth and all(v is not None for v in self.true):
                self.ax_tip.plot(t, 1e3 * np.asarray(self.true)[:, a], c + "--", label="true")
        self.ax_tip.legend(loc="upper left", fontsize=7, ncol=3)
        self.ax_q.plot(t, np.asarray(self.q))
        plt.pause(0.001)
