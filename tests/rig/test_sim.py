"""The simulated rig: determinism, physics cross-checks, formats and round trips."""

from __future__ import annotations

import io
import json

import numpy as np
import pandas as pd
import pytest

from hallnb.errors import InputError, ProtocolError
from hallnb.face.cli import main
from hallnb.kernels.rod import Rod
from hallnb.physics.magnetics import field_at_sensor
from hallnb.physics.mlx90393 import ANALOG_RANGE_T, STATUS_ERROR
from hallnb.rig.board.banner import Banner
from hallnb.rig.board.capture import read_capture
from hallnb.rig.board.lines import format_data_line, format_data_lines, parse_data_line
from hallnb.rig.sim import (
    PROGRAMS,
    SerialFaults,
    make_device,
    parse_faults,
    read_truth,
    simulate_take,
    write_take,
)
from hallnb.rig.sim.programs import TRAIN_LIMIT
from tests.conftest import CLOSE, ROUND_OFF, TIGHT

#: A rig without fabrication errors or strain variation (for closed-form checks).
IDEAL = dict(
    h_std=0.0,
    d_std=0.0,
    theta_std=0.0,
    polarization_rel_std=0.0,
    sensor_rot_std=0.0,
    magnet_rot_std=0.0,
    sensor_s_std=0.0,
    profile_slope_bending=0.0,
    profile_slope_torsion=0.0,
    profile_coef_std=0.0,
)


@pytest.fixture(scope="module")
def take3():
    return simulate_take(make_device(3, 0), "combined", seconds=8.0, seed=3)


@pytest.fixture(scope="module")
def take1():
    return simulate_take(make_device(1, 0), "twist-circle", seconds=8.0, seed=2)


def data_lines(serial: bytes) -> list[bytes]:
    return [ln for ln in serial.split(b"\r\n") if ln.startswith(b"$")]


# ----------------------------------------------------------------------------- seeds
def test_same_seeds_same_bytes_other_take_seed_other_motion():
    dev = make_device(3, 5)
    a = simulate_take(dev, "train", seconds=4.0, seed=1)
    b = simulate_take(make_device(3, 5), "train", seconds=4.0, seed=1)
    c = simulate_take(dev, "train", seconds=4.0, seed=2)
    assert a.serial == b.serial
    assert np.array_equal(a.motive_data, b.motive_data, equal_nan=True)
    assert a.serial != c.serial
    assert np.abs(a.truth["mocap_u"] - c.truth["mocap_u"]).max() > 1.0
    for key in ("fab_h", "fab_d", "fab_theta", "fab_polarization", "fab_sensor_rotvec"):
        assert np.array_equal(a.truth[key], c.truth[key])
    other = simulate_take(make_device(3, 6), "train", seconds=4.0, seed=1)
    assert not np.array_equal(a.truth["fab_d"], other.truth["fab_d"])
    assert np.array_equal(a.truth["mocap_u"], other.truth["mocap_u"])  # same take seed


@pytest.mark.parametrize(
    "segments,program", [(n, p) for n in (1, 3) for p in PROGRAMS[n] if p != "train"]
)
def test_every_program_runs_and_moves(segments, program):
    take = simulate_take(make_device(segments), program, seconds=6.0, seed=0)
    u = take.truth["mocap_u"]
    assert u.shape == (600, segments, 3) and np.all(np.isfinite(u))
    if program == "rotate":
        assert np.all(u == 0)
        R = take.truth["mocap_base_pose"][:, :3, :3]
        assert np.abs(R - R[0]).max() > 0.1
    else:
        assert np.abs(u).max() > 1.0


def test_bad_input_is_named():
    with pytest.raises(InputError, match="unknown parameter"):
        make_device(3, 0, no_such_field=1)
    with pytest.raises(InputError, match="segments"):
        make_device(2)
    with pytest.raises(InputError, match="program"):
        simulate_take(make_device(1), "cs-y")
    with pytest.raises(InputError, match="corrupt"):
        SerialFaults(corrupt_rate=2.0)
    with pytest.raises(InputError, match="bogus"):
        parse_faults("bogus:1")


