"""process_take on takes that a rig can record and the simulator does not write by itself:
a board reset mid-take, sensors that report errors, Length Units or rod lengths that do
not match the rig. Each is made from a short simulated take (tests/serial_edit.py)."""

from __future__ import annotations

import json
import shutil
import warnings

import numpy as np
import pytest

from hallnb.data.clock import ClockMap, read_clock_json, write_clock_json
from hallnb.data.sessions import MIN_SESSION_S
from hallnb.data.tables import table_arrays
from hallnb.data.takes import process_take
from hallnb.errors import HallnbWarning, InputError
from hallnb.rig.board.capture import read_capture
from hallnb.rig.sim import read_truth, simulate
from tests.serial_edit import insert_reset, with_error_bit

#: RMS error of the eq. (6) labels against the true PCAS strains on the simulator's
#: one-segment takes (rad/m per axis; docs/groundtruth.md): 0.13-0.25.
LABEL_RMS_TOL = 0.3


@pytest.fixture(scope="module")
def one_segment(tmp_path_factory):
    """A 26 s one-segment training take: a reset at half of it leaves two sessions longer
    than MIN_SESSION_S (10 s)."""
    return simulate(1, "train", 26.0, 3, 0, tmp_path_factory.mktemp("sim") / "take")


@pytest.fixture(scope="module")
def short_one_segment(tmp_path_factory):
    """A 10 s one-segment training take."""
    return simulate(1, "train", 10.0, 5, 0, tmp_path_factory.mktemp("sim1") / "take")


@pytest.fixture(scope="module")
def three_segments(tmp_path_factory):
    """A 12 s three-segment training take."""
    return simulate(3, "train", 12.0, 4, 0, tmp_path_factory.mktemp("sim3") / "take")


def _copy(src, tmp_path, name="take"):
    dst = tmp_path / name
    shutil.copytree(src, dst)
    return dst


def _label_rms(res, truth, seq_shift: int) -> dict[int, np.ndarray]:
    """Per board session: the RMS error of the table's labels against the truth's PCAS
    strains of the same samples (found by their seq, shifted back after a reset)."""
    tab = res.table
    sess = tab["board_session"].to_numpy() if "board_session" in tab else np.zeros(len(tab), int)
    seq = tab["seq"].to_numpy() + np.where(sess > 0, seq_shift, 0)
    k = np.searchsorted(truth["sensor_seq"], seq)
    assert np.array_equal(truth["sensor_seq"][k], seq)
    err = tab[["q1_1", "q1_2", "q1_3"]].to_numpy() - truth["sensor_pcas"][k, 0]
    return {int(s): np.sqrt(np.nanmean(err[sess == s] ** 2, axis=0)) for s in np.unique(sess)}


# ------------------------------------------------------------------------ board resets
def test_a_board_reset_splits_the_take_into_sessions_aligned_on_their_own(one_segment, tmp_path):
    take = _copy(one_segment, tmp_path)
    reset = insert_reset(take / "serial.log", 0.5)  # seq and micros() restart at 50 %
    with warnings.catch_warnings():
        warnings.simplefilter("error", HallnbWarning)  # nothing to warn about
        res = process_take(take)
    assert res.counts["board_sessions"] == 2 and res.counts["samples_left_out"] == 0
    assert [s.line for s in res.sessions] == [None, reset["line"]]
    assert all(s.clock is not None and s.span_s > MIN_SESSION_S for s in res.sessions)
    # each session's labels are as good as a take without a reset
    rms = _label_rms(res, read_truth(take), reset["seq_shift"])
    assert set(rms) == {0, 1}
    for s, v in rms.items():
        assert np.all(v < LABEL_RMS_TOL), (s, v)
    # one time axis for the whole table: the first session's board clock, increasing
    t = res.table["t"].to_numpy()
    assert np.all(np.diff(t) > 0)
    raw = read_capture(take / "serial.log").t_board_s[res.sessions[1].rows]
    t1 = t[res.table["board_session"].to_numpy() == 1]
    assert np.allclose(res.clock.to_mocap(t1), res.sessions[1].clock.to_mocap(raw), atol=1e-9)
    assert len(table_arrays(res.table).t) == res.counts["valid_samples"]
    # the clock file keeps each session's own map, for the t_us of its lines
    doc = json.loads(write_clock_json(res, tmp_path / "c.json").read_text())
    assert [s["reset_line"] for s in doc["board_sessions"]] == [None, reset["line"]]
    second = doc["board_sessions"][1]
    assert second["offset_s"] == pytest.approx(res.sessions[1].clock.offset)
    assert read_clock_json(tmp_path / "c.json").offset == pytest.approx(res.clock.offset)


def test_a_session_too_short_to_align_is_left_out_and_named(one_segment, tmp_path):
    take = _copy(one_segment, tmp_path)
    reset = insert_reset(take / "serial.log", 0.9)  # the last 2.6 s, 1.1 s after the boot
    with pytest.warns(
        HallnbWarning,
        match=rf"serial.log: board reset at line {reset['line']}: "
        r"the 1\.\d s of sensor lines of this board session \(\d+ samples\) are "
        r"too short to align on their own \(at least 10 s\) and are left out",
    ):
        res = process_take(take)
    assert res.sessions[1].clock is None
    assert res.counts["samples_left_out"] == res.sessions[1].rows.size > 0
    assert "board_session" in res.table and set(res.table["board_session"]) == {0}
    assert np.all(_label_rms(res, read_truth(take), reset["seq_shift"])[0] < LABEL_RMS_TOL)


