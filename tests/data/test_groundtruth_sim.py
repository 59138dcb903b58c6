"""Ground truth on the simulator's takes: process_take end to end against the truth."""

import shutil

import numpy as np
import pytest

from hallnb import data as gt
from hallnb.data.baseframe import BASE_MAX_CONDITION, reference_frames
from hallnb.data.sessions import MIN_CLOCK_CORRELATION, WARN_CLOCK_CORRELATION
from hallnb.data.tables import table_strains
from hallnb.errors import HallnbWarning, InputError
from hallnb.evaluation import groundtruth as truth_03
from hallnb.evaluation.truth import truth_rows
from hallnb.kernels.manipulator import Manipulator
from hallnb.rig.sim import read_truth, simulate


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


@pytest.fixture(scope="module")
def processed3(take3):
    return gt.process_take(take3)


@pytest.fixture(scope="module")
def budget3(take3, processed3):
    return truth_03.error_budget(processed3, read_truth(take3), take3)


@pytest.mark.slow
def test_one_segment_end_to_end(take1, processed1):
    res = processed1
    truth = read_truth(take1)
    tab = res.table
    assert (take1.parent / "t.parquet").exists()
    assert len(tab) == res.counts["sensor_samples"] and res.counts["valid_samples"] > 0.8 * len(tab)
    # every table row is a sample the board took
    assert np.all(truth_rows(truth, tab["t"].to_numpy(float)) >= 0)
    # the clock map: a few ms (the drift is not fitted on a short take: <= 20 s x 150 ppm)
    err = truth_03.clock_error(res.clock, truth)
    assert err["error_max_ms"] < 5.0, err
    # eq. (6) on the noisy rigid bodies against the truth: body noise and base frame
    cmp = truth_03.truth_comparison(res, truth)
    assert np.all(cmp["rms_vs_pcas"] < 0.5), cmp
    assert np.all(cmp["max_abs_vs_pcas"] < 2.0), cmp


@pytest.mark.slow
def test_clock_map_is_needed(take1, processed1):
    # a clock map 20 ms off (what the activity correlation alone gave) makes the table
    # measurably worse: the check above can fail
    truth = read_truth(take1)
    c = processed1.clock
    off = gt.process_take(take1, clock=gt.ClockMap(c.offset + 0.05, c.drift))
    rms_good = truth_03.truth_comparison(processed1, truth)["rms_vs_pcas"].to_numpy()
    rms_off = truth_03.truth_comparison(off, truth)["rms_vs_pcas"].to_numpy()
    assert np.all(rms_off > 1.2 * rms_good)


def test_reference_pose_detection():
    rng = np.random.default_rng(0)
    x = 1e-4 * rng.standard_normal((300, 2, 3))
    x[120:] += np.linspace(0, 0.02, 180)[:, None, None]  # moves from frame 120
    k = reference_frames(x)
    assert 110 <= k <= 125
    assert reference_frames(x, max_frames=50) == 50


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
    # the export's first frame is not 0 (the mocap clock is Motive's: Frame / 100 Hz)
    t0 = int(lines[head].split(b",")[0]) / 100.0
    assert t0 > 0
    tq = res.clock.to_mocap(res.table["t"].to_numpy()) - t0
    in_gap = (tq > 5.99) & (tq < 6.30)
    assert in_gap.sum() >= 25
    assert not res.table["truth_ok"].to_numpy()[in_gap].any()
    near = (tq > 5.5) & (tq < 5.98) | (tq > 6.31) & (tq < 6.8)
    assert res.table["truth_ok"].to_numpy()[near].mean() > 0.9


@pytest.mark.slow
def test_three_segments_end_to_end(take3, processed3):
    res = processed3
    truth = read_truth(take3)
    assert res.fit is not None and res.counts["fit_frames"] == res.counts["mocap_frames"]
    # a 12 s take: 3 s straight rest, then motion; the capture starts 1-3 s before the
    # mocap, so some samples have no truth
    assert res.counts["valid_samples"] > 0.7 * res.counts["sensor_samples"]
    err = truth_03.clock_error(res.clock, truth)
    assert err["error_max_ms"] < 30.0, err
    cmp = truth_03.truth_comparison(res, truth)
    # every segment, the distal one included (three markers of the default layout sit on
    # it): PCAS model error and marker noise, a few rad/m (docs/groundtruth.md)
    assert np.all(cmp["mean_abs_vs_pcas"] < 2.5), cmp
    assert np.all(cmp["max_abs_vs_pcas"] < 40.0), cmp
    # no fitted strain beyond the manipulator's bound
    man = Manipulator.load(take3 / "manipulator.json")
    q = table_strains(res.table)
    assert np.nanmax(np.abs(q) / man.strain_bound) < 1.0
    # every marker within a mm or two of the fitted PCAS model, on every fitted frame
    r = 1e3 * np.asarray(res.fit.residual)
    assert r.shape == (res.counts["mocap_frames"], 5)
    assert np.all(np.nanmean(r, axis=0) < 2.0) and np.all(np.isfinite(r).mean(axis=0) > 0.8)


