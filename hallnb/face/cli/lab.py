"""hallnb lab: JupyterLab on the checkout's notebooks, with this Python as the kernel.

    hallnb lab                             # opens the browser
    hallnb lab --port 8890 --no-browser    # prints the URL to open

Starts ``python -m jupyterlab`` on ``notebooks/`` of the checkout that holds the package
(an editable install, ``pip install -e .``), on 127.0.0.1 only, waits until the server
answers and prints its URL with the access token. The notebooks' kernel ``python3`` is
this interpreter (``sys.executable -m ipykernel_launcher``), whatever other ``python3``
kernels the machine has, and ``import hallnb`` finds this checkout. Ctrl-C, SIGTERM and
SIGHUP (a closed terminal) stop the server and its kernels.

The token reaches JupyterLab through its environment (``JUPYTER_TOKEN``, which
jupyter_server's IdentityProvider reads), never its command line: any local user can
read a process's command line (``ps``, ``/proc/PID/cmdline``), only its owner its
environment.
"""

from __future__ import annotations

import argparse
import json
import os
import secrets
import signal
import subprocess
import sys
import tempfile
import time
import urllib.error
import urllib.request
from pathlib import Path

import hallnb
from hallnb.errors import HallnbError, InputError

#: Seconds to wait for JupyterLab to answer on its port.
START_TIMEOUT_S = 120.0


def checkout_notebooks(package_dir: str | Path | None = None) -> Path:
    """The ``notebooks/`` folder beside the package, in the checkout it was installed from.

    Raises :class:`~hallnb.errors.InputError` when there is none (a wheel install carries
    the package only).
    """
    if package_dir is None:
        package_dir = Path(hallnb.__file__).resolve().parent
    root = Path(package_dir).resolve().parent
    notebooks = root / "notebooks"
    if not notebooks.is_dir():
        raise InputError(
            f"no notebooks/ folder in {root}: expected the package in a checkout of the "
            "repository (installed with `pip install -e .`, the notebooks are not part of "
            "a wheel), or pass --notebook-dir"
        )
    return notebooks


def write_kernel_spec(folder: str | Path, python: str | None = None) -> Path:
    """Write the kernel spec ``python3`` that runs ``python`` (default: this one).

    ``folder`` is a Jupyter data folder (put it first on ``JUPYTER_PATH``); returns the
    spec's ``kernel.json``.
    """
    spec = Path(folder) / "kernels" / "python3"
    spec.mkdir(parents=True, exist_ok=True)
    kernel = {
        "argv": [python or sys.executable, "-m", "ipykernel_launcher", "-f", "{connection_file}"],
        "display_name": "Python 3 (hallnb)",
        "language": "python",
        "metadata": {"debugger": True},
    }
    path = spec / "kernel.json"
    path.write_text(json.dumps(kernel, indent=1) + "\n")
    return path


def lab_command(notebook_dir: str | Path, port: int, browser: bool) -> list[str]:
    """The command line of the JupyterLab server: localhost only, no port retries (the
    printed URL is the server's); as root (a container) it allows root. The token is not
    on it: :func:`run` passes it in ``JUPYTER_TOKEN``."""
    cmd = [
        sys.executable,
        "-m",
        "jupyterlab",
        f"--ServerApp.root_dir={Path(notebook_dir).resolve()}",
        "--ServerApp.ip=127.0.0.1",
        f"--ServerApp.port={port}",
        "--ServerApp.port_retries=0",
    ]
    if not browser:
        cmd.append("--no-browser")
    if hasattr(os, "geteuid") and os.geteuid() == 0:
        cmd.append("--ServerApp.allow_root=True")  # containers; localhost and a token only
    return cmd


def wait_for_server(
    url: str, token: str, proc: subprocess.Popen | None = None, timeout: float = START_TIMEOUT_S
) -> dict:
    """Poll ``url/api/status`` with the token until the server answers; its JSON.

    Raises :class:`~hallnb.errors.HallnbError` when ``proc`` exits first or after
    ``timeout`` seconds.
    """
    deadline = time.monotonic() + timeout
    request = urllib.request.Request(
        f"{url}/api/status", headers={"Authorization": f"token {token}"}
    )
    while True:
        if proc is not None and proc.poll() is not None:
            raise HallnbError(
                f"JupyterLab exited with status {proc.returncode} before it answered at "
                f"{url}; its log above says why (a port in use, say)"
            )
        try:
            with urllib.request.urlopen(request, timeout=5) as reply:
                return json.loads(reply.read())
        except (urllib.error.URLError, ConnectionError, TimeoutError):
            pass
        if time.monotonic() > deadline:
            raise HallnbError(f"JupyterLab did not answer at {url} within {timeout:.0f} s")
        time.sleep(0.25)


