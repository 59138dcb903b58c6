"""Notebook 07's live rod in a real browser: frames drawn per second and the delay behind
the port, for the widget stacks that could draw it.

JupyterLab (``hallnb lab``, as tests/face/test_lab_browser.py starts it) in headless
Chromium; the simulated board ``hallsim://?segments=3`` at its real 90 Hz, every frame
through the strain networks in a :class:`hallnb.shape.live.LiveStream`; each stack is sent
the latest frame at most ``--fps`` times a second by a kernel thread and watched for
``--seconds``:

    anywidget   :class:`hallnb.face.interactive.LiveRod` (notebook 07's): a 2D canvas the
                browser draws, the rod projected in 3D and the strains beside it
    plotly      a plotly ``FigureWidget``: a ``Scatter3d`` rod and nine strain traces,
                updated in one ``batch_update`` per frame
    ipympl      a matplotlib figure (a 3D axes and three strain axes) on ipympl's canvas,
                ``draw_idle`` per frame (the kernel renders a PNG, the browser shows it)

Frames drawn: anywidget counts its draws, plotly its ``plotly_afterplot`` events, ipympl
the images put on its canvas. Delay, from the line's arrival at the port (the stream's
``time.time()``) to the drawing: anywidget and plotly carry the stamp with the frame
(plotly in its title); ipympl's stamp would be inside the PNG, so it is not measured.

    PYTHONPATH=. python benchmarks/bench_live_view.py [--seconds 10] [--fps 30] [--stacks ...]

Targets (issue 27): at least 20 frames drawn per second with three segments, the picture
at most 200 ms behind the board, no frame dropped by the estimator.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path

import nbformat
from nbformat.v4 import new_code_cell, new_notebook

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from tests.face import test_lab_browser as T  # noqa: E402 - the test's JupyterLab harness

SETUP = """
import threading, time
import numpy as np
from hallnb.face import steps_07
from hallnb.shape.live import LiveEstimator, LiveStream
port = "hallsim://?segments=3&seed=0"
rig = steps_07.rig_for(port)
net = steps_07.live_model(port, {model!r})
stream = LiveStream(port, LiveEstimator(net.model, rig))
FPS = {fps}
"""

STACKS = {
    "anywidget": """
from hallnb.face.interactive import live_or_static
view = live_or_static(stream, interactive=True, fps=FPS)
""",
    "plotly": """
import plotly.graph_objects as go
from plotly.subplots import make_subplots
sub = make_subplots(rows=3, cols=2, column_widths=[0.4, 0.6],
                    specs=[[{"type": "scene", "rowspan": 3}, {}], [None, {}], [None, {}]])
fw = go.FigureWidget(sub)
fw.add_trace(go.Scatter3d(x=[0], y=[0], z=[0], mode="lines", line={"width": 6}), row=1, col=1)
for i in range(3):
    for c in range(3):
        fw.add_trace(go.Scatter(x=[0], y=[0], mode="lines"), row=i + 1, col=2)
fw.update_layout(width=900, height=420, showlegend=False, title={"text": "0"},
                 scene={"xaxis": {"range": [-0.05, 0.25]}, "yaxis": {"range": [-0.15, 0.15]},
                        "zaxis": {"range": [-0.15, 0.15]}, "aspectmode": "cube"})
display(fw)
stream.start()
def pump():
    while stream.running or stream.snapshot(10**12).n_frames == 0:
        t0 = time.monotonic()
        s = stream.snapshot(max(0, stream.snapshot(10**12).n_frames - 900))
        if s.backbone is not None:
            bb = s.backbone
            with fw.batch_update():
                fw.data[0].x, fw.data[0].y, fw.data[0].z = bb[:, 0], bb[:, 1], bb[:, 2]
                for i in range(3):
                    for c in range(3):
                        fw.data[1 + 3 * i + c].x = s.history_t
                        fw.data[1 + 3 * i + c].y = s.history_q[:, i, c]
                fw.layout.title.text = f"{s.t_arrival * 1e3:.1f}"
        time.sleep(max(0.0, 1 / FPS - (time.monotonic() - t0)))