@pytest.mark.slow
def test_error_budget_splits_model_error_from_noise(budget3):
    bud = budget3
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
    k = reference_frames(x)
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


@pytest.mark.slow
def test_length_units_reach_process_take_and_error_budget(take3, processed3, budget3, tmp_path):
    from hallnb.errors import MocapFormatError

    copy = _without_length_units(take3, tmp_path)
    no_key = r"motive.csv: line 1: no 'Length Units'.*length_units="
    with pytest.raises(MocapFormatError, match=no_key):
        gt.process_take(copy)
    res = processed3
    got = gt.process_take(copy, length_units="Millimeters")
    assert got.table.equals(res.table)
    truth = read_truth(take3)
    with pytest.raises(MocapFormatError, match="Length Units"):
        truth_03.error_budget(res, truth, copy)
    bud = truth_03.error_budget(res, truth, copy, length_units="Millimeters")
    assert bud.equals(budget3)


@pytest.mark.slow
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
    assert right.clock.correlation > WARN_CLOCK_CORRELATION
    pattern = r"mixed/serial.log and .*mixed/motive.csv: .*got 0\.\d{3}\).*force=True"
    with pytest.raises(InputError, match=pattern):
        gt.process_take(mixed)
    with pytest.warns(HallnbWarning, match=r"got 0\.\d{3}\).*Processed anyway"):
        forced = gt.process_take(mixed, force=True)
    assert forced.clock.correlation < MIN_CLOCK_CORRELATION < right.clock.correlation
    # thresholds of one's own: only the warnings (below 0.98, above 30 %)
    with pytest.warns(HallnbWarning, match=r"less well than usual.*other third unexplained"):
        gt.process_take(mixed, min_correlation=0.5, max_holdout_misfit=100.0)
    with pytest.raises(InputError, match=r"max_holdout_misfit: expected a number >= 0"):
        gt.process_take(a, max_holdout_misfit=-1)
    with pytest.raises(InputError, match=r"min_correlation: expected a number in \[-1, 1\]"):
        gt.process_take(a, min_correlation=2)


# ------------------------------------------------------------------ rigid-body offsets
def _pose(rotvec_deg, pivot_mm):
    from scipy.spatial.transform import Rotation

    g = np.eye(4)
    g[:3, :3] = Rotation.from_rotvec(np.deg2rad(rotvec_deg)).as_matrix()
    g[:3, 3] = np.asarray(pivot_mm, dtype=float) * 1e-3
    return g


def _offset_take(folder, device_seed, base, tip, seconds=20.0, program="train", **over):
    """A one-segment take whose Base and Tip bodies sit at ``base`` and ``tip`` (body
    poses in the rod's base and tip frames)."""
    import dataclasses

    from hallnb.rig.sim import make_device, simulate_take, write_take

    dev = make_device(1, device_seed, **over)
    dev = dataclasses.replace(dev, base_body_offset=base, tip_body_offset=tip)
    return write_take(simulate_take(dev, program, seconds, device_seed), folder)


#: A PCAS rod (no strain profile along the segment): no model error biases the offsets
NO_MODEL_ERROR = {
    "profile_slope_bending": 0.0,
    "profile_slope_torsion": 0.0,
    "profile_coef_std": 0.0,
}


