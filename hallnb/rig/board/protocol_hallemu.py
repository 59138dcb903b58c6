"""``hallemu://`` - the emulated board behind a pyserial URL.

After :func:`hallnb.rig.board.register_url_handlers`, ``serial.serial_for_url(
"hallemu://?elf=firmware/build/hallnb_fw.elf&fields=take_fields.txt&speed=1")`` opens a port
whose other end is the real firmware running on simavr's ATmega328P with register-level
MLX90393 models on its I2C bus (``firmware/emulator/hallemu``, built by ``make -C firmware
all emulator``): the fields of the file go through the emulated sensors, the firmware reads
them over I2C and prints its lines, and the port delivers the UART's bytes. Like an
Arduino, the board resets (the emulator restarts) when the port opens and whenever DTR is
asserted again.

URL options
-----------
elf (``firmware/build/hallnb_fw.elf``), emulator (``firmware/build/hallemu``), fields (a
file of true fields, see firmware/README.md; none: zero field), sensors (``0x0C,0x0D,0x0E``),
seconds (emulated seconds, then the port reports the board gone; none: forever), speed
(1.0 = real time; 0 = as fast as it runs), faults (``0x0D:nack:500:3,0x0E:error:200``, each
``ADDR:nack|dead|error:FROM_MS[:N]``), log (a file for the model's log), overhead_us (0).
Relative paths are taken from the repository root where they exist there, else from the
working directory.
"""

from __future__ import annotations

import os
import select
import subprocess
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import IO

import numpy as np
from serial.serialutil import PortNotOpenError, SerialException

import hallnb
from hallnb.errors import InputError
from hallnb.rig.board._boardport import BoardPort, url_options

ROOT = Path(hallnb.__file__).resolve().parents[1]
#: The sketch and the emulator as ``make -C firmware all emulator`` builds them.
DEFAULT_ELF = ROOT / "firmware" / "build" / "hallnb_fw.elf"
DEFAULT_EMULATOR = ROOT / "firmware" / "build" / "hallemu"

#: CPU clock of the emulated ATmega328P (the log's times are in its cycles).
F_CPU = 16_000_000


def _path(value: str) -> Path:
    p = Path(value)
    if not p.is_absolute() and (ROOT / p).exists() and not p.exists():
        return ROOT / p
    return p


def parse_url(url: str) -> dict:
    """Options of a ``hallemu://`` URL as a dict (with defaults); raises
    :class:`serial.SerialException` naming a bad option."""
    defaults = {
        "elf": DEFAULT_ELF,
        "emulator": DEFAULT_EMULATOR,
        "fields": None,
        "sensors": "0x0C,0x0D,0x0E",
        "seconds": None,
        "speed": 1.0,
        "faults": "",
        "log": None,
        "overhead_us": 0.0,
    }
    convert = {
        **dict.fromkeys(("seconds", "speed", "overhead_us"), float),
        **dict.fromkeys(("elf", "emulator", "fields"), _path),
        "log": Path,
    }
    opts = url_options(url, "hallemu", defaults, convert)
    for key in ("speed", "seconds", "overhead_us"):
        if opts[key] is not None and opts[key] < 0:
            raise SerialException(f"hallemu URL {url!r}: {key} must be >= 0, got {opts[key]}")
    for key in ("elf", "emulator", "fields"):
        if opts[key] is not None and not Path(opts[key]).is_file():
            raise SerialException(
                f"hallemu URL {url!r}: {key} {opts[key]} not found (expected a file; build "
                "the firmware and the emulator with `make -C firmware all emulator`)"
            )
    return opts


def emulator_command(opts: dict) -> list[str]:
    """The ``hallemu`` command line for the options of :func:`parse_url`."""
    cmd = [str(opts["emulator"]), "--sensors", opts["sensors"], "--speed", f"{opts['speed']:g}"]
    if opts["fields"] is not None:
        cmd += ["--fields", str(opts["fields"])]
    if opts["seconds"] is not None:
        cmd += ["--seconds", f"{opts['seconds']:g}"]
    if opts["log"] is not None:
        cmd += ["--log", str(opts["log"])]
    if opts["overhead_us"]:
        cmd += ["--overhead-us", f"{opts['overhead_us']:g}"]
    for spec in filter(None, opts["faults"].split(",")):
        cmd += ["--fault", spec]
    return [*cmd, str(opts["elf"])]


