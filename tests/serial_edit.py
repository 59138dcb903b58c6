"""Rewriting the data lines of a simulated ``serial.log`` for the tests: what a real capture
can hold and the simulator does not write (a board reset mid-take, every line with a sensor
error). The lines stay well formed (their checksums recomputed), so only the change tested
differs from a take the simulator wrote.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

from hallnb.rig.board.lines import DataLine, format_data_line, parse_data_line


def data_lines(path: Path) -> tuple[list[bytes], list[int]]:
    """The lines of ``path`` (CRLF split off) and the indices of its data lines."""
    lines = Path(path).read_bytes().split(b"\r\n")
    return lines, [i for i, ln in enumerate(lines) if ln.startswith(b"$")]


def rewrite_data_lines(path: Path, fn: Callable[[int, DataLine], bytes | None]) -> None:
    """Replace the ``k``-th data line (0-based) of ``path`` by ``fn(k, line)`` (a line
    without its CRLF; None keeps it)."""
    lines, idx = data_lines(path)
    for k, i in enumerate(idx):
        new = fn(k, parse_data_line(lines[i]))
        if new is not None:
            lines[i] = new.rstrip(b"\r\n")
    Path(path).write_bytes(b"\r\n".join(lines))


def with_error_bit(path: Path) -> None:
    """Set the MLX90393's ERROR bit (0x10) in every status byte of every data line."""
    rewrite_data_lines(
        path,
        lambda k, dl: format_data_line(dl.seq, dl.t_us, [s | 0x10 for s in dl.status], dl.counts),
    )


def insert_reset(path: Path, fraction: float, boot_s: float = 1.5) -> dict:
    """A board reset before the data line at ``fraction`` of the capture's data lines: the
    lines of the first ``boot_s`` seconds after it are lost (the board boots), then come
    bootloader garbage and the banner again, and ``seq`` and ``micros()`` restart (the
    first line after the reset at seq 0, ``t_us`` of ``boot_s``).

    Returns
    -------
    dict
        ``line``: the 1-based line number of the new banner in the rewritten file;
        ``seq_shift``: what to add to a ``seq`` after the reset to get the simulator's;
        ``first``, ``kept``: the index of the first data line after the reset and how
        many lines the boot lost.
    """
    lines, idx = data_lines(path)
    banner = next(ln for ln in lines if ln.startswith(b"# hallnb-fw"))
    k0 = round(fraction * len(idx))
    first = parse_data_line(lines[idx[k0]])
    t_reset = first.t_us
    lost = [
        k
        for k in range(k0, len(idx))
        if parse_data_line(lines[idx[k]]).t_us < t_reset + boot_s * 1e6
    ]
    k1 = lost[-1] + 1 if lost else k0
    after = parse_data_line(lines[idx[k1]])
    t0 = after.t_us - int(boot_s * 1e6)
    out = [*lines[: idx[k0]], b"\x00\xfe garbage", banner]
    line_no = len(out)  # the banner's 1-based line number
    for i in range(idx[k1], len(lines)):
        ln = lines[i]
        if ln.startswith(b"$"):
            dl = parse_data_line(ln)
            ln = format_data_line(dl.seq - after.seq, dl.t_us - t0, dl.status, dl.counts)
            ln = ln.rstrip(b"\r\n")
        out.append(ln)
    Path(path).write_bytes(b"\r\n".join(out))
    return {"line": line_no, "seq_shift": after.seq, "first": k1, "lost": k1 - k0}