threading.Thread(target=pump, daemon=True).start()
""",
    "ipympl": """
import matplotlib.pyplot as plt
from hallnb.face.interactive import live_canvas
fig = plt.figure(figsize=(9, 4.2))
gs = fig.add_gridspec(3, 3)
ax = fig.add_subplot(gs[:, 0], projection="3d")
rod, = ax.plot([0, 0.24], [0, 0], [0, 0], lw=3)
ax.set_xlim(-0.05, 0.25); ax.set_ylim(-0.15, 0.15); ax.set_zlim(-0.15, 0.15)
lines = []
for i in range(3):
    a = fig.add_subplot(gs[i, 1:])
    a.set_ylim(-30, 30)
    lines.append([a.plot([0], [0])[0] for c in range(3)])
canvas = live_canvas(fig)
display(canvas)
stream.start()
def pump():
    while stream.running or stream.snapshot(10**12).n_frames == 0:
        t0 = time.monotonic()
        s = stream.snapshot(max(0, stream.snapshot(10**12).n_frames - 900))
        if s.backbone is not None:
            bb = s.backbone
            rod.set_data_3d(bb[:, 0], bb[:, 1], bb[:, 2])
            for i in range(3):
                for c in range(3):
                    lines[i][c].set_data(s.history_t, s.history_q[:, i, c])
                    lines[i][c].axes.set_xlim(s.history_t[0], s.history_t[-1] + 1e-3)
            canvas.draw_idle()
        time.sleep(max(0.0, 1 / FPS - (time.monotonic() - t0)))
threading.Thread(target=pump, daemon=True).start()
""",
}

# what the page says about each stack: frames drawn so far, the latest delay (ms)
PROBES = {
    "anywidget": """
const el = document.querySelector('.hallnb-rodview');
if (!el || !el.dataset.framesDrawn) return null;
return {drawn: +el.dataset.framesDrawn, delay: +el.dataset.delayMs, sent: +(el.dataset.sent || 0),
        received: +(el.dataset.received || 0), raf: +(el.dataset.animationFrames || 0),
        now: Date.now()};
""",
    "plotly": """
const gd = document.querySelector('.js-plotly-plot');
if (!gd || !gd.on) return null;
if (!window.__hb) {
  window.__hb = {drawn: 0, delay: NaN};
  gd.on('plotly_afterplot', () => {
    window.__hb.drawn += 1;
    const t = parseFloat(gd.layout.title && gd.layout.title.text);
    if (t > 0) window.__hb.delay = Date.now() - t;
  });
}
return {drawn: window.__hb.drawn, delay: window.__hb.delay, sent: 0, now: Date.now()};
""",
    "ipympl": """
