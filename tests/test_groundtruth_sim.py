"""Ground truth on the simulator's takes: process_take end to end against the truth."""

import shutil

import numpy as np
import pytest

from hallnb import groundtruth as gt
from hallnb import groundtruth_eval as ge
from hallnb.errors import HallnbWarning, InputError
from hallnb.manipulator import Manipulator
from hallnb.sim import load_truth, simulate


@pytest.fixture(scope="module")
def take1(tmp_path_factory):
    folder = tmp_path_factory.mktemp("sim1") / "take"
    simulate(1, "train", 20.0, 3, 0, folder, progress=False)
    return folder


@pytest.fixture(scope="module")
def take3(tmp_path_factory):
    folder = tmp_path_factory.mktemp("sim3") / "take"
    simulate(3, "train", 12.0, 4, 0, folder, progress=False)
    return folder


@pytest.fixture(scope="module")
def processed1(take1):
    return gt.process_take(take1, take1.parent / "t.parquet")


def test_one_segment_end_to_end(take1, processed1):
    res = processed1
    truth = load_truth(take1)
    tab = res.table
    assert (take1.parent / "t.parquet").exists()
    assert len(tab) == res.counts["sensor_samples"] and res.counts["valid_samples"] > 0.8 * len(tab)
    # every table row is a sample the board took
    assert np.all(ge.truth_rows(tab, truth) >= 0)
    # the clock map: a few ms (the drift is not fitted on a short take: <= 20 s x 150 ppm)
    err = ge.clock_error(res.clock, truth)
    assert err["error_max_ms"] < 5.0, err
    # eq. (6) on the noisy rigid bodies against the truth: body noise and calibration
    cmp = ge.truth_comparison(res, truth)
    assert np.all(cmp["rms_vs_pcas"] < 0.5), cmp
    assert np.all(cmp["max_abs_vs_pcas"] < 2.0), cmp


def test_clock_map_is_needed(take1, processed1):
    # a clock map 20 ms off (what the activity correlation alone gave) makes the table
    # measurably worse: the check above can fail
    truth = load_truth(take1)
    c = processed1.clock
    off = gt.process_take(take1, clock=gt.ClockMap(c.offset + 0.05, c.drift))
    rms_good = ge.truth_comparison(processed1, truth)["rms_vs_pcas"].to_numpy()
    rms_off = ge.truth_comparison(off, truth)["rms_vs_pcas"].to_numpy()
    assert np.all(rms_off > 1.2 * rms_good)


def test_reference_pose_detection():
    rng = np.random.default_rng(0)
    x = 1e-4 * rng.standard_normal((300, 2, 3))
    x[120:] += np.linspace(0, 0.02, 180)[:, None, None]  # moves from frame 120
    k = gt.reference_frames(x)
    assert 110 <= k <= 125
    assert gt.reference_frames(x, max_frames=50) == 50


def test_no_interpolation_across_occlusion(take1, processed1, tmp_path):
    # blank the Tip body in frames 600-629 of a copy of the take (as Motive leaves an
    # occluded body) and check that no sample between those frames gets a strain
    import shutil

    folder = tmp_path / "take"
    shutil.copytree(take1, folder)
    lines = (folder / "motive.csv").read_bytes().split(b"\r\n")
    head = 7  # header rows before the first frame
    for f in range(600, 630):
        cells = lines[head + f].split(b",")
        cells[2 + 8 : 2 + 16] = [b""] * 8  # Base x 8, then Tip x 8
        lines[head + f] = b",".join(cells)
    (folder / "motive.csv").write_bytes(b"\r\n".join(lines))
    res = gt.process_take(folder, clock=processed1.clock)
    tq = res.clock.to_mocap(res.table["t"].to_numpy())
    in_gap = (tq > 5.99) & (tq < 6.30)
    assert in_gap.sum() >= 25
    assert not res.table["truth_ok"].to_numpy()[in_gap].any()
    near = (tq > 5.5) & (tq < 5.98) | (tq > 6.31) & (tq < 6.8)
    assert res.table["truth_ok"].to_numpy()[near].mean() > 0.9


def test_three_segments_end_to_end(take3):
    res = gt.process_take(take3)
    truth = load_truth(take3)
    assert res.fit is not None and res.counts["fit_frames"] == res.counts["mocap_frames"]
    # a 12 s take: 3 s straight rest, then motion; the capture starts 1-3 s before the
    # mocap, so some samples have no truth
    assert res.counts["valid_samples"] > 0.7 * res.counts["sensor_samples"]
    err = ge.clock_error(res.clock, truth)
    assert err["error_max_ms"] < 30.0, err
    cmp = ge.truth_comparison(res, truth)
    # every segment, the distal one included (three markers of the default layout sit on
    # it): PCAS model error and marker noise, a few rad/m (docs/groundtruth.md)
    assert np.all(cmp["mean_abs_vs_pcas"] < 2.5), cmp
    assert np.all(cmp["max_abs_vs_pcas"] < 40.0), cmp
    # no fitted strain beyond the manipulator's bound
    man = Manipulator.load(take3 / "manipulator.json")
    q = ge.table_arrays(res.table)
    assert np.nanmax(np.abs(q) / man.strain_bound) < 1.0
    res_m = ge.marker_residuals(res.fit)
    assert len(res_m) == 5 and np.all(res_m["mean_mm"] < 2.0)


