"""The notebooks' sliders and live rod in a real JupyterLab, driven by headless Chromium.

``hallnb lab`` starts JupyterLab on copies of notebooks 01, 05 and 07 (a temporary folder,
so nothing is saved into the checkout), on a free localhost port, with temporary Jupyter
and IPython folders and ``HALLNB_INTERACTIVE=1`` in the server's environment, so that
its kernels (this venv's Python) build the widgets. Chromium, through Debian's
chromedriver and selenium, opens a notebook, runs all its cells at their quick defaults,
moves a slider with the keyboard and checks that the figure's canvas changed, comparing
PNG screenshots of it before and after (saved under the test's temporary folder). For
notebook 07 nothing is pressed: the rod of the simulated board must move by itself, and
the test reports the frames drawn per second and the delay from a line's arrival at the
port to its picture (the page's ``data-*`` stamps of :class:`hallnb.face.interactive.LiveRod`).

Chromium and chromedriver come from Debian's ``chromium`` and ``chromium-driver``,
installed by ``firmware/install-tools.sh`` (the README's second command, ``.ci/run``).
Without them these tests fail, naming the script; ``HALLNB_SKIP_BROWSER=1`` skips them
instead. The browser may reach 127.0.0.1 only (every other host name is unresolvable),
and the server is stopped at the end.
"""

from __future__ import annotations

import contextlib
import json
import os
import queue
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
CHROMIUM = "/usr/bin/chromium"
CHROMEDRIVER = "/usr/bin/chromedriver"
INSTALL = "firmware/install-tools.sh"
NOTEBOOKS = ("01_layout_design.ipynb", "05_shape_reconstruction.ipynb", "07_live.ipynb")
RUN_TIMEOUT_S = 240.0  # all cells of one notebook at its quick defaults (05: ~40 s alone)

#: after the notebooks, on their worker: the lab's kernels start from their outputs
pytestmark = [pytest.mark.slow, pytest.mark.notebooks, pytest.mark.xdist_group("notebooks")]


def _require_browser() -> None:
    if os.environ.get("HALLNB_SKIP_BROWSER", "").strip().lower() in ("1", "true", "yes", "on"):
        pytest.skip("HALLNB_SKIP_BROWSER is set: the JupyterLab browser tests are skipped")
    missing = [p for p in (CHROMIUM, CHROMEDRIVER) if not Path(p).is_file()]
    if missing:
        pytest.fail(
            f"{' and '.join(missing)} not found: run `bash {INSTALL}` (Debian's chromium and "
            "chromium-driver, as root or with sudo; CI runs it), or set HALLNB_SKIP_BROWSER=1"
        )
    try:
        import selenium  # noqa: F401
    except ImportError:
        pytest.fail('selenium is not installed: pip install -e ".[test]"')


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _jupyter_folders(base: Path) -> dict[str, str]:
    """Temporary Jupyter/IPython folders, with the settings the browser test needs."""
    env = {}
    for var, name in (
        ("JUPYTER_CONFIG_DIR", "config"),
        ("JUPYTER_DATA_DIR", "data"),
        ("JUPYTER_RUNTIME_DIR", "runtime"),
        ("IPYTHONDIR", "ipython"),
    ):
        (base / name).mkdir(parents=True)
        env[var] = str(base / name)
    config = base / "config"
    # window.jupyterapp for the commands; no news or update checks (nothing but localhost)
    lab = {
        "LabApp": {
            "expose_app_in_browser": True,
            "news_url": None,
            "check_for_updates_class": "jupyterlab.NeverCheckForUpdate",
        }
    }
    (config / "jupyter_lab_config.json").write_text(json.dumps(lab))
    settings = config / "lab" / "user-settings" / "@jupyterlab"
    for rel, value in (
        # every cell in the DOM, so off-screen outputs are rendered too
        ("notebook-extension/tracker.jupyterlab-settings", {"windowingMode": "none"}),
        ("docmanager-extension/plugin.jupyterlab-settings", {"autosave": False}),
        ("apputils-extension/notification.jupyterlab-settings", {"fetchNews": "false"}),
    ):
        path = settings / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(value))
    env["JUPYTER_PLATFORM_DIRS"] = "1"
    return env