def test_a_take_of_short_sessions_only_is_refused_with_the_reset_line(one_segment, tmp_path):
    take = _copy(one_segment, tmp_path)
    lines = (take / "serial.log").read_bytes().split(b"\r\n")
    data = [i for i, ln in enumerate(lines) if ln.startswith(b"$")]
    (take / "serial.log").write_bytes(b"\r\n".join(lines[: data[0] + 1500]))  # 16.7 s
    reset = insert_reset(take / "serial.log", 0.5)
    with (
        pytest.warns(HallnbWarning),
        pytest.raises(
            InputError,
            match=rf"serial.log: board reset at line {reset['line']}: no board session "
            r"is long enough to align on its own \(at least 10 s; got \d",
        ),
    ):
        process_take(take)
    with pytest.raises(InputError, match=r"board reset at line \d+: the board's clock restarted"):
        process_take(take, clock=ClockMap(0.0, 0.0))


# ------------------------------------------------------------------------ sensor errors
def test_a_capture_whose_every_line_reports_a_sensor_error_is_refused(one_segment, tmp_path):
    take = _copy(one_segment, tmp_path)
    with_error_bit(take / "serial.log")
    with pytest.raises(
        InputError,
        match=r"serial.log: every one of its \d+ data lines reports "
        r"a sensor error \(the ERROR bit 0x10",
    ):
        process_take(take)


def test_a_table_without_valid_rows_reads_as_empty_arrays():
    from hallnb.data.takes import training_table

    n = 5
    tab = training_table(
        np.arange(n, dtype=float),
        np.ones((n, 1, 3)),
        np.zeros((n, 1, 3)),
        sensor_status=np.full((n, 1), 0x32),  # every sample with the ERROR bit
    )
    arr = table_arrays(tab)
    assert arr.t.shape == (0,) and arr.q.shape == (0, 1, 3)
    assert arr.label_flagged is None or arr.label_flagged.shape == (0,)
    tab["label_status"] = np.zeros(n, np.int8)
    assert table_arrays(tab).label_flagged.shape == (0,)


# ------------------------------------------------------------------------ units and scales
def _relabel_units(take, unit):
    text = (take / "motive.csv").read_text()
    (take / "motive.csv").write_text(
        text.replace("Length Units,Millimeters", f"Length Units,{unit}", 1)
    )


@pytest.mark.parametrize("unit", ["Meters", "Centimeters"])
def test_length_units_that_do_not_fit_the_rod_are_refused_with_the_likely_unit(
    one_segment, tmp_path, unit
):
    take = _copy(one_segment, tmp_path)
    _relabel_units(take, unit)
    factor = {"Meters": "1.0[0-9]e\\+03", "Centimeters": "10.[0-9]"}[unit]
    with pytest.raises(
        InputError,
        match=rf"motive.csv: at rest the Tip body sits [0-9.]+ m from "
        rf"the Base body, {factor} times the rod's length .*Length Units are {unit},"
        r" but in Millimeters the factor would be 1.0\d: the file is probably in "
        r"Millimeters",
    ):
        process_take(take)


def test_a_rod_length_that_does_not_fit_the_mocap_is_refused(short_one_segment, tmp_path):
    take = _copy(short_one_segment, tmp_path)
    man = json.loads((take / "manipulator.json").read_text())
    man.update(lengths_m=[0.5], sensor_s_m=[0.25])  # the 50 mm rod written as 0.5 m
    (take / "manipulator.json").write_text(json.dumps(man))
    with pytest.raises(
        InputError,
        match=r"0\.10\d times the rod's length \(manipulator.json "
        r"lengths_m: 0.5 m;.* \(or lengths_m in manipulator.json are wrong\)",
    ):
        process_take(take)
    man.update(lengths_m=[0.12], sensor_s_m=[0.06])  # 2.4 times too long: a warning
    (take / "manipulator.json").write_text(json.dumps(man))
    with pytest.warns(HallnbWarning, match=r"0\.4\d+ times the rod's length .*check lengths_m"):
        process_take(take)


def test_marker_takes_in_the_wrong_units_are_refused(three_segments, tmp_path):
    take = _copy(three_segments, tmp_path)
    _relabel_units(take, "Meters")
    with pytest.raises(
        InputError,
        match=r"motive.csv: at rest the markers sit 1e\+03 times as far"
        r" apart as manipulator.json places them .*the file is probably in "
        r"Millimeters",
    ):
        process_take(take)


# ------------------------------------------------------------------------ mismatched files
def test_the_files_of_two_short_takes_are_refused_though_the_field_fits_their_strains(tmp_path):
    # two 20 s takes of one device: the serial.log of one beside the motive.csv of the
    # other fits a cubic field model to 0.997 (above the correlation's warning, 0.98), but
    # the relation does not carry over from two thirds of the take to the third
    a = simulate(1, "train", 20.0, 3, 0, tmp_path / "a")
    b = simulate(1, "train", 20.0, 4, 0, tmp_path / "b")
    mixed = tmp_path / "mixed"
    mixed.mkdir()
    for name in ("manipulator.json", "motive.csv"):
        shutil.copy(b / name, mixed / name)
    shutil.copy(a / "serial.log", mixed / "serial.log")
    with pytest.raises(
        InputError,
        match=r"mixed/serial.log and .*mixed/motive.csv: an affine model of the field in the "
        r"tracked strains, fitted on two thirds of the take, leaves \d{3,}% of the field's "
        r"variance in the other third unexplained \(expected at most 50%.*same take\?",
    ):
        process_take(mixed)
    with pytest.warns(HallnbWarning, match=r"other third unexplained.*Processed anyway"):
        forced = process_take(mixed, force=True)
    assert forced.clock.correlation > 0.98 and forced.clock.holdout_misfit > 1.0
    with warnings.catch_warnings():  # the take's own files: not a word
        warnings.simplefilter("error", HallnbWarning)
        right = process_take(a)
    assert right.clock.holdout_misfit < 0.05