const c = document.querySelector('.jupyter-matplotlib-canvas-div canvas');
if (!c) return null;
if (!window.__hb) {
  window.__hb = {drawn: 0};
  const orig = CanvasRenderingContext2D.prototype.drawImage;
  CanvasRenderingContext2D.prototype.drawImage = function (...a) {
    if (this.canvas.closest && this.canvas.closest('.jupyter-matplotlib-canvas-div'))
      window.__hb.drawn += 1;
    return orig.apply(this, a);
  };
}
return {drawn: window.__hb.drawn, delay: NaN, sent: 0, now: Date.now()};
""",
}


def _shutdown_kernels(lab) -> None:
    """Stop every kernel of the server: the next stack must not share the CPU with this one."""
    import urllib.request

    def call(method: str, path: str = "") -> bytes:
        req = urllib.request.Request(
            f"{lab.base}/api/kernels{path}?token={lab.token}", method=method
        )
        with urllib.request.urlopen(req, timeout=30) as r:
            return r.read()

    for k in json.loads(call("GET")):
        call("DELETE", "/" + k["id"])
    time.sleep(1.0)


def _browser():
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    opts = webdriver.ChromeOptions()
    opts.binary_location = T.CHROMIUM
    for arg in (
        "--headless=new",
        "--no-sandbox",
        "--disable-gpu",
        "--disable-dev-shm-usage",
        "--window-size=1400,1000",
        "--no-first-run",
        "--disable-extensions",
        "--host-resolver-rules=MAP * ~NOTFOUND, EXCLUDE 127.0.0.1",
        "--proxy-server=direct://",
        "--proxy-bypass-list=*",
    ):
        opts.add_argument(arg)
    return webdriver.Chrome(service=Service(T.CHROMEDRIVER), options=opts)


def measure(driver, lab, stack: str, seconds: float) -> dict:
    name = f"bench_{stack}.ipynb"
    T._run_all(driver, lab, name, [])
    probe = PROBES[stack]
    start = T._wait(f"{stack}: a first drawn frame", lambda: driver.execute_script(probe), 90, [])
    time.sleep(2.0)  # past the first frames
    start = driver.execute_script(probe)
    samples = []
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        time.sleep(0.2)
        samples.append(driver.execute_script(probe))
    last = samples[-1]
    dt = (last["now"] - start["now"]) / 1e3
    delays = [s["delay"] for s in samples if s["delay"] is not None and s["delay"] == s["delay"]]
    _shutdown_kernels(lab)
    driver.get("about:blank")
    rate = {k: (last[k] - start[k]) / dt for k in ("received", "raf") if last.get(k) is not None}
    return {
        "frames_received_per_s": rate.get("received"),
        "animation_frames_per_s": rate.get("raf"),
        "frames_drawn_per_s": (last["drawn"] - start["drawn"]) / dt,
        "frames_sent_per_s": (last["sent"] - start["sent"]) / dt if last["sent"] else None,
        "delay_ms_median": statistics.median(delays) if delays else None,
        "delay_ms_p95": sorted(delays)[int(0.95 * (len(delays) - 1))] if delays else None,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=10.0, help="watching time per stack (s)")
    ap.add_argument("--fps", type=float, default=30.0, help="the most frames sent a second")
    ap.add_argument("--stacks", nargs="+", default=list(STACKS), choices=list(STACKS))
    ap.add_argument("--json", default=None, help="write the results here too")
    args = ap.parse_args()

    with tempfile.TemporaryDirectory() as tmp:
        base = Path(tmp)
        lab = T.Lab(base)
        driver = None
        try:
            from hallnb.face import pipeline

            model = pipeline.ensure_models(3, quick=True, out_dir=lab.out)
            for stack in args.stacks:
                cells = [new_code_cell(SETUP.format(model=str(model), fps=args.fps))]
                cells.append(new_code_cell(STACKS[stack]))
                nb = new_notebook(
                    cells=cells,
                    metadata={"kernelspec": {"name": "python3", "display_name": "Python 3"}},
                )
                nbformat.write(nb, lab.notebooks / f"bench_{stack}.ipynb")
            driver = _browser()
            results = {}
            for stack in args.stacks:
                results[stack] = measure(driver, lab, stack, args.seconds)
                print(stack, json.dumps(results[stack]), flush=True)
        finally:
            if driver is not None:
                driver.quit()
            lab.stop()
    print(f"\nsent at most {args.fps:g} frames/s, watched {args.seconds:g} s per stack")
    print(f"{'stack':<10} {'drawn/s':>8} {'sent/s':>7} {'delay ms (median, p95)':>24}  page")
    for stack, r in results.items():
        sent = "" if r["frames_sent_per_s"] is None else f"{r['frames_sent_per_s']:.1f}"
        d = (
            "n/a"
            if r["delay_ms_median"] is None
            else f"{r['delay_ms_median']:.0f}, {r['delay_ms_p95']:.0f}"
        )
        page = ""
        if r["frames_received_per_s"] is not None:
            page = (
                f"  {r['frames_received_per_s']:.1f} frames/s came, "
                f"{r['animation_frames_per_s']:.1f} animation frames/s"
            )
        print(f"{stack:<10} {r['frames_drawn_per_s']:>8.1f} {sent:>7} {d:>24}{page}")
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=1))


if __name__ == "__main__":
    main()
