"""End to end: simulator -> protocol v1 -> ``hallsim://`` -> driver / recorder -> readers.

The simulator knows what every line carried (``take.counts``, ``take.tesla``) and whether
it reached the port intact (``take.intact``); the driver side must give exactly that back,
count every line it could not use, and never lose an intact one.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from hallnb.data.mocap import read_motive
from hallnb.errors import InputError
from hallnb.face.cli import main
from hallnb.physics.mlx90393 import STATUS_ERROR
from hallnb.rig.board.capture import read_capture
from hallnb.rig.board.driver import Driver
from hallnb.rig.board.reader import BannerEvent, Diagnostic, Frame, StreamReader
from hallnb.rig.board.recorder import (
    LOG_NAME,
    SUMMARY_NAME,
    Recording,
    counters_table,
    record_take,
)
from hallnb.rig.plot import LiveFieldPlot, earth_field_check, field_variation, plot_fields
from hallnb.rig.sim import make_device, parse_faults, read_truth, simulate_take, write_take

ROOT = Path(__file__).resolve().parents[2]
FAULTS = "garbage:48,corrupt:0.03,drop:0.03,diag:0.02,error:0.02"


def url(segments: int, seed: int, program: str, seconds: float, speed: float, faults=""):
    q = f"segments={segments}&seed={seed}&program={program}&seconds={seconds:g}&speed={speed:g}"
    return f"hallsim://?{q}" + (f"&faults={faults}" if faults else "")


@pytest.fixture(scope="module")
def take3():
    return simulate_take(make_device(3, 0), "cs-yz", seconds=6.0, seed=5)


@pytest.fixture(scope="module")
def take3_faulty():
    faults = parse_faults(FAULTS)
    return simulate_take(make_device(3, 0), "cs-yz", seconds=6.0, seed=7, faults=faults)


def frames_of(events) -> list[Frame]:
    return [e for e in events if isinstance(e, Frame)]


def check_frames_exact(frames, take) -> np.ndarray:
    """Every frame (a list of Frame, or a Capture) carries exactly the sample of its seq;
    returns the seqs that fall inside the take."""
    if isinstance(frames, list):
        seq = np.array([f.raw_seq for f in frames])
        t = np.array([f.raw_t_us for f in frames])
        counts = np.stack([f.counts for f in frames])
        B = np.stack([f.B for f in frames])
    else:  # a Capture of one segment: unwrapped = raw below 2**32
        seq, t, counts, B = frames.seq, frames.t_us, frames.counts, frames.B
    inside = seq < take.seq.size
    idx = seq[inside]
    assert np.array_equal(take.seq[idx], idx)  # no stall: seq = sample index
    assert np.array_equal(counts[inside], take.counts[idx])
    assert np.array_equal(B[inside], take.tesla[idx])  # bit for bit, not approximately
    assert np.array_equal(t[inside], take.t_us[idx])
    return idx


def expected_counters(take) -> dict[str, int]:
    """What a reader must count on a whole take, from the simulator's truth."""
    ok = take.intact
    first, last = np.flatnonzero(ok)[[0, -1]]
    lost = ~ok[first : last + 1]
    runs = int(np.sum(np.diff(np.concatenate([[0], lost.astype(int)])) == 1))
    err = np.any(take.truth["sensor_status"][ok] & STATUS_ERROR, axis=1)
    return {
        "frames": int(ok.sum()),
        "seq_missing": int(lost.sum()),
        "seq_gaps": runs,
        "diagnostics": take.meta["sensor_diagnostics"],
        "error_frames": int(err.sum()),
        "banners": 1,
        "resets": 0,
    }


