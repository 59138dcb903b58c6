"""Widgets in a live notebook, static figures under papermill and nbmake.

A notebook cell that explores something with sliders calls :func:`slider_or_static`::

    from hallnb.face.interactive import slider_or_static

    def show(k1=0.0, k2=10.0, k3=0.0):          # returns a matplotlib Figure
        ...

    view = slider_or_static(show, k1=(-30, 30, 0.5), k2=(-30, 30, 0.5, 10.0),
                            k3=(-30, 30, 0.5), save_as="01_rod_and_field")

In JupyterLab this shows three sliders and redraws the figure as they move; under
``hallnb reproduce``, papermill or nbmake it draws the figure once at the default values
and (with ``save_as``) saves it through :func:`hallnb.face.outputs.save_figure`, so the
executed notebook and ``figures/`` hold a static picture.

A slider that must answer at once passes ``update(fig, **values)`` as well, a function
that changes the figure ``plot_fn`` drew in place (``set_data`` and friends, no new
figure)::

    view = slider_or_static(show_strain, update=move_strain, k1=(-30, 30, 0.5), ...)

In a live notebook the figure is then drawn once on matplotlib's interactive canvas
(ipympl, a widget: the 3D axes turn with the mouse), and each slider move calls
``update`` and redraws that canvas, while the slider is dragged as well; without
``update`` each move draws a new figure and shows it as a PNG.

When a session is interactive, and the progress bars that follow the same switch:
:mod:`hallnb.progress`.
"""

from __future__ import annotations

import functools
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

from hallnb.errors import InputError
from hallnb.progress import is_interactive


def _spec(name: str, spec: Any) -> tuple[Any, Any]:
    """(widget abbreviation, default value) of one range."""
    if isinstance(spec, tuple):
        if len(spec) not in (2, 3, 4) or not all(
            isinstance(v, (int, float)) and not isinstance(v, bool) for v in spec
        ):
            raise InputError(
                f"range {name}={spec!r}: expected (min, max), (min, max, step) or "
                "(min, max, step, default) numbers"
            )
        lo, hi = spec[0], spec[1]
        if not lo < hi:
            raise InputError(f"range {name}={spec!r}: expected min < max")
        default = spec[3] if len(spec) > 3 else (lo + hi) / 2
        if all(isinstance(v, int) for v in spec[:3]) and len(spec) < 4:
            default = (lo + hi) // 2
        if not lo <= default <= hi:
            raise InputError(f"range {name}={spec!r}: default {default} outside [{lo}, {hi}]")
        return spec, default
    if isinstance(spec, list):
        if not spec:
            raise InputError(f"range {name}=[]: expected at least one option")
        return spec, spec[0]
    return spec, spec  # a fixed value


def _widget(name: str, spec: Any, default: Any, continuous: bool = False) -> Any:
    import ipywidgets as w

    if isinstance(spec, tuple):
        lo, hi = spec[0], spec[1]
        is_int = all(isinstance(v, int) for v in spec)
        step = spec[2] if len(spec) > 2 else (1 if is_int else (hi - lo) / 100)
        cls = w.IntSlider if is_int else w.FloatSlider
        return cls(
            value=default, min=lo, max=hi, step=step, description=name, continuous_update=continuous
        )
    if isinstance(spec, list):
        return w.Dropdown(options=spec, value=default, description=name)
    return w.fixed(spec)


def slider_or_static(
    plot_fn: Callable[..., Any],
    *,
    update: Callable[..., Any] | None = None,
    interactive: bool | None = None,
    save_as: str | None = None,
    out_dir: str | Path | None = None,
    **ranges: Any,
) -> Any:
    """Sliders in a live notebook, else one static figure at the default values.

    Parameters
    ----------
    plot_fn : callable
        ``plot_fn(**values) -> matplotlib.figure.Figure``; called with one value per
        range.
    update : callable, optional
        ``update(fig, **values)``: show ``values`` on the figure ``fig`` that
        ``plot_fn`` returned, in place. In a live notebook with ipympl the figure is
        then drawn once on an interactive canvas that each slider move redraws (sliders
        follow the drag); without it, each move calls ``plot_fn`` and shows a new PNG.
        Not called in the static mode.
    interactive : bool, optional
        Force the mode; default :func:`is_interactive`.
    save_as : str, optional
        Save the figure at the default values as ``figures/<save_as>.png``
        (:func:`hallnb.face.outputs.save_figure`, into ``out_dir``), in both modes.
    **ranges
        ``name=(min, max[, step[, default]])`` for a slider (ints give an integer
        slider), ``name=[options]`` for a drop-down, anything else for a fixed value.

    Returns
    -------
    ipywidgets.interactive or matplotlib.figure.Figure
        The widget (interactive; with ``update`` its last child is the figure's canvas)
        or the figure at the default values (static). Either has been displayed already
        when running in IPython; assign the result.
    """
    specs = {k: _spec(k, v) for k, v in ranges.items()}
    defaults = {k: d for k, (_, d) in specs.items()}
    if not (is_interactive() if interactive is None else bool(interactive)):
        fig = _saved(plot_fn(**defaults), save_as, out_dir)
        _show(fig)
        return fig
    if update is not None:
        view = _live_canvas_view(plot_fn, update, specs, defaults, save_as, out_dir)
    else:
        import ipywidgets

        if save_as is not None:
            _close(_saved(plot_fn(**defaults), save_as, out_dir))
        widgets = {k: _widget(k, spec, d) for k, (spec, d) in specs.items()}
        view = ipywidgets.interactive(lambda **values: _show(plot_fn(**values)), **widgets)
    _display(view)
    return view