def write_fields(path: str | Path, t_s: np.ndarray, fields: np.ndarray, units: str = "tesla"):
    """Write a field file for the emulated board.

    Parameters
    ----------
    path : str or Path
        The file (text: a ``# units=`` line, then one row per time: ``t_s`` and x, y, z per
        sensor).
    t_s : (T,) float
        Emulated time in seconds since reset, increasing; each row holds until the next.
    fields : (T, N, 3) float
        The field per sensor in its own frame: tesla, or counts after the RES offset.
    units : {"tesla", "counts"}

    Returns
    -------
    Path
    """
    t_s = np.asarray(t_s, dtype=float)
    fields = np.asarray(fields, dtype=float)
    if units not in ("tesla", "counts"):
        raise InputError(f"field file units: expected 'tesla' or 'counts', got {units!r}")
    if fields.ndim != 3 or fields.shape[2] != 3 or fields.shape[0] != t_s.shape[0]:
        raise InputError(
            f"field file: expected fields of shape (T, N, 3) with T = {t_s.shape[0]}, "
            f"got {fields.shape}"
        )
    if t_s.ndim != 1 or np.any(np.diff(t_s) < 0):
        raise InputError("field file: expected increasing times t_s of shape (T,)")
    rows = np.column_stack([t_s, fields.reshape(len(t_s), -1)])
    path = Path(path)
    with path.open("w") as f:
        f.write(f"# units={units} sensors={fields.shape[1]}\n")
        np.savetxt(f, rows, fmt="%.9g")
    return path


def simulated_fields(
    seconds: float,
    segments: int = 3,
    seed: int = 0,
    device_seed: int = 0,
    program: str = "train",
    start_s: float = 0.0,
) -> tuple[np.ndarray, np.ndarray]:
    """The simulator's true fields (magnet and Earth, noise free) of a take.

    Returns ``t_s (T,)`` (the simulator's sampling instants, laid on the emulated board's
    clock from ``start_s``) and ``B (T, segments, 3)`` in tesla, for :func:`write_fields`.
    """
    from hallnb.rig.sim import make_device, parse_faults
    from hallnb.rig.sim.kinematics import make_grid
    from hallnb.rig.sim.programs import make_motion
    from hallnb.rig.sim.serialstream import sensor_chunk
    from hallnb.rig.sim.take import board_clock

    device = make_device(segments, device_seed)
    motion = make_motion(program, device.n_segments, None, np.random.default_rng([seed, 1]))
    grid = make_grid(device)
    clock = board_clock(device, seed)
    n = int(np.ceil(seconds * clock.rate_hz))
    chunks: list[np.ndarray] = []
    k = 0
    while sum(len(c) for c in chunks) < n:
        c = sensor_chunk(device, motion, grid, clock, seed, parse_faults("none"), k)
        chunks.append(c.B_true)
        k += 1
    B = np.concatenate(chunks)[:n]
    return start_s + np.arange(n) / clock.rate_hz, B


@dataclass(frozen=True)
class EmulatorLog:
    """The emulated board's log (``hallemu --log``), as arrays; times in seconds.

    Attributes
    ----------
    sm : dict
        Per address: ``(K,)`` times of the accepted SM commands.
    rm_t, rm_status, rm_counts, rm_sm_t : dict
        Per address: RM times ``(R,)``, status bytes ``(R,)``, counts ``(R, 3)`` after the
        RES offset (0 where refused) and the time of the SM each one read.
    nack : dict
        Per address: times of the NACKed addresses.
    violations : list of (float, int, str)
        Time, address, text.
    lines : (L, 2) float
        Time the last byte of each UART line was written, and its length.
    end : dict
        The ``end`` line: ``violations``, ``state``, ``wall_s`` (floats) and per address a
        dict of ``sm``, ``rm``, ``nack``, ``error``, ``i2c_bytes`` (ints).
    """

    sm: dict
    rm_t: dict
    rm_status: dict
    rm_counts: dict
    rm_sm_t: dict
    nack: dict
    violations: list
    lines: np.ndarray
    end: dict


