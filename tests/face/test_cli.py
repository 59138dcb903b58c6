"""The console script answers --help and --version."""

from __future__ import annotations

import contextlib
import os
import subprocess
import sys

import pytest

from hallnb import __version__
from hallnb.face.cli import main


def test_version_and_help(capsys):
    try:
        main(["--version"])
    except SystemExit as exc:
        assert exc.code == 0
    assert __version__ in capsys.readouterr().out
    assert main([]) == 0
    assert "usage: hallnb" in capsys.readouterr().out


@pytest.mark.slow
def test_module_entry_point():
    out = subprocess.run([sys.executable, "-m", "hallnb", "--help"], capture_output=True, text=True)
    assert out.returncode == 0 and "hallnb" in out.stdout


def test_every_option_of_every_command_says_what_it_does():
    import argparse

    from hallnb.face.cli import build_parser

    parser = build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    missing = [
        f"hallnb {name} {'/'.join(action.option_strings) or action.dest}"
        for name, p in sub.choices.items()
        for action in p._actions
        if not isinstance(action, argparse._HelpAction)
        and (action.help is None or not action.help.strip())
    ]
    assert not missing, f"options without help text: {missing}"


# ------------------------------------------------------------------------------ hallnb lab


def _lab_env(tmp_path):
    """Temporary Jupyter and IPython folders: nothing of the user's is read or written."""
    import os

    env = dict(os.environ, JUPYTER_PLATFORM_DIRS="1")
    for var in ("JUPYTER_CONFIG_DIR", "JUPYTER_DATA_DIR", "JUPYTER_RUNTIME_DIR", "IPYTHONDIR"):
        (tmp_path / var).mkdir()
        env[var] = str(tmp_path / var)
    return env


def _free_port():
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _get(url, token=None):
    import json
    import urllib.error
    import urllib.request

    headers = {"Authorization": f"token {token}"} if token else {}
    try:
        with urllib.request.urlopen(urllib.request.Request(url, headers=headers), timeout=10) as r:
            return r.status, json.loads(r.read())
    except urllib.error.HTTPError as exc:
        return exc.code, None


@pytest.mark.slow
def test_lab_serves_the_checkout_notebooks_with_this_python(tmp_path):
    import queue
    import signal
    import socket
    import threading
    from pathlib import Path
    from urllib.parse import parse_qs, urlparse

    port = _free_port()
    log = (tmp_path / "lab.log").open("w")
    proc = subprocess.Popen(
        [sys.executable, "-m", "hallnb", "lab", "--no-browser", "--port", str(port)],
        stdout=subprocess.PIPE,
        stderr=log,
        text=True,
        env=_lab_env(tmp_path),
        start_new_session=True,  # its own process group: the cleanup reaches JupyterLab too
    )
    lines = queue.Queue()
    reader = threading.Thread(target=lambda: [lines.put(ln) for ln in proc.stdout], daemon=True)
    reader.start()
    try:
        url = None
        while url is None:
            line = lines.get(timeout=120)
            if line.startswith("URL: "):
                url = line.split(" ", 1)[1].strip()
        parts = urlparse(url)
        assert (parts.hostname, parts.port, parts.path) == ("127.0.0.1", port, "/lab"), url
        token = parse_qs(parts.query)["token"][0]
        base = f"http://127.0.0.1:{port}"
        status, body = _get(f"{base}/api/status", token)
        assert status == 200 and "started" in body, (status, body)
        assert _get(f"{base}/api/status")[0] == 403  # the token is needed
        _, contents = _get(f"{base}/api/contents", token)
        names = {c["name"] for c in contents["content"]}
        checkout = Path(__file__).resolve().parents[2]
        assert names >= {p.name for p in (checkout / "notebooks").glob("*.ipynb")}, names
        _, specs = _get(f"{base}/api/kernelspecs", token)
        assert specs["kernelspecs"]["python3"]["spec"]["argv"][:3] == [
            sys.executable,
            "-m",
            "ipykernel_launcher",
        ]
    finally:
        proc.send_signal(signal.SIGINT)
        try:
            code = proc.wait(timeout=60)
        finally:
            if proc.poll() is None:
                proc.kill()
            with contextlib.suppress(ProcessLookupError):
                os.killpg(proc.pid, signal.SIGKILL)  # whatever it left of JupyterLab
            reader.join(timeout=10)
            if not reader.is_alive():  # closing a pipe another thread reads would block
                proc.stdout.close()
            log.close()
    assert code == 0, (tmp_path / "lab.log").read_text()[-2000:]
    with socket.socket() as s:
        assert s.connect_ex(("127.0.0.1", port)) != 0, "the server still answers"