# ----------------------------------------------------------------------------- field
def test_field_stays_in_range_over_the_training_strains():
    """Every fabricated pair of the default rig, over the whole cube the training program
    can reach (its limit times the largest profile weight), stays inside the range."""
    for segments in (1, 3):
        dev = make_device(segments, 0)
        w_max = 1 + np.abs(dev.profile).sum(-1).max()
        g = np.linspace(-1, 1, 9) * TRAIN_LIMIT * w_max
        q = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)
        for lay in dev.layouts:
            B = field_at_sensor(lay, q)
            assert np.abs(B).max() < 0.95 * ANALOG_RANGE_T
    take = simulate_take(make_device(3, 0), "train", seconds=30.0, seed=0)
    settings = take.device.settings
    assert not np.any(settings.clipped(take.counts))
    assert np.abs(take.truth["sensor_B_true"]).max() < settings.full_scale.min()


def test_counts_are_the_noisy_quantised_field(take3):
    s = take3.device.settings
    B = take3.truth["sensor_B_true"]
    err = s.counts_to_tesla(take3.counts) - B
    assert np.all(np.abs(err.mean(axis=(0, 1))) < 0.2e-6)
    expected = np.sqrt(s.noise_rms**2 + s.sensitivity**2 / 12)
    assert np.allclose(err.std(axis=(0, 1)), expected, rtol=0.1)


def test_earth_field_turns_with_the_sensor_on_rotate():
    dev = make_device(3, 0)
    take = simulate_take(dev, "rotate", seconds=20.0, seed=0)
    tr = take.truth
    mag = tr["sensor_B_true"] - tr["sensor_B_earth"]
    assert np.abs(mag - mag[0]).max() < TIGHT  # no deformation: the magnet field is fixed
    norm = np.linalg.norm(tr["sensor_B_earth"], axis=-1)
    assert np.allclose(norm, np.linalg.norm(dev.earth_field), rtol=ROUND_OFF)
    swing = np.ptp(tr["sensor_B_earth"], axis=0).max()
    assert 20e-6 < swing < 2 * np.linalg.norm(dev.earth_field) + 1e-9


# ----------------------------------------------------------------------------- strain
def test_strain_varies_along_each_segment(take3):
    f = take3.truth["mocap_field"].reshape(-1, 3, 4, 3)  # frames, segment, sample, axis
    u = take3.truth["mocap_u"]
    moving = np.abs(u) > 5.0
    rel = np.ptp(f, axis=2) / np.maximum(np.abs(u), 1e-9)
    assert np.all(rel[moving] > 0.02)
    # the segment mean of the field is the commanded strain (Legendre terms average out)
    assert np.allclose(f.mean(axis=2), u, atol=0.02 * np.abs(u).max())
    # PCAS (eq. 6 on the true end poses) differs from the mean: model error, but small
    d = np.abs(take3.truth["mocap_pcas"] - u)
    assert 1e-3 < d.mean() < 0.5


def test_uniform_strain_matches_the_pcas_rod():
    """Without strain variation the integrated rod is PCAS: eq. (6) returns the strain and
    the markers sit where hallnb.kernels.rod puts them."""
    dev = make_device(3, 0, **IDEAL)
    take = simulate_take(dev, "combined", seconds=4.0, seed=1)
    tr = take.truth
    assert np.allclose(tr["mocap_pcas"], tr["mocap_u"], atol=CLOSE)
    rod = Rod(dev.manipulator.lengths)
    mk = dev.manipulator.markers
    local = rod.points(tr["mocap_u"], mk.s_array, mk.p_array)
    base = tr["mocap_base_pose"]
    world = np.einsum("tij,tmj->tmi", base[:, :3, :3], local) + base[:, None, :3, 3]
    assert np.allclose(tr["mocap_markers"], world, atol=CLOSE)
    B = field_at_sensor(dev.layouts[0], tr["sensor_u"][:, 0])
    mag = tr["sensor_B_true"][:, 0] - tr["sensor_B_earth"][:, 0]
    assert np.allclose(mag, B, atol=ROUND_OFF)