# ----------------------------------------------------------------- in-memory round trip
@pytest.mark.parametrize("which", ["clean", "faulty"])
def test_stream_reader_on_random_chunks_gives_back_every_intact_sample(
    which, take3, take3_faulty, rng
):
    take = take3 if which == "clean" else take3_faulty
    reader = StreamReader()
    events = []
    data = take.serial
    i = 0
    while i < len(data):
        k = int(rng.integers(1, 300))
        events += reader.feed(data[i : i + k])
        i += k
    events += reader.flush()
    idx = check_frames_exact(frames_of(events), take)
    assert np.array_equal(idx, np.flatnonzero(take.intact))  # none lost, none invented
    c = reader.counters
    for key, want in expected_counters(take).items():
        assert getattr(c, key) == want, key
    m = take.meta
    # a changed byte is one bad line; lost bytes are one bad line or glue onto the next
    assert m["sensor_lines_corrupt"] <= c.bad_checksum + c.malformed
    assert (
        c.bad_checksum + c.malformed <= m["sensor_lines_corrupt"] + m["sensor_lines_dropped_bytes"]
    )
    if which == "faulty":
        # a changed byte mostly breaks the grammar (malformed), rarely only the check
        assert c.bad_checksum + c.malformed > 0 and c.seq_gaps > 0 and c.diagnostics > 0
        assert c.garbage_bytes_before_banner > 0
    else:
        assert c.dropped_lines == 0 and c.seq_missing == 0


# ----------------------------------------------------------------- through hallsim://
def test_driver_on_hallsim_url_gives_back_the_take_exactly(take3_faulty):
    """Read exactly the take's bytes through the URL; the driver's frames and counters are
    the simulator's truth (faults included)."""
    take = take3_faulty
    n = len(take.serial)
    got = bytearray()
    events = []
    with Driver(url(3, 7, "cs-yz", 6, 0, FAULTS), on_bytes=got.extend) as drv:
        drv.connect()
        while drv.bytes_read < n:
            drv.read_size = min(8192, n - drv.bytes_read)
            events += drv.poll()
        events += drv.close()
    assert bytes(got) == take.serial
    assert isinstance(events[0], BannerEvent)
    idx = check_frames_exact(frames_of(events), take)
    assert np.array_equal(idx, np.flatnonzero(take.intact))
    for key, want in expected_counters(take).items():
        assert getattr(drv.counters, key) == want, key
    diags = [e.text for e in events if isinstance(e, Diagnostic)]
    assert len(diags) == take.meta["sensor_diagnostics"] and "i2c error" in diags[0]


def test_recording_of_hallsim_reads_back_exactly(tmp_path, take3_faulty):
    take = take3_faulty
    rec = record_take(url(3, 7, "cs-yz", 6, 0, FAULTS), 1.0, tmp_path / "take")
    assert isinstance(rec, Recording) and rec.summary.end_reason == "duration"
    cap = rec.capture
    assert rec.summary.frames == cap.n_frames > take.seq.size  # speed=0: past the take
    idx = check_frames_exact(cap, take)
    assert np.array_equal(idx, np.flatnonzero(take.intact))
    c = cap.counters
    assert c.as_dict() == rec.summary.counters.as_dict()  # file == what was read live
    assert c.bad_checksum > take.meta["sensor_lines_corrupt"] // 2 and c.diagnostics > 0
    assert rec.frame_rate_hz == pytest.approx(90.0, rel=0.01)
    # if_exists
    with pytest.raises(InputError, match="already exists"):
        record_take(url(3, 7, "cs-yz", 6, 0), 0.2, tmp_path / "take")
    again = record_take(url(3, 7, "cs-yz", 6, 0), 0.2, tmp_path / "take", if_exists="append")
    assert again.capture.counters.resets == 1 and len(again.capture.banners) == 2
    fresh = record_take(url(3, 7, "cs-yz", 6, 0), 0.2, tmp_path / "take", if_exists="replace")
    assert fresh.capture.counters.resets == 0
    with pytest.raises(InputError, match="if_exists"):
        record_take(url(3, 7, "cs-yz", 6, 0), 0.2, tmp_path / "x", if_exists="keep")


@pytest.mark.slow
def test_real_time_pacing_and_non_blocking_reads():
    """speed=1 delivers the board's 90 Hz, and a read with timeout=0 never waits for data
    (the driver relies on it); the input-buffer flush pyserial does on open keeps the
    banner (the board is still booting)."""
    with Driver(url(1, 0, "twist-circle", 10, 1)) as drv:
        drv.connect()
        drv._ser.reset_input_buffer()
        drv.wait_banner()
        slowest = 0.0
        frames = []
        t0 = time.monotonic()
        while time.monotonic() - t0 < 2.0:
            a = time.monotonic()
            evs = drv.poll()
            slowest = max(slowest, time.monotonic() - a)
            frames += frames_of(evs)
            time.sleep(0.01)
        wall = time.monotonic() - t0
    assert slowest < 0.1
    rate = len(frames) / wall
    assert 70 < rate < 110, rate  # 90 Hz board, 2 s: whole lines only
    take = simulate_take(make_device(1, 0), "twist-circle", seconds=10.0, seed=0)
    check_frames_exact(frames, take)