class Lab:
    """A ``hallnb lab`` server on a temporary folder; :meth:`stop` ends it."""

    def __init__(self, base: Path, start_from: Path | None = None) -> None:
        self.notebooks = base / "notebooks"
        self.notebooks.mkdir(parents=True)
        for name in NOTEBOOKS:
            shutil.copy(ROOT / "notebooks" / name, self.notebooks / name)
        self.out = base / "out"
        for kind in ("data", "tables"):
            if start_from is not None and (start_from / kind).is_dir():
                # the session's notebooks ran before: their simulated rigs, ground truth
                # and networks (notebook 05 loads them; without them it makes its own)
                shutil.copytree(start_from / kind, self.out / kind)
        self.log = base / "jupyterlab.log"
        self.port = _free_port()
        env = {**os.environ, **_jupyter_folders(base / "jupyter")}
        env.update(HALLNB_INTERACTIVE="1", HALLNB_OUT=str(self.out))
        env.pop("PAPERMILL_EXECUTION", None)
        env.pop("PYTEST_XDIST_WORKER", None)  # as from a terminal
        env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(ROOT), env.get("PYTHONPATH")]))
        cmd = [sys.executable, "-m", "hallnb", "lab", "--no-browser", f"--port={self.port}"]
        cmd.append(f"--notebook-dir={self.notebooks}")
        self._log = self.log.open("w")
        self.proc = subprocess.Popen(
            cmd,
            stdout=subprocess.PIPE,
            stderr=self._log,
            text=True,
            env=env,
            cwd=base,
            start_new_session=True,  # its own process group: stop() reaches JupyterLab too
        )
        lines: queue.Queue[str] = queue.Queue()
        self._reader = threading.Thread(target=self._read, args=(lines,), daemon=True)
        self._reader.start()
        self.url = self._url(lines)
        self.base = self.url.split("/lab?")[0]
        self.token = self.url.split("token=")[1]

    def _read(self, lines: queue.Queue) -> None:
        for line in self.proc.stdout:
            lines.put(line)
        lines.put("")

    def _url(self, lines: queue.Queue) -> str:
        deadline = time.monotonic() + 150
        while time.monotonic() < deadline:
            try:
                line = lines.get(timeout=1)
            except queue.Empty:
                continue
            if line.startswith("URL: "):
                return line.split("URL: ", 1)[1].strip()
            if line == "":
                break
        self.stop()
        raise AssertionError(f"hallnb lab printed no URL; its log: {self.log}")

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)  # hallnb lab stops JupyterLab and kernels
            try:
                self.proc.wait(timeout=60)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        with contextlib.suppress(ProcessLookupError):
            os.killpg(self.proc.pid, signal.SIGKILL)  # whatever it left of JupyterLab
        self._reader.join(timeout=10)
        if not self._reader.is_alive():  # closing a pipe another thread reads would block
            self.proc.stdout.close()
        self._log.close()


@pytest.fixture(scope="module")
def lab(tmp_path_factory, notebook_out):
    _require_browser()
    server = Lab(tmp_path_factory.mktemp("lab"), start_from=notebook_out)
    try:
        yield server
    finally:
        server.stop()
    # the server is gone: nothing answers on its port any more
    with socket.socket() as s:
        assert s.connect_ex(("127.0.0.1", server.port)) != 0, f"port {server.port} still open"


@pytest.fixture(scope="module")
def browser(lab):
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    opts = webdriver.ChromeOptions()
    opts.binary_location = CHROMIUM
    for arg in (
        "--headless=new",
        "--no-sandbox",
        "--disable-gpu",
        "--disable-dev-shm-usage",
        "--window-size=1400,1000",
        "--no-first-run",
        "--disable-background-networking",
        "--disable-component-update",
        "--disable-sync",
        "--disable-extensions",
        "--disable-default-apps",
        "--host-resolver-rules=MAP * ~NOTFOUND, EXCLUDE 127.0.0.1",
        "--proxy-server=direct://",
        "--proxy-bypass-list=*",
    ):
        opts.add_argument(arg)
    driver = webdriver.Chrome(service=Service(CHROMEDRIVER), options=opts)
    try:
        yield driver
    finally:
        driver.quit()


NOTEBOOK_STATE = """
const app = window.jupyterapp;
const panel = app && app.shell.currentWidget;
if (!panel || !panel.content || !panel.sessionContext) return null;
if (!panel.context || panel.context.path !== arguments[0]) return null;
const kernel = panel.sessionContext.session && panel.sessionContext.session.kernel;
const cells = panel.content.widgets.filter(c => c.model.type === 'code');
const errors = [];
for (const c of cells) {
  for (let i = 0; i < c.model.outputs.length; i++) {
    const o = c.model.outputs.get(i).toJSON();
    if (o.output_type === 'error') errors.push(o.ename + ': ' + o.evalue);
  }
}
return {
  kernel: kernel ? kernel.status : null,
  ready: panel.sessionContext.isReady,
  counts: cells.map(c => c.model.executionCount),
  errors: errors,
};
"""