def _port(text: str) -> int:
    try:
        port = int(text)
    except ValueError:
        port = -1
    if not 1 <= port <= 65535:
        raise argparse.ArgumentTypeError(f"expected a port number 1-65535, got {text!r}")
    return port


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "lab",
        help="open the notebooks in JupyterLab (sliders included)",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument(
        "--port", type=_port, default=8888, help="localhost port of the server (default 8888)"
    )
    p.add_argument(
        "--no-browser",
        action="store_true",
        help="do not open a browser; open the printed URL yourself",
    )
    p.add_argument(
        "--notebook-dir",
        type=Path,
        default=None,
        metavar="DIR",
        help="the folder to open (default: notebooks/ of the checkout)",
    )
    p.set_defaults(func=run)


def _stop(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        proc.terminate()  # JupyterLab shuts its kernels down on SIGTERM
        try:
            proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


#: The signals that stop the server: Ctrl-C, ``kill``, and a closed terminal (SIGHUP).
STOP_SIGNALS = tuple(
    getattr(signal, name) for name in ("SIGINT", "SIGTERM", "SIGHUP") if hasattr(signal, name)
)


def _interrupt(signum: int, frame: object) -> None:
    raise KeyboardInterrupt(signal.Signals(signum).name)


def _prepended(path: str, search_path: str) -> str:
    """``search_path`` (``os.pathsep``-separated) with ``path`` first, once."""
    return os.pathsep.join(dict.fromkeys([path, *filter(None, search_path.split(os.pathsep))]))


def run(args: argparse.Namespace) -> int:
    """Start JupyterLab, print its URL when it answers, stop it on Ctrl-C, SIGTERM or
    SIGHUP."""
    if args.notebook_dir is None:
        notebooks = checkout_notebooks()
    else:
        notebooks = Path(args.notebook_dir)
        if not notebooks.is_dir():
            raise InputError(f"--notebook-dir {notebooks}: expected a folder, found none there")
    checkout = Path(hallnb.__file__).resolve().parents[1]
    token = secrets.token_hex(24)
    with tempfile.TemporaryDirectory(prefix="hallnb-lab-") as data:
        write_kernel_spec(data)
        env = dict(os.environ)
        env["JUPYTER_PATH"] = _prepended(data, env.get("JUPYTER_PATH", ""))
        if (checkout / "notebooks").is_dir():  # a checkout, not site-packages
            env["PYTHONPATH"] = _prepended(str(checkout), env.get("PYTHONPATH", ""))
        # Ctrl-C, SIGTERM and SIGHUP stop the server and its kernels; SIGINT explicitly,
        # since a shell that starts a command in the background leaves SIGINT ignored, and
        # Python then never turns it into KeyboardInterrupt; SIGHUP (the terminal closed)
        # would otherwise end this process alone and leave JupyterLab listening
        previous = {sig: signal.signal(sig, _interrupt) for sig in STOP_SIGNALS}
        proc = subprocess.Popen(
            lab_command(notebooks, args.port, browser=not args.no_browser),
            # the token in the environment, which jupyter_server's IdentityProvider reads
            # (before JUPYTER_TOKEN_FILE): only its owner may read a process's environment,
            # anyone its command line
            env={**env, "JUPYTER_TOKEN": token},
        )
        try:
            base = f"http://127.0.0.1:{args.port}"
            wait_for_server(base, token, proc)
            print(f"JupyterLab on {notebooks.resolve()}", flush=True)
            print(f"URL: {base}/lab?token={token}", flush=True)
            print("Ctrl-C stops the server and its kernels.", flush=True)
            try:
                status = proc.wait()
            except KeyboardInterrupt as exc:
                _stop(proc)
                why = f" ({exc})" if str(exc) and str(exc) != "SIGINT" else ""
                print(f"hallnb lab: stopped{why}", file=sys.stderr)
                return 0
            return 0 if status == 0 else 1
        finally:
            _stop(proc)
            for sig, handler in previous.items():
                signal.signal(sig, handler)