@pytest.mark.parametrize(
    "device_seed, base_pivot, tip_rot, tip_pivot",
    [
        (1, (10, 0, 0), (0, 0, 30), (0, 10, 0)),
        (2, (-3, 6, -7), (17, -17, 17), (-7, 0, 7)),
        (3, (0, -10, 0), (-25, 10, 0), (5, 5, -5)),
    ],
)
@pytest.mark.slow
def test_body_offsets_are_recovered(tmp_path, device_seed, base_pivot, tip_rot, tip_pivot):
    from scipy.spatial.transform import Rotation

    base, tip = _pose((0, 0, 0), base_pivot), _pose(tip_rot, tip_pivot)
    assert np.rad2deg(Rotation.from_matrix(tip[:3, :3]).magnitude()) <= 30.0 + 1e-9
    folder = _offset_take(tmp_path / "take", device_seed, base, tip, **NO_MODEL_ERROR)
    cal = gt.process_take(folder).base_frame  # no warning: well determined
    assert cal.method == "bodies" and not cal.poorly_determined
    assert cal.offset_source == {"Base": "estimated", "Tip": "estimated"}
    # the Base body's axes are the clamp's: not estimated
    assert np.array_equal(cal.body_offsets["Base"][:3, :3], np.eye(3))
    assert np.all(np.isnan(cal.offset_std["Base"][:3]))
    # the stated uncertainty is what the body noise allows: the Tip rotation at most
    # that of the mean of the 200 reference frames (Tip 0.15 mm / 2 / 12 mm, Base
    # 0.15 mm / 2 / 25 mm rad per frame and axis); pivots a few hundredths of a mm
    sd_rot_ref = np.rad2deg(np.hypot(0.15 / 2 / 12, 0.15 / 2 / 25)) / np.sqrt(200)
    sd = cal.offset_std
    assert np.all(sd["Tip"][:3] < 1.2 * sd_rot_ref), sd
    assert np.all(sd["Tip"][3:] < 0.05) and np.all(sd["Base"][3:] < 0.05), sd
    # and the estimates are within 4 of their standard deviations of the truth
    dR = cal.body_offsets["Tip"][:3, :3] @ tip[:3, :3].T
    err_rot = np.rad2deg(Rotation.from_matrix(dR).as_rotvec())
    assert np.all(np.abs(err_rot) < 4 * sd["Tip"][:3]), (err_rot, sd["Tip"])
    for name, g in (("Base", base), ("Tip", tip)):
        err_mm = 1e3 * (cal.body_offsets[name][:3, 3] - g[:3, 3])
        assert np.all(np.abs(err_mm) < 4 * sd[name][3:] + 0.01), (name, err_mm, sd[name])


@pytest.mark.slow
def test_offset_bodies_give_the_ground_truth_of_perfectly_placed_ones(tmp_path):
    # the same device, motion and noise, with the bodies placed perfectly and with the
    # Tip body turned by 30 deg and both pivots 8-10 mm off (what Motive gives on a real
    # rig): putting the whole mismatch on the Base side rotated every bending strain by
    # the Tip body's turn (several rad/m); now both sit at the noise floor
    perfect = _offset_take(tmp_path / "perfect", 5, np.eye(4), np.eye(4))
    offset = _offset_take(
        tmp_path / "offset", 5, _pose((0, 0, 0), (6, -6, 5)), _pose((10, -20, 20), (-8, 4, 4))
    )
    rms = {}
    for name, folder in (("perfect", perfect), ("offset", offset)):
        res = gt.process_take(folder)
        rms[name] = truth_03.truth_comparison(res, read_truth(folder))["rms_vs_pcas"].to_numpy()
    assert np.all(rms["perfect"] < 0.2), rms  # the noise floor of this rig (rad/m)
    assert np.all(rms["offset"] < 1.05 * rms["perfect"] + 0.005), rms


@pytest.mark.slow
def test_given_body_offsets_are_used_instead_of_the_estimate(tmp_path):
    base, tip = _pose((0, 0, 0), (4, 0, -3)), _pose((0, 20, 0), (0, 5, 0))
    folder = _offset_take(tmp_path / "take", 6, base, tip, seconds=15.0)
    estimated = gt.process_take(folder)
    man = Manipulator.load(folder / "manipulator.json")
    assert man.rigid_bodies == ()  # the simulator never writes the true offsets there
    # a measured Tip offset (here 3 deg off the truth, so that its use shows)
    from hallnb.kernels.placement import BodyOffset

    wrong_tip = _pose((0, 20, 3), (0, 5, 0))
    given = Manipulator(
        man.lengths,
        man.sensor_s,
        name=man.name,
        rigid_bodies={"Tip": BodyOffset.from_matrix(wrong_tip)},
    )
    given.save(folder / "manipulator.json")
    res = gt.process_take(folder, clock=estimated.clock)
    cal = res.base_frame
    assert cal.offset_source == {"Base": "estimated", "Tip": "given"}
    assert np.allclose(cal.body_offsets["Tip"], wrong_tip)
    assert np.allclose(cal.tip_to_rod_tip, np.linalg.inv(wrong_tip))
    assert np.all(np.isnan(cal.offset_std["Tip"]))
    # the 3 deg turn about z now sits on the Base side: its rotation is estimated too
    assert np.all(np.isfinite(cal.offset_std["Base"]))
    q_est = table_strains(estimated.table)
    q_given = table_strains(res.table)
    ok = np.all(np.isfinite(q_est) & np.isfinite(q_given), axis=(1, 2))
    assert np.sqrt(np.mean((q_est[ok] - q_given[ok]) ** 2)) > 0.1
    # both given: nothing is estimated, the strains follow them
    both = Manipulator(
        man.lengths,
        man.sensor_s,
        name=man.name,
        rigid_bodies={"Base": BodyOffset.from_matrix(base), "Tip": BodyOffset.from_matrix(tip)},
    )
    both.save(folder / "manipulator.json")
    res2 = gt.process_take(folder, clock=estimated.clock)
    assert res2.base_frame.offset_source == {"Base": "given", "Tip": "given"}
    assert np.allclose(res2.base_frame.base_to_rod, np.linalg.inv(base))
    assert np.isnan(res2.base_frame.condition)
    rms = truth_03.truth_comparison(res2, read_truth(folder))["rms_vs_pcas"].to_numpy()
    assert np.all(rms < 0.2), rms