def _wait(what: str, fn, timeout: float, shots: list[Path], poll: float = 0.5):
    deadline = time.monotonic() + timeout
    while True:
        value = fn()
        if value:
            return value
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout:.0f} s waiting for {what}; {shots}")
        time.sleep(poll)


def _run_all(driver, lab: Lab, name: str, shots: list[Path]) -> None:
    """Open a notebook, wait for its kernel, run all cells, wait until all ran."""
    # a workspace of its own: JupyterLab restores no other notebook beside it
    workspace = name.split("_")[0]
    driver.get(f"{lab.base}/lab/workspaces/nb{workspace}/tree/{name}?reset&token={lab.token}")

    def state():
        return driver.execute_script(NOTEBOOK_STATE, name)

    _wait(
        f"{name}: the kernel",
        lambda: (s := state()) and s["ready"] and s["kernel"] == "idle",
        120,
        shots,
    )
    driver.execute_script("window.jupyterapp.commands.execute('notebook:run-all-cells')")

    def finished():
        s = state()
        if s and s["errors"]:
            shot = lab.notebooks.parent / f"{name}-error.png"
            driver.save_screenshot(str(shot))
            raise AssertionError(f"{name}: a cell failed: {s['errors']}; {shot}, {lab.log}")
        return s and s["kernel"] == "idle" and all(c is not None for c in s["counts"])

    _wait(f"{name}: all cells to run (server log {lab.log})", finished, RUN_TIMEOUT_S, shots)


def _figure(driver, shots: list[Path]):
    """The explorer's ipympl canvas (the one widget figure of the notebook)."""
    from selenium.webdriver.common.by import By

    def canvas():
        found = driver.find_elements(
            By.CSS_SELECTOR, ".widget-interact .jupyter-matplotlib-canvas-div"
        )
        return found[0] if found else None

    el = _wait("the interactive figure (an ipympl canvas under the sliders)", canvas, 60, shots)
    driver.execute_script("arguments[0].scrollIntoView({block: 'center'});", el)
    return el


def _settled_png(el, path: Path, shots: list[Path], timeout: float = 30) -> bytes:
    """A screenshot of ``el`` once two in a row are the same (the canvas has drawn)."""
    last = [el.screenshot_as_png]

    def same():
        time.sleep(0.3)
        png = el.screenshot_as_png
        ok = png == last[0]
        last[0] = png
        return ok

    _wait(f"the figure to settle ({path.name})", same, timeout, shots, poll=0)
    path.write_bytes(last[0])
    shots.append(path)
    return last[0]


def _slider(driver, label: str):
    from selenium.webdriver.common.by import By

    for s in driver.find_elements(By.CSS_SELECTOR, ".widget-interact .widget-slider"):
        if s.find_element(By.CSS_SELECTOR, ".widget-label").text.strip() == label:
            return s
    raise AssertionError(f"no slider {label!r} in the explorer")


def _number(readout: str) -> float:
    return float(readout.replace("\u2212", "-"))  # the readout's minus sign


def _move_and_compare(
    driver, lab: Lab, tmp_path: Path, name: str, label: str, presses: int, key: str
):
    from selenium.webdriver.common.by import By
    from selenium.webdriver.common.keys import Keys

    shots: list[Path] = []
    _run_all(driver, lab, name, shots)
    el = _figure(driver, shots)
    stem = name.split("_")[0]
    before = _settled_png(el, tmp_path / f"{stem}_before.png", shots)
    slider = _slider(driver, label)
    readout = slider.find_element(By.CSS_SELECTOR, ".widget-readout")
    value = readout.text
    handle = slider.find_element(By.CSS_SELECTOR, ".noUi-handle")
    handle.click()
    # one step first: how long the canvas takes to show it (a live figure answers at once)
    t0 = time.monotonic()
    handle.send_keys(getattr(Keys, key))
    _wait(f"{label} to move", lambda: readout.text != value, 10, shots, poll=0.05)
    try:
        _wait(f"the figure to change after moving {label}",
              lambda: el.screenshot_as_png != before, 30, shots, poll=0)  # fmt: skip
    except AssertionError as exc:
        stuck = tmp_path / f"{stem}_after.png"
        stuck.write_bytes(el.screenshot_as_png)
        driver.save_screenshot(str(tmp_path / f"{stem}_page.png"))
        raise AssertionError(f"{exc}, {stuck}, {tmp_path / f'{stem}_page.png'}") from None
    response_s = time.monotonic() - t0
    for _ in range(presses - 1):
        handle.send_keys(getattr(Keys, key))
    after = _settled_png(el, tmp_path / f"{stem}_after.png", shots)
    assert after != before, f"{name}: the figure did not change when {label} moved: {shots}"
    assert readout.text != value, f"{name}: {label} did not move ({value}): {shots}"
    got = {
        "from": _number(value),
        "to": _number(readout.text),
        "response_s": response_s,
        "shots": list(map(str, shots)),
    }
    (tmp_path / "slider.json").write_text(json.dumps(got, indent=1))
    return got