# ----------------------------------------------------------------------------- serial
@pytest.mark.parametrize("version", [1, 2])
def test_vectorised_lines_equal_the_protocol_formatter(rng, version):
    n = 50
    seq = rng.integers(0, 2**32, n)
    t_us = rng.integers(0, 2**32, n)
    status = rng.integers(0, 256, (n, 3))
    counts = rng.integers(-32768, 32768, (n, 3, 3))
    lines = format_data_lines(seq, t_us, status, counts, version)
    for i in range(n):
        assert lines[i] == format_data_line(seq[i], t_us[i], status[i], counts[i], version)
    if version == 2:
        assert lines == format_data_lines(seq, t_us, status, counts)  # the default
    with pytest.raises(ProtocolError, match="expected protocol version 1 or 2, got 3"):
        format_data_lines(seq, t_us, status, counts, 3)


def test_serial_log_round_trip(take3):
    raw = take3.serial
    lines = raw.split(b"\r\n")
    banner_i = next(i for i, ln in enumerate(lines) if ln.startswith(b"# hallnb-fw"))
    banner = Banner.parse(lines[banner_i])
    assert banner.addresses == (0x0C, 0x0D, 0x0E) and banner.rate == 90
    parsed = [parse_data_line(ln, banner.n_sensors) for ln in lines[banner_i + 1 :] if ln]
    assert len(parsed) == len(take3.counts) == take3.meta["sensor_samples"]
    assert np.array_equal(np.stack([p.counts for p in parsed]), take3.counts)
    assert np.array_equal([p.seq for p in parsed], take3.seq)
    assert np.array_equal([p.t_us for p in parsed], take3.t_us)
    assert all(p.status == (0x22, 0x22, 0x22) for p in parsed)
    tesla = banner.settings.counts_to_tesla(np.stack([p.counts for p in parsed]))
    assert np.array_equal(tesla, take3.tesla) and take3.intact.all()
    assert 1 < len(b"\r\n".join(lines[:banner_i])) <= 26  # a little garbage before


def test_board_clock_rate_offset_and_wrap():
    dev = make_device(1, 0, clock_drift_ppm=200.0, micros_at_start=2**32 - 3_000_000)
    take = simulate_take(dev, "rate", seconds=6.0, seed=0)
    tr = take.truth
    t_us = tr["sensor_t_us"]
    assert np.mean(np.diff(t_us)) == pytest.approx(1e6 / 90, abs=0.01)
    slope = np.polyfit(np.arange(t_us.size), tr["sensor_t_stamp"], 1)[0]
    assert 1 / slope == pytest.approx(90 * (1 + 200e-6), rel=1e-6)
    truth = load_truth_from(take)
    assert np.allclose(truth.mocap_to_micros(tr["sensor_t_stamp"]), t_us, atol=1e-3)
    printed = np.array([parse_data_line(ln).t_us for ln in data_lines(take.serial)])
    assert np.sum(np.diff(printed.astype(np.int64)) < 0) == 1  # wraps once
    assert np.array_equal(printed, t_us % 2**32)
    assert take.meta["clock"]["drift_ppm"] == 200.0


def load_truth_from(take, tmp=None):
    import tempfile

    with tempfile.TemporaryDirectory() as d:
        write_take(take, d)
        return read_truth(d)


def test_faults_are_the_ones_asked_for():
    faults = SerialFaults(
        garbage_bytes=64,
        corrupt_rate=0.05,
        drop_rate=0.05,
        diag_rate=0.02,
        error_rate=0.02,
        stall_at_s=2.0,
        stall_s=1.5,
    )
    take = simulate_take(make_device(3, 0), "cs-y", seconds=10.0, seed=4, faults=faults)
    tr, m = take.truth, take.meta
    st = tr["sensor_line_state"]
    assert m["sensor_lines_corrupt"] == np.sum(st == 1) > 0
    assert m["sensor_lines_dropped_bytes"] == np.sum(st == 2) > 0
    assert m["sensor_diagnostics"] == np.sum(st == 3) > 0
    assert take.serial.count(b"\r\n! i2c error addr=0x0") == m["sensor_diagnostics"]
    good, bad = 0, 0
    for ln in take.serial.split(b"\r\n"):
        if ln.startswith(b"$"):
            try:
                parse_data_line(ln, 3)
                good += 1
            except ProtocolError:
                bad += 1
    assert good >= m["sensor_lines_intact"] - m["sensor_lines_dropped_bytes"]
    assert bad >= m["sensor_lines_corrupt"]
    # intact lines carry exactly the simulated samples
    intact = [parse_data_line(ln) for ln in data_lines(take.serial) if _ok(ln)]
    by_seq = {int(s): i for i, s in enumerate(tr["sensor_seq"])}
    for p in intact:
        assert np.array_equal(p.counts, tr["sensor_counts"][by_seq[p.seq]])
    # the stall: no samples for 1.5 s, seq without a gap across it
    dt = np.diff(tr["sensor_t_us"])
    assert dt.max() == pytest.approx(1.5e6 + 1e6 / 90, abs=2e4)
    assert np.all(np.diff(tr["sensor_seq"]) == 1)
    assert np.any(tr["sensor_status"] & STATUS_ERROR)