#: Widest live canvas (pixels): a notebook's output area, where a wider one is cut off.
MAX_CANVAS_PX = 960


def live_canvas(fig: Any, max_width_px: float = MAX_CANVAS_PX) -> Any:
    """Put a matplotlib figure on an interactive ipympl canvas (a widget).

    The figure leaves pyplot (the inline backend does not show it as a PNG as well) and
    its dpi shrinks so that it is at most ``max_width_px`` wide on screen;
    ``fig.canvas.draw_idle()`` redraws the canvas in the notebook.
    """
    from ipympl.backend_nbagg import Canvas, FigureManager

    _close(fig)
    width_px = fig.get_figwidth() * fig.dpi
    if width_px > max_width_px:
        fig.set_dpi(fig.dpi * max_width_px / width_px)
    canvas = Canvas(fig)
    FigureManager(canvas, 0)
    canvas.header_visible = False
    canvas.footer_visible = False
    canvas.resizable = False
    canvas.toolbar_position = "right"
    return canvas


def _live_canvas_view(
    plot_fn: Callable[..., Any],
    update: Callable[..., Any],
    specs: dict[str, tuple[Any, Any]],
    defaults: dict[str, Any],
    save_as: str | None,
    out_dir: str | Path | None,
) -> Any:
    """Sliders over one ipympl canvas that ``update`` changes in place."""
    import ipywidgets

    fig = _saved(plot_fn(**defaults), save_as, out_dir)
    canvas = live_canvas(fig)
    shown = dict(defaults)

    def apply(**values: Any) -> None:
        if values == shown:  # ipywidgets.interactive calls once at the start
            return
        update(fig, **values)
        shown.clear()
        shown.update(values)
        canvas.draw_idle()

    widgets = {k: _widget(k, spec, d, continuous=True) for k, (spec, d) in specs.items()}
    view = ipywidgets.interactive(apply, **widgets)
    view.children = (*view.children, canvas)
    return view


def _display(obj: Any) -> bool:
    """Display ``obj`` in IPython; whether it was (never outside IPython)."""
    ipython = sys.modules.get("IPython")
    if ipython is None or ipython.get_ipython() is None:
        return False
    from IPython.display import display

    display(obj)
    return True


def _saved(fig: Any, save_as: str | None, out_dir: str | Path | None) -> Any:
    """``fig``, saved as ``figures/<save_as>.png`` first where ``save_as`` is given."""
    if save_as is not None:
        from hallnb.face.outputs import save_figure

        save_figure(fig, save_as, out_dir)
    return fig


def _show(fig: Any) -> None:
    """Show a figure once in IPython (none outside it)."""
    if fig is not None and _display(fig):
        _close(fig)


def _close(fig: Any) -> None:
    """Detach a figure from pyplot so the inline backend does not show it a second time."""
    plt = sys.modules.get("matplotlib.pyplot")
    if plt is not None:
        plt.close(fig)


# ============================================================================ the live rod
#: The browser side of :class:`RodView`, an anywidget ES module (``rodview.js`` beside this
#: file): the rod in 3D (an orthographic view that turns with the mouse) and the strains
#: beside it, drawn on a 2D canvas as each frame comes (the strains at most 10 times a
#: second), and at the next animation frame while the mouse turns it. The root element
#: carries ``data-frames-drawn``, ``data-seq``, ``data-t-board``, ``data-delay-ms`` (the
#: time from the line's arrival at the port to its picture), ``data-received`` (frames that
#: came) and ``data-animation-frames`` (the browser's animation frames) for tests and
#: benchmarks.
_ROD_VIEW_ESM = Path(__file__).with_name("rodview.js")


@functools.cache
def _rod_view_class() -> Any:
    """The :class:`RodView` widget class (built on first use: anywidget is imported then)."""
    import anywidget
    import traitlets

    class RodView(anywidget.AnyWidget):
        """The rod in 3D and its strains beside it, redrawn as frames arrive."""

        _esm = _ROD_VIEW_ESM
        frame = traitlets.Dict().tag(sync=True)
        length = traitlets.Float(0.24).tag(sync=True)
        segments = traitlets.Int(3).tag(sync=True)
        history_s = traitlets.Float(10.0).tag(sync=True)
        strain_limit = traitlets.Float(30.0).tag(sync=True)
        width = traitlets.Int(900).tag(sync=True)
        height = traitlets.Int(420).tag(sync=True)

    return RodView