def read_log(path: str | Path) -> EmulatorLog:
    """Read a ``hallemu --log`` file (format in firmware/README.md)."""
    path = Path(path)
    sm: dict = {}
    rm: dict = {}
    nack: dict = {}
    viol: list = []
    lines: list = []
    end: dict = {}
    for no, text in enumerate(path.read_text().splitlines(), 1):
        f = text.split()
        if not f or f[0].startswith("#"):
            continue
        try:
            t = int(f[1]) / F_CPU
            if f[0] == "sm":
                sm.setdefault(int(f[2], 16), []).append(t)
            elif f[0] == "rm":
                rm.setdefault(int(f[2], 16), []).append(
                    (t, int(f[3], 16), int(f[4]), int(f[5]), int(f[6]), int(f[7]) / F_CPU)
                )
            elif f[0] == "nack":
                nack.setdefault(int(f[2], 16), []).append(t)
            elif f[0] == "violation":
                viol.append((t, int(f[2], 16), " ".join(f[3:])))
            elif f[0] == "line":
                lines.append((t, int(f[2])))
            elif f[0] == "end":
                for item in f[2:]:
                    head, sep, rest = item.partition(":")
                    if sep:  # ADDR:sm=..,rm=..,nack=..,error=..,i2c_bytes=..
                        pairs = (kv.partition("=") for kv in rest.split(","))
                        end[int(head, 16)] = {k: int(v) for k, _, v in pairs}
                    else:
                        key, _, val = item.partition("=")
                        end[key] = float(val)
        except (IndexError, ValueError) as exc:
            raise InputError(
                f"{path} line {no}: expected a hallemu log line, got {text!r}"
            ) from exc
    rm_arr = {a: np.array(v, dtype=float).reshape(-1, 6) for a, v in rm.items()}
    return EmulatorLog(
        sm={a: np.array(v) for a, v in sm.items()},
        rm_t={a: v[:, 0] for a, v in rm_arr.items()},
        rm_status={a: v[:, 1].astype(int) for a, v in rm_arr.items()},
        rm_counts={a: v[:, 2:5].astype(np.int64) for a, v in rm_arr.items()},
        rm_sm_t={a: v[:, 5] for a, v in rm_arr.items()},
        nack={a: np.array(v) for a, v in nack.items()},
        violations=viol,
        lines=np.array(lines, dtype=float).reshape(-1, 2),
        end=end,
    )


class Serial(BoardPort):
    """A pyserial port whose other end is the emulated board (see the module doc)."""

    def __init__(self, *args, **kwargs) -> None:
        self._opts: dict | None = None
        self._proc: subprocess.Popen | None = None
        self._eof = False
        self._stderr: IO[bytes] | None = None
        super().__init__(*args, **kwargs)

    # ------------------------------------------------------------------ open / close
    def from_url(self, url: str) -> None:
        self._opts = parse_url(url)

    def _stop(self) -> None:
        proc, self._proc = self._proc, None
        if proc is None:
            return
        if proc.poll() is None:
            proc.terminate()
        try:
            proc.wait(timeout=5)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
        if proc.stdout is not None:
            proc.stdout.close()

    def close(self) -> None:
        self._stop()
        if self._stderr is not None:
            self._stderr.close()
            self._stderr = None
        super().close()

    # ------------------------------------------------------------------ the board
    def _reset_board(self) -> None:
        """The board restarts: the emulator runs the firmware from reset."""
        self._stop()
        self._rx.clear()
        self._eof = False
        if self._stderr is not None:
            self._stderr.close()
        if self._opts is None:
            raise SerialException("hallemu: the port has no URL to start the board from")
        self._stderr = tempfile.TemporaryFile()
        try:
            self._proc = subprocess.Popen(
                emulator_command(self._opts),
                stdin=subprocess.DEVNULL,
                stdout=subprocess.PIPE,
                stderr=self._stderr,
            )
        except OSError as exc:
            raise SerialException(f"hallemu: cannot start the emulator ({exc})") from exc

    def _pump(self, wait: float = 0.0) -> None:
        """Move what the board has sent into the input buffer (waiting up to ``wait`` s)."""
        if self._proc is None or self._proc.stdout is None or self._eof:
            return
        fd = self._proc.stdout.fileno()
        ready, _, _ = select.select([fd], [], [], max(0.0, wait))
        while ready:
            chunk = os.read(fd, 65536)
            if not chunk:
                self._eof = True
                return
            self._rx += chunk
            ready, _, _ = select.select([fd], [], [], 0)

    def _gone(self) -> SerialException:
        rc = self._proc.wait() if self._proc is not None else None
        why = ""
        if self._stderr is not None:
            self._stderr.seek(0)
            why = self._stderr.read()[-2000:].decode("utf-8", "replace").strip()
        return SerialException(
            f"hallemu: the emulated board stopped (exit status {rc})" + (f": {why}" if why else "")
        )

    # ------------------------------------------------------------------ pyserial API
    def read(self, size: int = 1) -> bytes:
        if not self.is_open:
            raise PortNotOpenError()
        timeout = self._timeout
        deadline = None if timeout is None else time.monotonic() + timeout
        while len(self._rx) < size and not self._eof:
            left = 0.05 if deadline is None else min(0.05, deadline - time.monotonic())
            self._pump(left)
            if deadline is not None and time.monotonic() >= deadline:
                break
        if not self._rx and self._eof:
            raise self._gone()
        return self._take(size)