def _ok(line: bytes) -> bool:
    try:
        parse_data_line(line)
        return True
    except ProtocolError:
        return False


# ----------------------------------------------------------------------------- files
def test_motive_csv_structure_and_values(tmp_path, take3, take1):
    for take, bodies, markers in ((take3, ["Base"], 5), (take1, ["Base", "Tip"], 0)):
        out = write_take(take, tmp_path / take.program)
        raw = (out / "motive.csv").read_bytes()
        assert raw.count(b"\r\n") == raw.count(b"\n") == 7 + len(take.motive_data)
        rows = raw.decode("ascii").split("\r\n")
        head = rows[0].split(",")
        kv = dict(zip(head[::2], head[1::2]))
        assert kv["Format Version"] == "1.23"
        assert kv["Export Frame Rate"] == kv["Capture Frame Rate"] == "100.000000"
        assert kv["Rotation Type"] == "Quaternion" and kv["Length Units"] == "Millimeters"
        assert kv["Coordinate Space"] == "Global"
        assert kv["Total Exported Frames"] == str(len(take.motive_data))
        assert rows[1] == ""
        assert [r.split(",")[:2] for r in rows[2:7]] == [
            ["", "Type"], ["", "Name"], ["", "ID"], ["", ""], ["Frame", "Time (Seconds)"]
        ]  # fmt: skip
        ncol = 2 + 8 * len(bodies) + 3 * markers
        assert {len(r.split(",")) for r in rows[2:-1]} == {ncol}
        df = pd.read_csv(io.BytesIO(raw), skiprows=7, header=None)
        assert df.shape == (len(take.motive_data), ncol)
        names = rows[3].split(",")[2:]
        assert sorted(set(names)) == sorted(bodies + [f"Rod:M{i}" for i in range(1, markers + 1)])
        assert rows[4].split(",")[2].startswith('"')
        assert np.allclose(df[1], df[0] / 100, atol=CLOSE)
        written = take.truth["mocap_csv_values"]
        assert np.allclose(df.to_numpy(), written, atol=5.1e-7, rtol=0, equal_nan=True)
        assert list(take.truth["mocap_csv_columns"][:2]) == [
            f"Rigid Body|Base|{rows[4].split(',')[2].strip(chr(34))}|Rotation|X",
            f"Rigid Body|Base|{rows[4].split(',')[2].strip(chr(34))}|Rotation|Y",
        ]
        # values: markers within noise of the truth, body poses close to the true frames
        tr = take.truth
        if markers:
            got = df.iloc[:, 10:].to_numpy().reshape(-1, markers, 3) / 1e3
            err = np.abs(got - tr["mocap_markers"])
            assert np.nanmax(err) < 1.5e-3 and 0.05e-3 < np.nanstd(got - tr["mocap_markers"])
            assert np.isnan(got).mean() < 0.1
        base_pos = df.iloc[:, 6:9].to_numpy() / 1e3
        true_base = (tr["mocap_base_pose"] @ take.device.base_body_offset)[:, :3, 3]
        assert np.nanmax(np.abs(base_pos - true_base)) < 0.5e-3
        q = df.iloc[:, 2:6].to_numpy()
        assert np.allclose(np.linalg.norm(q[~np.isnan(q[:, 0])], axis=1), 1, atol=1e-5)


def test_occlusion_gaps_are_blank_cells():
    dev = make_device(3, 0, marker_occlusion_rate_hz=1.0, body_occlusion_rate_hz=0.5)
    take = simulate_take(dev, "cs-y", seconds=5.0, seed=0)
    data = take.motive_data
    gaps = np.isnan(data[:, 10:]).reshape(len(data), 5, 3)
    assert np.all(gaps.all(-1) == gaps.any(-1))  # a marker is blank in all three axes
    assert 0.02 < gaps.any(-1).mean() < 0.6
    assert np.isnan(data[:, 2:10]).any()
    from hallnb.rig.sim.files import format_motive_rows

    text = format_motive_rows(data)
    assert ",,," in text and "nan" not in text


