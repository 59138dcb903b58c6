"""The clock map of a rig's takes: the board's drift from its longest take, clock.json.

The rigs are data folders processed as notebook 03 does (hallnb.face.pipeline.process_rig:
hallnb.data.takes.process_rig_takes, the longest take first)."""

import json

import numpy as np
import pandas as pd
import pytest

from hallnb import data as gt
from hallnb.data.clock import DRIFT_FITTED, DRIFT_GIVEN, DRIFT_NONE
from hallnb.data.folder import find_rigs
from hallnb.errors import InputError
from hallnb.evaluation import groundtruth as truth_03
from hallnb.face import pipeline
from hallnb.rig.board.capture import read_capture
from hallnb.rig.sim import read_truth
from tests.conftest import CLOSE, ROUND_OFF
from tests.rigs import make_rig

#: what a clock map must meet on a short take (ms, mean and max over the take)
pytestmark = pytest.mark.slow  # every test here shares the processed rigs (minutes)

CLOCK_TOL_MS = 2.0
#: board micros() when the sketch starts: a board that had been running for 70 minutes
#: (the raw offset reads about -4.2e3 s); it wraps 95 s later
MICROS_AT_START = 4_200_000_000
LONG_S = 180.0  # the rig's longest take (a 300 s one takes 17 s to process)


@pytest.fixture(scope="module")
def rigs(tmp_path_factory):
    """Per board drift (+-100 ppm): a simulated rig of one one-segment device with a 180 s
    training take and 60 s and 120 s test takes, processed by notebook 03's step.

    Per drift: ``(folders, done, clock_dir, rig, out)``; ``folders`` maps ``long``, ``60``
    and ``120`` to the take folders, ``done`` is :func:`pipeline.process_rig`'s."""
    out = {}
    for ppm in (100.0, -100.0):
        root = tmp_path_factory.mktemp(f"rig{ppm:+.0f}")
        takes = {
            "train-180": ("train", "train", LONG_S, 1),
            "twist-60": ("test", "twist-circle", 60.0, 2),
            "twist-120": ("test", "twist-circle", 120.0, 3),
        }
        folder = make_rig(root / "data", "rig", 1, takes, simulated=True,
                          clock_drift_ppm=ppm, micros_at_start=MICROS_AT_START)  # fmt: skip
        rig = find_rigs(folder)[0]
        done = pipeline.process_rig(rig, root / "out")
        folders = {
            "long": folder / "train" / "train-180",
            "60": folder / "test" / "twist-60",
            "120": folder / "test" / "twist-120",
        }
        clock_dir = pipeline.rig_outputs(rig, root / "out").clock
        out[ppm] = (folders, done, clock_dir, rig, root / "out")
    return out


@pytest.mark.parametrize("ppm", [100.0, -100.0])
def test_short_takes_use_the_drift_of_the_longest(rigs, ppm):
    folders, done, *_ = rigs[ppm]
    assert list(done) == ["train-180", "twist-120", "twist-60"]  # the rig's takes, in order
    long = done["train-180"].clock
    assert long.drift_source == DRIFT_FITTED
    assert long.drift_ppm == pytest.approx(-ppm, abs=3.0)  # the board runs fast: map drift < 0
    for key, name in (("60", "twist-60"), ("120", "twist-120")):
        res = done[name]
        err = truth_03.clock_error(res.clock, read_truth(folders[key]))
        assert res.clock.drift_source == "from take train-180", (name, res.clock)
        assert res.clock.drift == pytest.approx(long.drift, rel=ROUND_OFF)
        assert err["error_mean_ms"] < CLOCK_TOL_MS and err["error_max_ms"] < CLOCK_TOL_MS, err
        assert res.counts["process_s"] > 0


@pytest.mark.parametrize("ppm", [100.0, -100.0])
def test_without_the_prior_a_short_take_is_worse(rigs, ppm):
    # 60 s: too short to fit its own drift (drift 0): ~3.5 ms max at 100 ppm
    folders, done, *_ = rigs[ppm]
    truth = read_truth(folders["60"])
    alone = gt.process_take(folders["60"])
    assert alone.clock.drift_source == DRIFT_NONE and alone.clock.drift == 0.0
    e_alone = truth_03.clock_error(alone.clock, truth)
    e_prior = truth_03.clock_error(done["twist-60"].clock, truth)
    assert e_alone["error_max_ms"] > CLOCK_TOL_MS > e_prior["error_max_ms"], (e_alone, e_prior)
    assert e_alone["error_mean_ms"] > 1.5 * e_prior["error_mean_ms"]
    # 120 s: the simulator's take fits its own drift (within 3 standard errors of the prior,
    # so the prior is kept); where the drift is not fitted (as on the rig) it is ~6 ms off
    truth = read_truth(folders["120"])
    unfitted = gt.process_take(folders["120"], clock_options={"fit_drift": False})
    e_unfit = truth_03.clock_error(unfitted.clock, truth)
    e_prior = truth_03.clock_error(done["twist-120"].clock, truth)
    assert unfitted.clock.drift_source == DRIFT_NONE
    assert e_unfit["error_max_ms"] > 2 * CLOCK_TOL_MS > 2 * e_prior["error_max_ms"]
    assert e_unfit["error_mean_ms"] > CLOCK_TOL_MS > e_prior["error_mean_ms"]
    # fit_drift=False with the prior: the prior, the offset of this take
    with_prior = gt.process_take(
        folders["120"], clock_options={"fit_drift": False}, drift_ppm=-ppm, drift_from="x"
    )
    assert with_prior.clock.drift_source == "from take x"
    assert truth_03.clock_error(with_prior.clock, truth)["error_max_ms"] < CLOCK_TOL_MS