def test_error_budget_splits_model_error_from_noise(take3):
    res = gt.process_take(take3)
    truth = load_truth(take3)
    bud = ge.error_budget(res, truth, take3)
    assert len(bud) == 9 and set(bud["segment"]) == {1, 2, 3}
    # the noiseless markers through the same fit leave only the model error; the marker
    # noise alone, in the frames that stay in the same minimum, is at the bound (the fit
    # is efficient), and the parts add up to about the total
    assert np.all(bud["model_rms"] > 0) and np.all(bud["base_rms"] > 0)
    # the residual's curvature moves the bound, by a few to tens of percent
    assert np.all(np.abs(bud["sandwich_rms"] / bud["crb_rms"] - 1) < 0.5)
    ratio = bud["noise_rms_same_basin"] / bud["sandwich_rms"]
    assert np.all((ratio > 0.7) & (ratio < 1.5)), ratio
    assert bud["other_basin"].iloc[0] < 0.1 * bud["frames"].iloc[0]
    quad = np.sqrt(bud["model_rms"] ** 2 + bud["base_rms"] ** 2 + bud["noise_rms"] ** 2)
    assert np.all(bud["total_rms"] < 1.5 * quad) and np.all(bud["total_rms"] > 0.5 * quad)


def test_reference_pose_detection_with_realistic_marker_noise():
    # five markers with 0.3 mm noise per coordinate, held for 300 frames (3 s at 100 Hz):
    # the held pose must be found whole, not cut short by the noise
    rng = np.random.default_rng(1)
    x = 3e-4 * rng.standard_normal((600, 5, 3))
    x[300:] += np.linspace(0, 0.03, 300)[:, None, None]
    k = gt.reference_frames(x)
    assert 280 <= k <= 305


def _without_length_units(take_dir, tmp_path):
    """A copy of a take folder whose motive.csv has no Length Units key."""
    import shutil

    copy = tmp_path / "no_units"
    shutil.copytree(take_dir, copy)
    raw = (copy / "motive.csv").read_bytes()
    first, rest = raw.split(b"\r\n", 1)
    assert b"Length Units,Millimeters," in first
    first = first.replace(b"Length Units,Millimeters,", b"")
    (copy / "motive.csv").write_bytes(first + b"\r\n" + rest)
    return copy


def test_length_units_reach_process_take_and_error_budget(take3, tmp_path):
    from hallnb.errors import MocapFormatError

    copy = _without_length_units(take3, tmp_path)
    no_key = r"motive.csv: line 1: no 'Length Units'.*length_units="
    with pytest.raises(MocapFormatError, match=no_key):
        gt.process_take(copy)
    res = gt.process_take(take3)
    got = gt.process_take(copy, length_units="Millimeters")
    assert got.table.equals(res.table)
    truth = load_truth(take3)
    with pytest.raises(MocapFormatError, match="Length Units"):
        ge.error_budget(res, truth, copy)
    bud = ge.error_budget(res, truth, copy, length_units="Millimeters")
    assert bud.equals(ge.error_budget(res, truth, take3))


def test_serial_log_of_another_take_is_refused(tmp_path):
    # two 30 s takes of the same rig, different seeds: the serial.log of one beside the
    # motive.csv of the other gave a plausible clock map and a full table, without a word
    a = simulate(1, "train", 30.0, 1, 0, tmp_path / "a", progress=False)
    b = simulate(1, "train", 30.0, 2, 0, tmp_path / "b", progress=False)
    mixed = tmp_path / "mixed"
    mixed.mkdir()
    for name in ("manipulator.json", "motive.csv"):
        shutil.copy(a / name, mixed / name)
    shutil.copy(b / "serial.log", mixed / "serial.log")
    right = gt.process_take(a)  # no warning (warnings are errors here)
    assert right.clock.correlation > gt.WARN_CLOCK_CORRELATION
    pattern = r"mixed/serial.log and .*mixed/motive.csv: .*got 0\.\d{3}\).*force=True"
    with pytest.raises(InputError, match=pattern):
        gt.process_take(mixed)
    with pytest.warns(HallnbWarning, match=r"got 0\.\d{3}\).*Processed anyway"):
        forced = gt.process_take(mixed, force=True)
    assert forced.clock.correlation < gt.MIN_CLOCK_CORRELATION < right.clock.correlation
    # a lower threshold of one's own: only the warning below 0.98
    with pytest.warns(HallnbWarning, match=r"less well than usual"):
        gt.process_take(mixed, min_correlation=0.5)
    with pytest.raises(InputError, match=r"min_correlation: expected a number in \[-1, 1\]"):
        gt.process_take(a, min_correlation=2)