def test_take_folder(tmp_path, take1):
    out = write_take(take1, tmp_path / "t")
    names = sorted(p.name for p in out.iterdir())
    assert names == ["manipulator.json", "motive.csv", "serial.log", "take.json", "truth.npz"]
    assert (out / "serial.log").read_bytes() == take1.serial
    meta = json.loads((out / "take.json").read_text())
    assert meta["program"] == "twist-circle" and meta["segments"] == 1
    truth = read_truth(out)
    assert truth.meta == meta
    assert np.array_equal(truth.sensor_counts, take1.counts)
    assert truth["mocap_u"].shape == (800, 1, 3)
    with pytest.raises(InputError, match="no truth file"):
        read_truth(tmp_path / "missing")


def test_cli_writes_a_take(tmp_path, capsys):
    out = tmp_path / "cli"
    rc = main(
        ["simulate", "--segments", "1", "--program", "rotate", "--seconds", "2", "--seed", "1",
         "--out", str(out), "--quiet", "--faults", "none"]
    )  # fmt: skip
    assert rc == 0 and "wrote" in capsys.readouterr().out
    v2 = (out / "serial.log").read_bytes()
    assert v2.startswith(b"# hallnb-fw 2 sensors=1 addr=0x0C")
    assert json.loads((out / "take.json").read_text())["protocol"] == 2
    rc = main(
        ["simulate", "--segments", "1", "--program", "rotate", "--seconds", "2", "--seed", "1",
         "--out", str(tmp_path / "v1"), "--quiet", "--faults", "none", "--protocol", "1"]
    )  # fmt: skip
    v1 = (tmp_path / "v1" / "serial.log").read_bytes()
    assert rc == 0 and v1.startswith(b"# hallnb-fw 1 sensors=1 addr=0x0C")
    assert v1.count(b"\r\n") == v2.count(b"\r\n") and len(v2) - len(v1) == 2 * v1.count(b"*")
    a, b = read_capture(out / "serial.log"), read_capture(tmp_path / "v1" / "serial.log")
    assert np.array_equal(a.counts, b.counts) and np.array_equal(a.t_us, b.t_us)
    assert main(["simulate", "--segments", "1", "--program", "cs-y", "--out", str(out)]) == 1


def _fixture(name: str):
    from tests.fixtures import SKIP_REASON, motive_fixtures_dir

    root = motive_fixtures_dir()
    if root is None:
        pytest.skip(SKIP_REASON)
    if not (root / name).is_file():
        pytest.fail(f"{root} has no {name}")
    return root / name


def test_rigid_body_columns_match_a_real_export(take1):
    """Rows 3-7 of a rigid body look exactly like a real Motive 1.23 export's."""
    real = _fixture("motive_pathviewr_rigidbody_100hz_meters.csv").read_bytes().split(b"\r\n")
    ours = take1.motive_header.encode("ascii").split(b"\r\n")
    assert ours[0].split(b",")[::2][:4] == real[0].split(b",")[::2][:4]
    assert real[1] == ours[1] == b""
    for r, o in zip(real[2:7], ours[2:7]):
        r_cells, o_cells = r.split(b","), o.split(b",")
        if r_cells[1] in (b"Name", b"ID"):  # names and IDs differ, their layout does not
            assert len(set(o_cells[2:10])) == 1 and (o_cells[2][:1] == b'"') == (
                r_cells[2][:1] == b'"'
            )
        else:
            assert o_cells[:10] == r_cells[:10]


def test_rod_direction_and_clock_mapping(take1):
    up = make_device(1, 0, rod_direction="up", clamp_tilt_std=0.0)
    assert np.allclose(up.R_clamp[:, 0], [0, 1, 0])
    down = make_device(1, 0, clamp_tilt_std=0.0)
    assert np.allclose(down.R_clamp[:, 0], [0, -1, 0])
    truth = load_truth_from(take1)
    t = truth.sensor_t_stamp
    assert np.allclose(truth.micros_to_mocap(truth.mocap_to_micros(t)), t, atol=ROUND_OFF)