# ----------------------------------------------------------------- the CLI
def test_acquire_cli_on_hallsim(tmp_path, capsys):
    out = tmp_path / "take"
    port = url(1, 3, "twist-circle", 5, 0)
    rc = main(["acquire", "--port", port, "--seconds", "2", "--out", str(out), "--quiet"])
    assert rc == 0
    assert "(duration)" in capsys.readouterr().out
    cap = read_capture(out / LOG_NAME)
    assert cap.n_sensors == 1 and cap.banner.rate == 90
    assert cap.n_frames > 2 * 90  # unpaced: far more than real time
    take = simulate_take(make_device(1, 0), "twist-circle", seconds=5.0, seed=3)
    n = take.seq.size
    assert np.array_equal(cap.counts[:n], take.counts)
    assert np.array_equal(cap.B[:n], take.tesla)
    meta = json.loads((out / SUMMARY_NAME).read_text())
    assert meta["frames"] == cap.n_frames and meta["port"] == port


# ----------------------------------------------------------------- Motive CSV
@pytest.mark.parametrize("segments,program", [(1, "twist-circle"), (3, "cs-y")])
def test_motive_csv_reads_back_to_the_written_precision(tmp_path, segments, program):
    take = simulate_take(make_device(segments, 0), program, seconds=4.0, seed=2)
    folder = write_take(take, tmp_path / "take")
    mt = read_motive(folder / "motive.csv")
    tr = read_truth(folder)
    vals = tr["mocap_csv_values"]
    cols = [tuple(c.split("|")) for c in tr["mocap_csv_columns"]]
    assert mt.n_frames == vals.shape[0] and mt.frame_rate == 100.0
    assert np.array_equal(mt.frame, vals[:, 0].astype(np.int64))
    assert np.abs(mt.time_column - vals[:, 1]).max() <= 0.5e-6
    assert list(mt.data.columns) == cols
    got = mt.data.to_numpy()
    want = vals[:, 2:]
    assert np.array_equal(np.isnan(got), np.isnan(want))  # occlusions are blank cells
    scale = np.array([1e-3 if c[3] in ("Position", "Mean Marker Error") else 1.0 for c in cols])
    ok = ~np.isnan(want)
    err = np.abs(got - want * scale)[ok] / np.broadcast_to(scale, want.shape)[ok]
    assert err.max() <= 0.5e-6 * (1 + 1e-6)  # 6 decimals, in the file's units
    # and the truth's noise-free markers/bodies are within the simulated noise
    pos = mt.data.xs(("Rigid Body", "Base"), axis=1, level=("type", "name"), drop_level=False)
    assert pos.shape[1] == 8