def _frame_message(state: Any, since: int) -> dict[str, Any]:
    """What the browser draws of a :class:`hallnb.shape.live.LiveState`: the backbone, the
    strain rows from ``since`` on ``[t, q...]`` and the stamps of the latest frame."""
    import numpy as np

    rows = np.concatenate(
        [state.history_t[:, None], state.history_q.reshape(len(state.history_t), -1)], axis=1
    )
    return {
        "backbone": np.round(state.backbone, 5).tolist(),
        "rows": np.round(rows, 3).tolist(),
        "start": int(state.start),
        "n_frames": int(state.n_frames),
        "seq": int(state.seq),
        "t_board": float(state.t_board_s),
        "t_arrival_ms": float(state.t_arrival * 1e3),
        "dropped": int(state.dropped_lines),
    }


class LiveRod:
    """A live view of a :class:`hallnb.shape.live.LiveStream`: the rod and its strains
    (:func:`live_or_static` builds it), with Start and Stop buttons.

    A thread sends the stream's latest frame to the browser at most ``fps`` times a
    second (the stream itself estimates every frame); the browser draws each at its next
    animation frame and says how far behind the port the picture is.

    Attributes
    ----------
    widget : ipywidgets.VBox
        The buttons, a status line and the drawing (:attr:`view`).
    view : RodView
        The drawing (an anywidget).
    """

    def __init__(self, stream: Any, *, fps: float = 30.0, history_s: float = 10.0) -> None:
        import threading

        import ipywidgets as w

        if not fps > 0:
            raise InputError(f"fps: expected frames per second > 0, got {fps!r}")
        self.stream = stream
        self.fps = float(fps)
        est = stream.estimator
        self.view = _rod_view_class()(
            length=float(est.rod.total_length),
            segments=int(est.rod.n_segments),
            history_s=float(history_s),
        )
        self.start_button = w.Button(description="Start", icon="play")
        self.stop_button = w.Button(description="Stop", icon="stop")
        self.status = w.HTML("stopped")
        self.start_button.on_click(lambda _: self.start())
        self.stop_button.on_click(lambda _: self.stop())
        self.widget = w.VBox(
            [w.HBox([self.start_button, self.stop_button, self.status]), self.view]
        )
        self._halt = threading.Event()
        self._pump: threading.Thread | None = None
        self.messages = 0

    def start(self) -> None:
        """Start the stream (opening the port) and the sending thread."""
        import threading

        self.stream.start()
        if self._pump is not None and self._pump.is_alive():
            return
        self._halt.clear()
        self._pump = threading.Thread(target=self._send, name="hallnb-live-view", daemon=True)
        self._pump.start()
        self.status.value = f"reading {self.stream.port}"

    def stop(self) -> None:
        """Stop sending and reading (the port is closed)."""
        self._halt.set()
        self.stream.stop()
        if self._pump is not None:
            self._pump.join(5)
        s = self.stream.snapshot(10**12)
        self.status.value = f"stopped after {s.n_frames} frames" + (
            f" ({s.error})" if s.error else ""
        )

    def _send(self) -> None:
        import time

        period = 1.0 / self.fps
        since = 0
        while not self._halt.is_set():
            t0 = time.monotonic()
            state = self.stream.snapshot(since)
            if state.backbone is not None and state.n_frames > since:
                msg = _frame_message(state, since)
                self.messages += 1
                msg["sent"] = self.messages
                self.view.frame = msg
                since = state.n_frames
            if not state.running and state.n_frames <= since:
                if state.error:
                    self.status.value = f"stopped: {state.error}"
                break
            self._halt.wait(max(0.0, period - (time.monotonic() - t0)))


def live_or_static(
    stream: Any,
    *,
    seconds: float = 3.0,
    interactive: bool | None = None,
    autostart: bool = True,
    fps: float = 30.0,
    save_as: str | None = None,
    out_dir: str | Path | None = None,
) -> Any:
    """The rod live in a notebook, else a few seconds recorded and one static figure.

    Parameters
    ----------
    stream : hallnb.shape.live.LiveStream
        The board and its estimator.
    seconds : float
        Static mode: how long to record (s).
    interactive : bool, optional
        Force the mode; default :func:`is_interactive`.
    autostart : bool
        Live mode: start reading at once (else on the Start button).
    fps : float
        Live mode: the most frames a second sent to the browser.
    save_as : str, optional
        Static mode: save the figure as ``figures/<save_as>.png`` (into ``out_dir``).

    Returns
    -------
    LiveRod or matplotlib.figure.Figure
        The live view (displayed; its ``widget``), or the static figure of the last frame
        and the recorded strains (displayed when running in IPython).
    """
    live = is_interactive() if interactive is None else bool(interactive)
    if live:
        view = LiveRod(stream, fps=fps)
        _display(view.widget)
        if autostart:
            view.start()
        return view
    from hallnb.shape.plot import live_figure

    fig = _saved(
        live_figure(stream.run(seconds), stream.estimator.rod.n_segments), save_as, out_dir
    )
    _show(fig)
    return fig
