"""Evaluation against the simulator's truth (hallnb.evaluation.strainnet) and the one-segment
model round trip through hallnb.face.pipeline.ensure_models."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from hallnb.data.tables import read_table
from hallnb.errors import InputError
from hallnb.evaluation.strainnet import (
    DeviceRun,
    earth_field_results,
    earth_field_summary,
    earth_field_table,
    earth_field_text,
    evaluate_rate_take,
    field_change,
    load_take_arrays,
    motion_blocks,
    rate_check,
    rate_summary,
    truth_on_samples,
)
from hallnb.face import pipeline
from hallnb.learn.strainnet import StrainNetSet, load_strainnet, time_ordered_split
from hallnb.paper import EARTH_FIELD
from hallnb.rig.board.reader import read_capture
from hallnb.rig.sim import load_truth, simulate


@pytest.fixture(scope="module")
def rate_take(tmp_path_factory):
    return simulate(1, "rate", 12.0, seed=3, out=tmp_path_factory.mktemp("rate") / "take")


def test_truth_on_samples_matches_the_sample_each_row_came_from(rate_take):
    cap = read_capture(rate_take / "serial.log")
    truth = load_truth(rate_take)
    q, idx = truth_on_samples(cap.t_board_s, truth)
    assert np.all(idx >= 0) and len(np.unique(idx)) == len(idx)
    # oracle: the matched sample's counts are the counts the reader parsed from that line
    np.testing.assert_array_equal(truth["sensor_counts"][idx], cap.counts)
    np.testing.assert_array_equal(q, truth["sensor_pcas"][idx])
    q_u, _ = truth_on_samples(cap.t_board_s, truth, "u")
    np.testing.assert_array_equal(q_u, truth["sensor_u"][idx])
    # a row whose stamp is 0.5 ms off matches nothing
    t = np.array(cap.t_board_s[:5]) + np.array([0, 5e-4, 0, 0, 0])
    q5, idx5 = truth_on_samples(t, truth)
    assert idx5[1] == -1 and np.all(np.isnan(q5[1])) and np.all(idx5[[0, 2, 3, 4]] >= 0)


def test_truth_on_samples_rejects_bad_input(rate_take):
    truth = load_truth(rate_take)
    with pytest.raises(InputError, match="target"):
        truth_on_samples(np.zeros(3), truth, "mocap")
    with pytest.raises(InputError, match="t_board_s"):
        truth_on_samples(np.zeros((3, 2)), truth)


def test_earth_field_summary_closed_form():
    # a 48 uT field turned by 90 deg about z and back: |dB| peaks at sqrt(2) * 48 uT
    b0 = np.array([48e-6, 0.0, 0.0])
    ang = np.concatenate([np.zeros(45), np.linspace(0, np.pi / 2, 200)])
    B = Rotation.from_rotvec(np.outer(ang, [0, 0, 1])).apply(b0)[:, None, :]
    # deformation: the field moves by exactly 1.5 mT in y on every sample after the rest
    Bd = np.zeros((145, 1, 3))
    Bd[45:, 0, 1] = 1.5e-3
    df = earth_field_summary(B, Bd).set_index("what")
    assert df.loc["orientation", "max_uT"] == pytest.approx(np.sqrt(2) * 48, rel=1e-9)
    assert df.loc["orientation", "ptp_max_uT"] == pytest.approx(48, rel=1e-9)
    assert df.loc["deformation", "mean_uT"] == pytest.approx(1500 * 100 / 145, rel=1e-9)
    assert df.loc["deformation", "max_uT"] == pytest.approx(1500, rel=1e-9)
    np.testing.assert_allclose(field_change(B)[:, 0], 2 * 48e-6 * np.sin(ang / 2), atol=1e-18)
    with pytest.raises(InputError, match="orientation"):
        earth_field_summary(B[:, 0], Bd)


def _rate_signal(periods=(8.0, 4.0, 2.0, 1.0, 0.5), fs=90.0, amp=20.0):
    """Three cycles at each period with 1 s rests between, as the rate program."""
    parts, t0 = [np.zeros(int(fs))], 0.0
    for P in periods:
        tau = np.arange(round(3 * P * fs)) / fs
        parts += [amp * np.sin(2 * np.pi * tau / P), np.zeros(int(fs))]
    r = np.concatenate(parts)
    return np.arange(len(r)) / fs + t0, r


def test_motion_blocks_finds_each_speed():
    t, r = _rate_signal()
    blocks = motion_blocks(t, r)
    assert len(blocks) == 5
    np.testing.assert_allclose([b[2] for b in blocks], [8, 4, 2, 1, 0.5], rtol=0.1)
    for (a, b, _), P0 in zip(blocks, [8, 4, 2, 1, 0.5], strict=True):
        assert (t[b - 1] - t[a]) == pytest.approx(3 * P0, rel=0.1)


def test_rate_check_per_block_errors():
    t, r = _rate_signal()
    q = np.zeros((len(t), 1, 3))
    q[:, 0, 1] = r
    off = q + 0.5  # a constant error of 0.5 rad/m on every axis
    scaled = q * 1.1
    df = rate_check(t, q, {"offset": (off, q), "scaled": (scaled, q)})
    assert len(df) == 10
    o = df[df.compared == "offset"]
    np.testing.assert_allclose(o.mean_abs, 0.5, rtol=1e-12)
    np.testing.assert_allclose(o.max_abs, 0.5, rtol=1e-12)
    s = df[df.compared == "scaled"]
    np.testing.assert_allclose(s.peak_ratio, 1.1, rtol=1e-12)
    # peak rate of A sin(2 pi t / P) is 2 pi A / P
    np.testing.assert_allclose(o.peak_rate, 2 * np.pi * 20 / np.array([8, 4, 2, 1, 0.5]), rtol=0.05)


def test_ensure_models_one_segment_round_trip(tmp_path, monkeypatch):
    """One segment: the saved file is a set; load_strainnet(path).predict((n, 1, 3)) works."""
    monkeypatch.setattr(pipeline, "sizes", lambda segments, quick: pipeline.Sizes(20.0, 5.0))
    path = pipeline.ensure_models(1, data_dir=tmp_path, epochs=20, time_limit=20.0)
    assert path == pipeline.model_path(1, 0, 0, tmp_path)
    net = load_strainnet(path)
    assert isinstance(net, StrainNetSet) and net.n_segments == 1
    take = tmp_path / "takes" / pipeline.sim_take_name(1, "train", pipeline.take_seed(0, "train"))
    d = read_table(pipeline.processed_path(take, tmp_path))
    t, B, q = d.t, d.B, d.q
    assert B.shape == q.shape == (len(t), 1, 3)
    q_hat = net.predict(B)
    assert q_hat.shape == B.shape and np.all(np.isfinite(q_hat))
    np.testing.assert_array_equal(q_hat[:, 0], net[0].predict(B[:, 0]))
    # the file holds the trained weights: its history and the data hash came along
    hist = net[0].history
    assert hist.n_train == time_ordered_split(len(B)).sizes()[0]
    assert 0 < hist.epochs <= 20 and min(hist.train_mse) < hist.train_mse[0]
    assert net[0].metadata["train_data_sha256"]


def test_cached_takes_and_models_follow_the_rig_and_the_table(tmp_path, monkeypatch):
    """A cached take whose manipulator.json is not the simulator's rig any more (an older
    marker layout, say) is simulated again; a model older than its table is retrained."""
    import json
    import os

    monkeypatch.setattr(pipeline, "sizes", lambda segments, quick: pipeline.Sizes(20.0, 5.0))
    path = pipeline.ensure_models(1, data_dir=tmp_path, epochs=5, time_limit=10.0)
    take = tmp_path / "takes" / pipeline.sim_take_name(1, "train", pipeline.take_seed(0, "train"))
    table = pipeline.processed_path(take, tmp_path)
    # unchanged: nothing is made again
    stamp = (take / "serial.log").stat().st_mtime_ns, path.stat().st_mtime_ns
    assert pipeline.ensure_models(1, data_dir=tmp_path, epochs=5, time_limit=10.0) == path
    assert ((take / "serial.log").stat().st_mtime_ns, path.stat().st_mtime_ns) == stamp
    # a table newer than the model: retrained
    os.utime(table, ns=(stamp[1] + 10**9, stamp[1] + 10**9))
    pipeline.ensure_models(1, data_dir=tmp_path, epochs=5, time_limit=10.0)
    assert path.stat().st_mtime_ns > stamp[1]
    # a take of another rig: simulated again, with the simulator's rig
    d = json.loads((take / "manipulator.json").read_text())
    d["lengths_m"] = [0.06]
    d["sensor_s_m"] = [0.03]
    (take / "manipulator.json").write_text(json.dumps(d))
    again = pipeline.ensure_sim_take(
        1, "train", seconds=20.0, seed=pipeline.take_seed(0, "train"), data_dir=tmp_path
    )
    assert again == take
    assert json.loads((take / "manipulator.json").read_text())["lengths_m"] == [0.05]
    assert (take / "serial.log").stat().st_mtime_ns > stamp[0]


def test_rate_check_figure_plots_the_table():
    import pandas as pd

    from hallnb.learn._plot import plot_rate_check

    tab = pd.DataFrame(
        {
            "compared": ["a", "a", "b", "b"],
            "period_s": [4.0, 1.0, 4.0, 1.0],
            "mean_abs": [0.1, 0.2, 0.3, 0.4],
            "max_abs": [1.0, 2.0, 3.0, 4.0],
            "peak_ratio": [1.0, 0.9, 1.0, 0.8],
        }
    )
    fig = plot_rate_check(tab, title="x")
    ax_e, ax_r = fig.axes
    lines = {ln.get_label(): ln for ln in ax_e.lines}
    assert list(lines["a: mean"].get_xdata()) == [1.0, 4.0]  # sorted by period
    assert list(lines["b: max"].get_ydata()) == [4.0, 3.0]
    assert "strain rate" in fig._suptitle.get_text()
    assert ax_r.get_ylabel().startswith("peak amplitude")
    with pytest.raises(InputError, match="rate_table: expected columns"):
        plot_rate_check(tab.drop(columns="peak_ratio"))


def test_rate_summary_lists_each_comparison_slowest_block_first():
    import pandas as pd

    tab = pd.DataFrame(
        {
            "compared": ["network vs truth", "network vs truth", "a", "a"],
            "period_s": [0.49261, 7.98765, 1.0, 4.0],
            "mean_abs": [0.3, 0.1, 0.5, 0.6],
            "peak_ratio": [0.9, 1.0, 1.1, 1.2],
        }
    )
    s = rate_summary(tab)
    assert list(s) == ["a", "network_vs_truth"]  # by name
    assert s["network_vs_truth"] == {
        "period_s": [7.988, 0.493],
        "mean_abs": [0.1, 0.3],
        "peak_ratio": [1.0, 0.9],
        "unit": "rad/m",
    }
    assert s["a"]["period_s"] == [4.0, 1.0]


def _earth_table():
    import pandas as pd

    rows = [
        (1, "orientation", 1, 40.0, 20.0),
        (1, "orientation", 2, 44.0, 21.0),
        (1, "deformation", 1, 4000.0, 1800.0),
        (1, "deformation", 2, 3000.0, 2200.0),
        (3, "orientation, measured", 1, 50.0, 25.0),
        (3, "orientation", 1, 30.0, 15.0),
        (3, "deformation", 1, 900.0, 600.0),
    ]
    return pd.DataFrame(rows, columns=["segments", "what", "sensor", "max_uT", "mean_uT"])


def test_earth_field_results_take_the_largest_orientation_and_the_mean_deformation():
    r = earth_field_results(_earth_table(), 1)
    assert r["orientation"] == {"ours": 44.0, "paper": EARTH_FIELD.orientation_uT, "unit": "uT"}
    assert r["deformation"]["ours"] == 2000.0
    assert r["ratio"] == 44.0 / 2000.0 and r["device_segments"] == 1
    assert r["per_device"]["1seg.deformation"] == {
        "max": [4000.0, 3000.0],
        "mean": [1800.0, 2200.0],
    }
    assert r["per_device"]["3seg.orientation_measured"] == {"max": [50.0], "mean": [25.0]}
    assert earth_field_results(_earth_table(), 3)["deformation"]["ours"] == 600.0
    text = earth_field_text(r)
    assert text.splitlines()[0] == "orientation 44 uT, deformation 2000 uT, ratio 0.022"
    assert text.splitlines()[1].startswith(f"paper: {EARTH_FIELD.orientation_uT} uT")


def test_earth_field_table_reads_the_simulators_earth_part_and_the_capture(rate_take):
    B = read_capture(rate_take / "serial.log").B
    df = earth_field_table({1: rate_take}, {1: B[::2]})
    ref = earth_field_summary(load_truth(rate_take)["sensor_B_earth"], B[::2], B_rotate_measured=B)
    assert list(df.columns) == ["segments", *ref.columns] and (df.segments == 1).all()
    np.testing.assert_array_equal(df[ref.columns].to_numpy(), ref.to_numpy())


class _Zero:
    """A stand-in network that predicts zero strain."""

    def predict(self, B):
        return np.zeros(np.shape(B))


@pytest.mark.filterwarnings("ignore:.*offsets from the rod are poorly determined")
def test_evaluate_rate_take_compares_network_tracking_and_truth(rate_take, tmp_path):
    table = pipeline.ensure_processed(rate_take, data_dir=tmp_path)
    d = load_take_arrays(rate_take, table)
    run = DeviceRun(1, d, None, _Zero(), tmp_path / "m.npz", None, None, {})
    df = evaluate_rate_take(run, rate_take, table)
    assert list(df.compared.unique()) == [
        "network vs tracking",
        "network vs truth",
        "tracking vs truth",
    ]
    zero = np.zeros_like(d.q)
    ref = rate_check(d.t, d.q_truth, {"network vs truth": (zero, d.q_truth)})
    got = df[df.compared == "network vs truth"].reset_index(drop=True)
    np.testing.assert_allclose(got.mean_abs, ref.mean_abs, rtol=1e-12)
    np.testing.assert_allclose(got.max_abs, np.abs(ref.max_abs), rtol=1e-12)
    # a zero prediction: its error against the truth is the truth's own size
    a, b, _ = motion_blocks(d.t, d.q_truth[:, 0, 1])[0]
    q = d.q_truth[a:b][np.all(np.isfinite(d.q_truth[a:b]), axis=(1, 2))]
    assert got.mean_abs[0] == pytest.approx(np.abs(q).mean(), rel=1e-12)
    # with a truth-trained network: a fourth comparison
    run.net_truth = _Zero()
    assert "truth-trained vs truth" in set(evaluate_rate_take(run, rate_take, table).compared)