@pytest.mark.slow
def test_lab_names_a_port_in_use(tmp_path):
    import socket

    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        out = subprocess.run(
            [sys.executable, "-m", "hallnb", "lab", "--no-browser", "--port", str(port)],
            capture_output=True,
            text=True,
            env=_lab_env(tmp_path),
            timeout=180,
        )
    assert out.returncode == 1, out.stderr[-2000:]
    want = f"hallnb lab: error: JupyterLab exited with status 1 before it answered at {port}"
    assert want.replace(f"at {port}", f"at http://127.0.0.1:{port}") in out.stderr, out.stderr


def test_lab_needs_a_checkout_and_a_port_number(tmp_path, capsys):
    import pytest

    from hallnb.errors import InputError
    from hallnb.face.cli.lab import checkout_notebooks

    (tmp_path / "site-packages" / "hallnb").mkdir(parents=True)
    with pytest.raises(InputError, match=r"no notebooks/ folder in .*site-packages: expected"):
        checkout_notebooks(tmp_path / "site-packages" / "hallnb")
    assert main(["lab", "--no-browser", "--notebook-dir", str(tmp_path / "nope")]) == 1
    err = capsys.readouterr().err
    assert f"--notebook-dir {tmp_path / 'nope'}: expected a folder" in err
    with pytest.raises(SystemExit) as exc:
        main(["lab", "--port", "0"])
    assert exc.value.code == 2
    assert "expected a port number 1-65535, got '0'" in capsys.readouterr().err


def _children(pid: int) -> list[int]:
    """The processes whose parent is ``pid`` (Linux /proc)."""
    from pathlib import Path

    out = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == pid:
            out.append(int(stat.parent.name))
    return out


def _alive(pid: int) -> bool:
    from pathlib import Path

    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


@pytest.mark.slow
def test_lab_keeps_its_token_off_the_command_line_and_stops_on_sighup(tmp_path):
    import json
    import queue
    import signal
    import socket
    import threading
    import time
    import urllib.request
    from pathlib import Path
    from urllib.parse import parse_qs, urlparse

    import pytest

    if not Path("/proc/self/cmdline").exists():
        pytest.skip("needs Linux /proc")
    port = _free_port()
    log = (tmp_path / "lab.log").open("w")
    proc = subprocess.Popen(
        [sys.executable, "-m", "hallnb", "lab", "--no-browser", "--port", str(port)],
        stdout=subprocess.PIPE,
        stderr=log,
        text=True,
        env=_lab_env(tmp_path),
        start_new_session=True,
    )
    lines = queue.Queue()
    reader = threading.Thread(target=lambda: [lines.put(ln) for ln in proc.stdout], daemon=True)
    reader.start()
    try:
        url = None
        while url is None:
            line = lines.get(timeout=180)
            if line.startswith("URL: "):
                url = line.split(" ", 1)[1].strip()
        token = parse_qs(urlparse(url).query)["token"][0]
        (server,) = _children(proc.pid)
        for pid in (proc.pid, server):  # what `ps` shows any user
            cmdline = Path(f"/proc/{pid}/cmdline").read_bytes().decode()
            assert token not in cmdline, cmdline
        base = f"http://127.0.0.1:{port}"
        assert _get(f"{base}/api/status", token)[0] == 200
        request = urllib.request.Request(
            f"{base}/api/kernels",
            data=json.dumps({"name": "python3"}).encode(),
            headers={"Authorization": f"token {token}", "Content-Type": "application/json"},
            method="POST",
        )
        with urllib.request.urlopen(request, timeout=60) as r:
            assert r.status == 201
        kernels = [c for c in _children(server) if _alive(c)]
        assert kernels, "no kernel process started"
        proc.send_signal(signal.SIGHUP)  # the terminal closed
        code = proc.wait(timeout=90)
        # before the cleanup below kills whatever is left of the process group
        deadline = time.monotonic() + 15
        while time.monotonic() < deadline and (_alive(server) or any(_alive(k) for k in kernels)):
            time.sleep(0.2)
        left = [pid for pid in (server, *kernels) if _alive(pid)]
    finally:
        if proc.poll() is None:
            proc.kill()
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGKILL)
        reader.join(timeout=10)
        if not reader.is_alive():
            proc.stdout.close()
        log.close()
    assert code == 0, (tmp_path / "lab.log").read_text()[-2000:]
    assert "hallnb lab: stopped (SIGHUP)" in (tmp_path / "lab.log").read_text()
    assert not left, f"JupyterLab ({server}) or its kernels ({kernels}) still run: {left}"
    with socket.socket() as s:
        assert s.connect_ex(("127.0.0.1", port)) != 0, "the server still answers"