def test_a_take_whose_own_drift_differs_keeps_it(rigs):
    # a prior of the wrong sign: the 120 s take's own slope is significant and differs
    folders, *_ = rigs[100.0]
    res = gt.process_take(folders["120"], drift_ppm=+100.0, drift_from="another board")
    assert res.clock.drift_source == DRIFT_FITTED
    assert res.clock.drift_ppm == pytest.approx(-100.0, abs=10.0)
    assert np.isfinite(res.clock.drift_se) and res.clock.drift_se > 0
    # a short take cannot tell: it takes the prior
    res60 = gt.process_take(folders["60"], drift_ppm=+100.0)
    assert res60.clock.drift_source == DRIFT_GIVEN
    assert res60.clock.drift_ppm == pytest.approx(100.0, rel=ROUND_OFF)


def test_drift_prior_input_is_checked(rigs):
    folders, *_ = rigs[100.0]
    for bad in ("fast", float("nan"), 2000.0, True):
        with pytest.raises(InputError, match="drift_ppm: expected a number of ppm"):
            gt.process_take(folders["60"], drift_ppm=bad)
    with pytest.raises(InputError, match="distinct names"):
        gt.process_rig_takes([folders["60"], folders["60"]])
    with pytest.raises(InputError, match="drift_ppm"):
        gt.process_rig_takes([folders["60"]], drift_ppm=1.0)


def test_offset_is_reported_at_the_first_sensor_line(rigs):
    # the board had been running 70 minutes: the raw offset is thousands of seconds (4.2e3 s
    # of board time against a Motive export whose first Frame is below 200,000 at 100 Hz);
    # the Motive time of the first sensor line is what a user can check in the CSV
    folders, done, *_ = rigs[-100.0]
    clock = done["twist-60"].clock
    truth = read_truth(folders["60"])
    assert -4300.0 < clock.offset < -2100.0
    first = read_capture(folders["60"] / "serial.log").t_board_s[0]
    assert clock.t_board_first == first
    assert clock.first_line_mocap_s == pytest.approx(float(truth.sensor_t_stamp[0]), abs=2e-3)
    assert abs(clock.first_line_mocap_s - (clock.offset + 4200.03 * (1 + clock.drift))) < 1.0
    text = clock.summary()
    assert f"{clock.first_line_mocap_s:.4f} s" in text and "from take train-180" in text
    assert f"{clock.offset:.1f}" not in text
    err = truth_03.clock_error(clock, truth)
    assert err["first_line_motive_s"] == pytest.approx(err["first_line_motive_true_s"], abs=2e-3)
    assert "offset_s" not in err


def test_clock_json_round_trip(rigs):
    folders, done, clock_dir, *_ = rigs[100.0]
    res = done["twist-60"]
    path = clock_dir / "twist-60.json"  # written by notebook 03's step
    assert path.exists()
    back = gt.read_clock_json(path)
    c = res.clock
    assert (back.offset, back.drift, back.drift_source, back.method) == (
        c.offset,
        c.drift,
        c.drift_source,
        c.method,
    )
    assert back.t_board_first == c.t_board_first and back.window_s == c.window_s
    assert back.correlation == c.correlation and back.residual_s == pytest.approx(c.residual_s)
    np.testing.assert_array_equal(back.lags, c.lags)
    doc = json.loads(path.read_text())
    assert doc["take"] == "twist-60" and doc["drift_source"] == "from take train-180"
    # the first sensor line of serial.log, mapped, is the field (Motive's Frame / rate)
    t0 = read_capture(folders["60"] / "serial.log").t_board_s[0]
    assert doc["first_line_board_s"] == t0
    assert float(back.to_mocap(t0)) == pytest.approx(doc["first_line_motive_s"], abs=CLOSE)
    assert doc["drift_ppm"] == pytest.approx(1e6 * c.drift)
    # a hand-made map of a ProcessedTake gets its first line from the table
    p2 = gt.write_clock_json(gt.ClockMap(c.offset, c.drift), clock_dir.parent / "given.json")
    assert gt.read_clock_json(p2).drift_source == DRIFT_GIVEN