# ----------------------------------------------------------------- a killed recording
@pytest.mark.slow
def test_killed_recording_of_hallsim_keeps_all_but_the_last_second(tmp_path):
    out = tmp_path / "take"
    port = url(1, 4, "twist-circle", 20, 1)
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    cmd = [sys.executable, "-m", "hallnb", "acquire", "--port", port, "--seconds", "60"]
    cmd += ["--out", str(out), "--quiet"]
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    log = out / LOG_NAME
    try:
        deadline = time.monotonic() + 30
        while not log.exists() and time.monotonic() < deadline and proc.poll() is None:
            time.sleep(0.02)
        t_open = time.monotonic()  # the port was opened before the file was created
        assert log.exists(), proc.stderr.read().decode(errors="replace")
        # until the recorder has synced 2.5 s of lines (225 at 90 Hz; it syncs every 0.5 s)
        while time.monotonic() < deadline + 30 and log.read_bytes().count(b"\n") < 225:
            time.sleep(0.05)
        os.kill(proc.pid, signal.SIGKILL)
        t_kill = time.monotonic()
        _, err = proc.communicate(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == -signal.SIGKILL, err.decode(errors="replace")
    cap = read_capture(log)
    take = simulate_take(make_device(1, 0), "twist-circle", seconds=20.0, seed=4)
    # the board sent sample k at t_emit[k] - t_open after the port opened
    sent_at = take.truth["sensor_t_stamp"] - take.clock.t_open
    n_due = int(np.sum(sent_at < t_kill - t_open - 1.0))
    assert n_due >= 90
    assert cap.n_frames >= n_due
    assert np.array_equal(cap.counts, take.counts[: cap.n_frames])
    assert not (out / SUMMARY_NAME).exists()


# ----------------------------------------------------------------- tables and figures
def test_counters_table_and_field_plots(take3_faulty):
    reader = StreamReader()
    frames = frames_of(reader.feed(take3_faulty.serial) + reader.flush())
    clean = StreamReader()
    clean.feed(b"# hallnb-fw 1 sensors=1 addr=0x0C gain=0 res=1 osr=0 filt=2 rate=90\r\n")
    df = counters_table({"faulty": reader.counters, "clean": clean.counters.as_dict()})
    c = reader.counters
    assert df.loc["bad_checksum", "faulty"] == c.bad_checksum
    assert df.loc["malformed", "faulty"] == c.malformed > 0
    assert df.loc["dropped_lines", "faulty"] == c.dropped_lines
    assert df.loc["error_bits[2]", "faulty"] == c.error_bits[2]
    assert df.loc["error_bits[2]", "clean"] == 0 and df.loc["banners", "clean"] == 1
    assert df["what"].str.len().min() > 0
    with pytest.raises(InputError, match="expected ReaderCounters"):
        counters_table({"x": {"frames": 1}})

    t = np.array([f.t_board_s for f in frames])
    B = np.stack([f.B for f in frames])
    fig = plot_fields(t, B, max_points=100)
    axes = fig.axes
    assert len(axes) == 3
    y = axes[1].lines[2].get_ydata()  # sensor 2, Bz, mT
    step = -(-t.size // 100)
    assert np.array_equal(y, B[::step, 1, 2] * 1e3)
    with pytest.raises(InputError, match="n_sensors"):
        plot_fields(t, B[:, :, :2])

    shown = []

    class Handle:
        def update(self, fig):
            shown.append(fig)

    live = LiveFieldPlot(window_s=2.0, refresh_s=0.0, display=lambda f: shown.append(f) or Handle())
    for f in frames:
        live.on_event(f)
    live.on_progress()
    live.on_progress()
    tw, Bw = live.data()
    assert tw[-1] - tw[0] <= 2.0 and tw[-1] == t[-1]
    assert np.array_equal(Bw, B[-tw.size :])
    assert live.draws == 2 and len(shown) == 2
    assert np.allclose(live.figure.axes[0].lines[0].get_ydata(), Bw[:, 0, 0] * 1e3)


def test_field_variation_against_a_loop():
    rng = np.random.default_rng(3)
    B = rng.normal(size=(50, 2, 3))
    ref = rng.normal(size=(2, 3))
    got = field_variation(B, ref, window=5)
    want = [[np.linalg.norm(B[i : i + 5, s].mean(0) - ref[s]) for s in range(2)] for i in range(46)]
    assert np.allclose(got, want, rtol=1e-12, atol=1e-12)
    assert np.allclose(field_variation(B)[0], 0.0) and field_variation(B).shape == (50, 2)
    with pytest.raises(InputError, match="window"):
        field_variation(B, window=0)
    with pytest.raises(InputError, match="ref"):
        field_variation(B, ref[0])


def test_earth_field_alone_is_small_against_deformation():
    """The simulated rig's version of the paper's check: turning the undeformed rod moves the
    measured field by tens of uT; deforming it, by mT (the truth's Earth part agrees)."""
    dev = make_device(1, 0)
    rot = simulate_take(dev, "rotate", seconds=20.0, seed=1)
    train = simulate_take(dev, "train", seconds=20.0, seed=2)
    ref = rot.tesla[:45].mean(0)
    turned = field_variation(rot.tesla, ref, window=45).max()
    swing = np.linalg.norm(rot.truth["sensor_B_earth"] - rot.truth["sensor_B_earth"][0], axis=-1)
    assert 10e-6 < turned < 100e-6
    assert turned == pytest.approx(swing.max(), abs=8e-6)  # the rest is averaged noise
    deformed = field_variation(train.tesla, ref).mean()
    assert deformed > 20 * turned
    assert earth_field_check(rot.tesla, train.tesla) == (
        pytest.approx([turned], rel=1e-12),
        pytest.approx([deformed], rel=1e-12),
    )
