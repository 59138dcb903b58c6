"""Driver, recorder and ``hallnb acquire`` on real pyserial transports: ``loop://`` and
``socket://`` to a scripted board on 127.0.0.1 (tests/serial_server.py)."""

from __future__ import annotations

import json
import os
import resource
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import serial

from hallnb import InputError, ProtocolError
from hallnb.face.cli import main
from hallnb.rig.board import register_url_handlers
from hallnb.rig.board.capture import read_capture
from hallnb.rig.board.driver import Disconnected, Driver, Stall
from hallnb.rig.board.reader import BannerEvent, Frame
from hallnb.rig.board.recorder import LOG_NAME, SUMMARY_NAME, Recorder, record
from tests.serial_server import BoardServer
from tests.streams import make_stream

ROOT = Path(__file__).resolve().parents[2]


def chunked(data: bytes, rng, max_chunk=200, delay=0.0):
    i = 0
    while i < len(data):
        k = int(rng.integers(1, max_chunk + 1))
        yield delay, data[i : i + k]
        i += k


def frames(events):
    return [e for e in events if isinstance(e, Frame)]


def test_register_url_handlers_is_idempotent():
    register_url_handlers()
    register_url_handlers()
    assert serial.protocol_handler_packages.count("hallnb.rig.board") == 1


def test_loop_url_round_trip(rng):
    s = make_stream(rng, 200)
    data = s.bytes()
    evs = []
    with Driver("loop://", banner_timeout=2) as drv:
        drv.connect()
        drv.write(b"\xf0\x0f reset noise" + data[:1000])
        assert drv.wait_banner() == s.banner
        for i in range(1000, len(data), 2000):  # loop:// holds 4096 bytes
            drv.write(data[i : i + 2000])
            evs += drv.poll()
        evs += drv.poll()
    fr = frames(evs)
    assert np.array_equal(np.stack([f.counts for f in fr]), s.counts)
    assert np.array_equal(np.stack([f.B for f in fr]), s.banner.settings.counts_to_tesla(s.counts))
    assert drv.counters.garbage_bytes_before_banner == len(b"\xf0\x0f reset noise")


def test_socket_round_trip_with_garbage_and_late_banner(rng):
    s = make_stream(rng, 300)
    script = [(0.0, b"\x00\xff\xfe boot \r\n\x80"), (0.4, s.banner_line)]
    script += list(chunked(b"".join(s.lines), rng, delay=0.001))
    with BoardServer(script) as srv, Driver(srv.url, banner_timeout=3) as drv:
        assert drv.open() == s.banner  # waited past banner_timeout / 2: DTR toggled
        evs = list(drv.events(seconds=5))
    assert isinstance(evs[-1], Disconnected) and "disconnected" in evs[-1].reason
    assert isinstance(evs[0], BannerEvent)
    fr = frames(evs)
    assert np.array_equal(np.stack([f.counts for f in fr]), s.counts)
    assert [f.seq for f in fr] == list(range(300))


def test_no_banner_is_a_clear_error(rng):
    s = make_stream(rng, 50)
    with BoardServer([(0.0, b"".join(s.lines))], close_at_end=False, max_seconds=3) as srv:
        drv = Driver(srv.url, banner_timeout=0.5)
        with pytest.raises(ProtocolError, match=r"no protocol banner within 0.5 s.*50 data"):
            drv.open()
        assert not drv.is_open
    with pytest.raises(ProtocolError, match="cannot open"):
        Driver("socket://127.0.0.1:1").open()


def test_board_that_stops_talking_then_resumes(rng):
    s = make_stream(rng, 60)
    script = [(0.0, s.banner_line + b"".join(s.lines[:30])), (0.6, b"".join(s.lines[30:]))]
    with BoardServer(script, close_at_end=False, max_seconds=5) as srv:
        with Driver(srv.url, stall_timeout=0.25) as drv:
            drv.open()
            evs = list(drv.events(seconds=1.5))
    stalls = [i for i, e in enumerate(evs) if isinstance(e, Stall)]
    assert len(stalls) == 2  # in the pause, and after the end
    assert drv.stalls == 2 and evs[stalls[0]].seconds >= 0.25
    fr = frames(evs)
    assert len(fr) == 60 and frames(evs[: stalls[0]])[-1].raw_seq == 29


def test_cable_pulled_mid_line_keeps_everything(tmp_path, rng):
    s = make_stream(rng, 100)
    cut = s.lines[70][:17]
    script = [(0.0, s.banner_line)] + [(0.002, ln) for ln in s.lines[:70]] + [(0.0, cut)]
    with BoardServer(script) as srv:
        summary = record(srv.url, 10, tmp_path, stall_timeout=5)
    assert summary.end_reason.startswith("disconnected") and summary.frames == 70
    assert summary.elapsed_s < 5
    raw = (tmp_path / LOG_NAME).read_bytes()
    assert raw == s.banner_line + b"".join(s.lines[:70]) + cut  # byte for byte
    cap = read_capture(tmp_path / LOG_NAME)
    assert np.array_equal(cap.counts, s.counts[:70]) and cap.counters.malformed == 1
    meta = json.loads((tmp_path / SUMMARY_NAME).read_text())
    assert meta["frames"] == 70 and meta["counters"]["frames"] == 70
    assert meta["banner"] == s.banner.format() and meta["end_reason"].startswith("disconnected")