def test_poorly_determined_base_frame_warns(tmp_path, processed1):
    # a take without deformation (the rod only turned with its clamp) shows nothing of
    # the pivots; a normal training take is well determined (processed1 gave no warning)
    cal = processed1.base_frame
    assert not cal.poorly_determined and cal.condition < BASE_MAX_CONDITION
    folder = simulate(1, "rotate", 12.0, 1, 0, tmp_path / "still", progress=False)
    with pytest.warns(
        HallnbWarning, match=r"still/motive.csv: the rigid bodies' offsets .*poorly determined"
    ):
        res = gt.process_take(folder, clock=gt.ClockMap(0.0, 0.0))
    assert res.base_frame.poorly_determined


def test_exports_start_at_a_nonzero_frame(take1, processed1):
    import json

    from hallnb.data.mocap import read_motive

    meta = json.loads((take1 / "take.json").read_text())
    mo = read_motive(take1 / "motive.csv")
    first = meta["mocap_first_frame"]
    assert first > 0 and mo.frame[0] == first and np.all(np.diff(mo.frame) == 1)
    assert mo.time[0] == pytest.approx(first / 100.0)
    truth = read_truth(take1)
    assert truth["mocap_t"][0] == pytest.approx(first / 100.0)
    # the clock map lands on the true one (a few ms, as from frame 0)
    assert truth_03.clock_error(processed1.clock, truth)["error_max_ms"] < 5.0


@pytest.mark.slow
def test_three_segments_base_body_turned_or_given(take3, processed3, tmp_path):
    # the markers fix the whole base frame (Kabsch): the Base body's axes may be anywhere
    # (the simulator turns the three-segment rod's Base body by up to 30 deg); a Base
    # offset given in manipulator.json is used instead
    from scipy.spatial.transform import Rotation

    from hallnb.kernels.placement import BodyOffset

    truth = read_truth(take3)
    true_off = truth["base_body_offset"]
    turn = np.rad2deg(Rotation.from_matrix(true_off[:3, :3]).magnitude())
    assert turn > 5.0, turn
    res = processed3
    cal = res.base_frame
    assert cal.offset_source == {"Base": "markers"}
    err = Rotation.from_matrix(cal.body_offsets["Base"][:3, :3] @ true_off[:3, :3].T)
    assert np.rad2deg(err.magnitude()) < 0.5
    folder = tmp_path / "given"
    shutil.copytree(take3, folder)
    man = Manipulator.load(folder / "manipulator.json")
    given = Manipulator(
        man.lengths,
        man.sensor_s,
        man.markers,
        tip_body=None,
        name=man.name,
        rigid_bodies={"Base": BodyOffset.from_matrix(true_off)},
    )
    given.save(folder / "manipulator.json")
    res2 = gt.process_take(folder, clock=res.clock)
    assert res2.base_frame.offset_source == {"Base": "given"}
    assert np.allclose(res2.base_frame.base_to_rod, np.linalg.inv(true_off))
    # the true offset fits the straight-pose markers about as well as Kabsch does
    assert res2.base_frame.residual_m < 2 * cal.residual_m + 2e-4
    cmp = truth_03.truth_comparison(res2, truth)
    assert np.all(cmp["mean_abs_vs_pcas"] < 2.5), cmp