def test_clock_json_errors_name_the_file_and_field(tmp_path, rigs):
    _, _, clock_dir, *_ = rigs[100.0]
    doc = json.loads((clock_dir / "twist-60.json").read_text())
    bad = tmp_path / "bad.json"
    for key, value, match in (
        ("drift_ppm", "fast", "field 'drift_ppm': expected a number, got 'fast'"),
        ("offset_s", None, "field 'offset_s': expected a number"),
        ("format", "other", "field 'format': expected 'hallnb-clock 1'"),
        ("windows", [[1, 2]], "field 'windows': expected rows of 3 numbers"),
    ):
        bad.write_text(json.dumps({**doc, key: value}))
        with pytest.raises(InputError, match=match) as exc:
            gt.read_clock_json(bad)
        assert str(bad) in str(exc.value)
    bad.write_text('{"format": "hallnb-clock 1",\n "drift_ppm": }')
    with pytest.raises(InputError, match="line 2: expected JSON"):
        gt.read_clock_json(bad)


def test_notebook_03_writes_each_takes_clock_map_and_ground_truth(rigs, capsys):
    folders, done, clock_dir, rig, out = rigs[100.0]
    o = pipeline.rig_outputs(rig, out)
    for take in rig.takes:
        c = gt.read_clock_json(clock_dir / f"{take.name}.json")
        assert c.drift == done[take.name].clock.drift
        g = pd.read_csv(o.groundtruth / f"{take.name}.csv")
        t = done[take.name].table["t"].to_numpy()
        np.testing.assert_allclose(g["t_mocap_s"], c.to_mocap(t), rtol=0, atol=1e-6)
        assert len(t) == read_capture(take.path / "serial.log").n_frames
        assert (o.processed / f"{take.name}.parquet").is_file()
    c_train = gt.read_clock_json(clock_dir / "train-180.json")
    c_test = gt.read_clock_json(clock_dir / "twist-60.json")
    assert c_train.drift_source == DRIFT_FITTED
    assert c_test.drift_source == "from take train-180"
    assert c_test.drift == pytest.approx(c_train.drift, rel=ROUND_OFF)
    assert truth_03.clock_error(c_test, read_truth(folders["60"]))["error_max_ms"] < CLOCK_TOL_MS
    # made once: the tables are current, nothing is made again
    capsys.readouterr()
    assert list(pipeline.rig_tables(rig, out)) == ["train-180", "twist-120", "twist-60"]
    assert "making it" not in capsys.readouterr().out


class _StraightRod:
    """A strain model that predicts the straight rod (what reconstruct_take needs of one)."""

    def predict(self, B):
        return np.zeros((len(B), 1, 3))


def test_the_clock_error_is_known_only_where_there_is_a_truth(rigs, tmp_path, capsys):
    import dataclasses
    import shutil

    from hallnb.evaluation import shape as truth_05
    from hallnb.face import steps_05

    folders, done, _, rig, _ = rigs[100.0]
    take = next(t for t in rig.test if t.name == "twist-60")
    clock = done["twist-60"].clock
    ev = steps_05.reconstruct_take(take, rig, _StraightRod(), clock)
    assert np.isnan(ev.clock_error_s) and ev.clock is clock
    recorded = dataclasses.replace(take, path=tmp_path / "twist-60")
    shutil.copytree(take.path, recorded.path, ignore=shutil.ignore_patterns("truth.npz"))
    lab = dataclasses.replace(rig, train=(), test=(recorded,))
    capsys.readouterr()
    assert truth_05.with_truth([lab], {("rig", "twist-60"): ev}) == {}  # a real rig's take: none
    assert "no take has a truth file" in capsys.readouterr().out
    sim = truth_05.with_truth([rig], {("rig", "twist-60"): ev})["rig", "twist-60"]
    # the mean over the samples of the mapped stamp minus the true one: well within a ms
    tr = read_truth(folders["60"])
    k = np.searchsorted(tr.sensor_seq, ev.seq)
    want = np.mean(clock.to_mocap(ev.t) - tr.sensor_t_stamp[k])
    assert sim.clock_error_s == pytest.approx(want, rel=1e-9) and abs(sim.clock_error_s) < 1e-3
    res = truth_05.truth_results({("rig", "twist-60"): sim}, pd.DataFrame(), {})
    assert res["clock_error_ms"] == {"rig/twist-60": pytest.approx(1e3 * sim.clock_error_s)}


def test_alignment_plot_is_relative_to_the_first_line(rigs):
    from hallnb.data.plot import plot_alignment

    folders, done, *_ = rigs[-100.0]
    clock = done["twist-120"].clock
    true = truth_03.sample_time_clock_map(read_truth(folders["120"]))
    fig = plot_alignment(clock, title="t", true_clock=true)
    ax = fig.axes[0]
    assert f"{clock.offset:.1f}" not in ax.get_ylabel() + ax.get_title()
    assert f"{clock.first_line_mocap_s:.4f} s" in ax.get_title()
    assert [ln.get_label() for ln in ax.get_lines()] == ["window lags", "estimated map",
                                                         "true map"]  # fmt: skip
    for line in ax.get_lines():  # lags within a few ms of the first line's, from 0 s
        x, y = line.get_data()
        assert np.min(x) > -1.0 and np.max(x) < 125.0 and np.max(np.abs(y)) < 50.0