def test_notebook_01_torsion_slider_bends_the_rod(lab, browser, tmp_path):
    got = _move_and_compare(browser, lab, tmp_path, NOTEBOOKS[0], "k1", 40, "ARROW_LEFT")
    assert got["from"] == 15.0 and got["to"] == -25.0, got  # one step: 1 rad/m


def test_notebook_05_scrub_slider_moves_through_the_take(lab, browser, tmp_path):
    got = _move_and_compare(browser, lab, tmp_path, NOTEBOOKS[1], "frame", 40, "ARROW_RIGHT")
    assert got["to"] == got["from"] + 40, got


LIVE_SAMPLE_S = 8.0  # how long notebook 07's live rod is watched


def _live_stamps(driver, el) -> dict:
    return driver.execute_script(
        "const d = arguments[0].dataset; return {drawn: +(d.framesDrawn || 0), "
        "seq: +(d.seq || -1), t_board: +(d.tBoard || 0), delay_ms: +(d.delayMs || NaN), "
        "fps: +(d.fps || 0), now: Date.now()};",
        el,
    )


def test_notebook_07_rod_moves_live_without_a_key_press(lab, browser, tmp_path):
    """Notebook 07 on hallsim://: the rod's picture changes over time by itself; the frames
    drawn per second and the delay behind the port are printed and written to live.json."""
    import statistics

    from selenium.webdriver.common.by import By

    shots: list[Path] = []
    name = NOTEBOOKS[2]
    _run_all(browser, lab, name, shots)

    def rod():
        found = browser.find_elements(By.CSS_SELECTOR, ".hallnb-rodview")
        return found[0] if found and found[0].get_attribute("data-frames-drawn") else None

    el = _wait("the live rod (a .hallnb-rodview with a drawn frame)", rod, 60, shots)
    browser.execute_script("arguments[0].scrollIntoView({block: 'center'});", el)
    canvas = el.find_element(By.CSS_SELECTOR, "canvas")
    first = canvas.screenshot_as_png
    (tmp_path / "07_first.png").write_bytes(first)
    start = _live_stamps(browser, el)
    samples = []
    t_end = time.monotonic() + LIVE_SAMPLE_S
    while time.monotonic() < t_end:
        time.sleep(0.25)
        samples.append(_live_stamps(browser, el))
    last = samples[-1]
    after = canvas.screenshot_as_png
    (tmp_path / "07_last.png").write_bytes(after)
    seconds = (last["now"] - start["now"]) / 1e3
    delays = [s["delay_ms"] for s in samples if s["delay_ms"] == s["delay_ms"]]
    got = {
        "frames_drawn_per_s": (last["drawn"] - start["drawn"]) / seconds,
        "delay_ms_median": statistics.median(delays),
        "delay_ms_max": max(delays),
        "board_seconds_shown": last["t_board"] - start["t_board"],
        "watched_s": seconds,
        "seq": [start["seq"], last["seq"]],
        "shots": [str(tmp_path / "07_first.png"), str(tmp_path / "07_last.png")],
    }
    (tmp_path / "live.json").write_text(json.dumps(got, indent=1))
    print(
        f"\nnotebook 07 live rod in Chromium: {got['frames_drawn_per_s']:.1f} frames drawn/s, "
        f"the picture {got['delay_ms_median']:.0f} ms (median; max {got['delay_ms_max']:.0f}) "
        f"behind the port; {tmp_path / 'live.json'}"
    )
    assert after != first, f"the live rod did not change: {got}"
    assert last["seq"] > start["seq"] and last["drawn"] > start["drawn"], got
    assert got["board_seconds_shown"] > 0.5 * LIVE_SAMPLE_S, got  # it keeps up with the board