def test_keyboard_interrupt_closes_and_keeps_data(tmp_path, rng):
    s = make_stream(rng, 200)
    script = [(0.0, s.banner_line)] + [(0.002, ln) for ln in s.lines]
    seen = []

    def on_event(ev):
        if isinstance(ev, Frame):
            seen.append(ev)
            if len(seen) == 50:
                raise KeyboardInterrupt

    with BoardServer(script, close_at_end=False) as srv, pytest.raises(KeyboardInterrupt):
        record(srv.url, 10, tmp_path, on_event=on_event)
    cap = read_capture(tmp_path / LOG_NAME)
    assert cap.n_frames >= 50
    assert np.array_equal(cap.counts, s.counts[: cap.n_frames])
    assert json.loads((tmp_path / SUMMARY_NAME).read_text())["end_reason"] == "interrupted"


def test_acquire_cli_progress_and_summary(tmp_path, rng, capsys):
    s = make_stream(rng, 120)
    script = [(0.0, s.banner_line)] + [(0.005, ln) for ln in s.lines]
    with BoardServer(script, close_at_end=False) as srv:
        rc = main(["acquire", "--port", srv.url, "--seconds", "1.2", "--out", str(tmp_path)])
    err = capsys.readouterr()
    assert rc == 0
    assert "frames" in err.err and "Hz" in err.err and "drops 0 lines" in err.err
    assert "serial.log:" in err.out and "(duration)" in err.out
    cap = read_capture(tmp_path / LOG_NAME)
    assert cap.n_frames > 50 and np.array_equal(cap.counts, s.counts[: cap.n_frames])


def test_killed_recorder_loses_at_most_the_last_second(tmp_path, rng):
    """SIGKILL a running ``hallnb acquire``: the log holds every line sent up to one second
    before the kill, and read_capture reads it."""
    s = make_stream(rng, 2000)
    script = [(0.0, s.banner_line)] + [(0.005, ln) for ln in s.lines]  # ~150 Hz
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    with BoardServer(script, close_at_end=False, max_seconds=15) as srv:
        cmd = [sys.executable, "-m", "hallnb", "acquire", "--port", srv.url]
        cmd += ["--seconds", "30", "--out", str(tmp_path), "--quiet"]
        proc = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
        try:
            assert srv.connected.wait(10), "acquire did not connect"
            deadline = time.monotonic() + 10
            while len(srv.sent) < 300 and time.monotonic() < deadline:
                time.sleep(0.05)
            os.kill(proc.pid, signal.SIGKILL)
            t_kill = time.monotonic()
            _, err = proc.communicate(timeout=5)
        finally:
            if proc.poll() is None:
                proc.kill()
            proc.communicate()
        sent = list(srv.sent)
    assert proc.returncode == -signal.SIGKILL, err.decode(errors="replace")
    cap = read_capture(tmp_path / LOG_NAME)
    n_due = sum(1 for t, data in sent if t < t_kill - 1.0 and data.startswith(b"$"))
    assert n_due >= 100
    assert cap.n_frames >= n_due
    assert np.array_equal(cap.counts, s.counts[: cap.n_frames])
    assert not (tmp_path / SUMMARY_NAME).exists()  # no chance to write it


def test_record_without_banner_keeps_the_bytes_and_says_why(tmp_path, rng):
    s = make_stream(rng, 20)
    with BoardServer([(0.0, b"".join(s.lines))], close_at_end=False, max_seconds=3) as srv:
        with pytest.raises(ProtocolError, match="no protocol banner"):
            record(srv.url, 5, tmp_path / "take", banner_timeout=0.6)
    assert (tmp_path / "take" / LOG_NAME).read_bytes() == b"".join(s.lines)
    meta = json.loads((tmp_path / "take" / SUMMARY_NAME).read_text())
    assert meta["end_reason"].startswith("error: ") and meta["banner"] is None
    assert meta["counters"]["data_before_banner"] == 20
    with pytest.raises(ProtocolError, match="cannot open"):
        record("socket://127.0.0.1:1", 1, tmp_path / "never")
    assert not (tmp_path / "never").exists()


def test_recorder_appends_and_syncs_within_the_interval(tmp_path):
    with Recorder(tmp_path, sync_interval=0.2) as rec:
        rec.write(b"abc")
        rec.write(b"def")
        assert (tmp_path / LOG_NAME).read_bytes() == b"abcdef"  # unbuffered: already there
        time.sleep(0.25)
        rec.tick()
        assert rec.synced
    with Recorder(tmp_path) as rec:  # append-only
        rec.write(b"gh")
    assert (tmp_path / LOG_NAME).read_bytes() == b"abcdefgh"


def test_record_through_a_stall_counts_it_and_keeps_the_data(tmp_path, rng):
    s = make_stream(rng, 40)
    script = [(0.0, s.banner_line + b"".join(s.lines[:20])), (0.8, b"".join(s.lines[20:]))]
    with BoardServer(script, close_at_end=False, max_seconds=5) as srv:
        summary = record(srv.url, 1.5, tmp_path, stall_timeout=0.3)
    assert summary.end_reason == "duration" and summary.stalls >= 1 and summary.frames == 40
    assert np.array_equal(read_capture(tmp_path / LOG_NAME).counts, s.counts)


# --------------------------------------------------------------------------- acquire's edges
SIM_URL = "hallsim://?segments=3&seed=0&faults=none&speed=0"


def test_acquire_out_must_be_a_folder(tmp_path, capsys, monkeypatch):
    a_file = tmp_path / "take.txt"
    a_file.write_text("not a folder")
    for out, match in ((str(a_file), "an existing file"), (str(a_file / "take"), "cannot create")):
        rc = main(["acquire", "--port", SIM_URL, "--seconds", "0.2", "--out", out, "--quiet"])
        err = capsys.readouterr().err
        assert rc == 1 and "--out" in err and match in err and "Traceback" not in err
    monkeypatch.chdir(tmp_path)
    rc = main(["acquire", "--port", SIM_URL, "--seconds", "0.2", "--out", "", "--quiet"])
    err = capsys.readouterr().err
    assert rc == 1 and "--out: expected a take folder, got ''" in err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["take.txt"]
    with pytest.raises(InputError, match="out: expected a take folder"):
        record(SIM_URL, 0.2, "")


def test_acquire_on_a_full_disk_keeps_whole_lines_and_says_what_was_lost(tmp_path):
    """``ulimit -f``: the log keeps the whole lines that fit, the summary counts exactly
    them, the message says how much was lost, exit status 1."""
    limit = 100_000

    def small_files():
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)

    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    cmd = [sys.executable, "-m", "hallnb", "acquire", "--port", SIM_URL, "--seconds", "20"]
    cmd += ["--out", str(tmp_path), "--quiet"]
    out = subprocess.run(
        cmd, env=env, capture_output=True, text=True, timeout=120, preexec_fn=small_files
    )
    assert out.returncode == 1, out.stderr
    assert "Traceback" not in out.stderr
    assert "serial.log" in out.stderr and "File too large" in out.stderr
    raw = (tmp_path / LOG_NAME).read_bytes()
    assert 0 < len(raw) <= limit and raw[-1:] in (b"\n", b"\r")
    meta = json.loads((tmp_path / SUMMARY_NAME).read_text())
    assert meta["bytes"] == len(raw) and meta["bytes_lost"] > 0
    assert meta["bytes_read"] == meta["bytes"] + meta["bytes_lost"]
    assert f"lost {meta['bytes_lost']:,} bytes" in out.stderr
    assert meta["end_reason"].startswith("error: ") and "File too large" in meta["end_reason"]
    # the whole lines as read: the port's own bytes, and the summary counts what is kept
    register_url_handlers()
    with serial.serial_for_url(SIM_URL, timeout=1) as port:
        want = port.read(len(raw))
    assert raw == want
    cap = read_capture(tmp_path / LOG_NAME)
    assert cap.counters.malformed == 0
    assert meta["frames"] == cap.n_frames and meta["counters"] == cap.counters.as_dict()


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGHUP], ids=["SIGTERM", "SIGHUP"])
def test_termination_signals_end_a_take_like_ctrl_c(tmp_path, sig):
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    port = "hallsim://?segments=1&seed=0&faults=none&speed=1"
    cmd = [sys.executable, "-m", "hallnb", "acquire", "--port", port, "--seconds", "60"]
    cmd += ["--out", str(tmp_path), "--quiet"]
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    log = tmp_path / LOG_NAME
    try:
        deadline = time.monotonic() + 30
        while (not log.exists() or log.stat().st_size < 2000) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert log.exists(), "acquire wrote nothing"
        proc.send_signal(sig)
        _, err = proc.communicate(timeout=20)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    name = signal.Signals(sig).name
    assert proc.returncode == 128 + sig, err.decode(errors="replace")
    assert f"interrupted ({name})" in err.decode()
    meta = json.loads((tmp_path / SUMMARY_NAME).read_text())
    assert meta["end_reason"] == f"interrupted: {name}"
    cap = read_capture(log)
    assert meta["bytes"] == log.stat().st_size and meta["bytes_lost"] == 0
    assert meta["frames"] == cap.n_frames > 0
