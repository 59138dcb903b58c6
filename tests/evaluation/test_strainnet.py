"""Evaluation against the simulator's truth (hallnb.evaluation.strainnet) and the one-segment
model round trip through hallnb.face.pipeline.ensure_models."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from hallnb.data.tables import read_table
from hallnb.errors import InputError
from hallnb.evaluation.strainnet import (
    earth_field_summary,
    field_change,
    motion_blocks,
    rate_check,
    truth_on_samples,
)
from hallnb.face import pipeline
from hallnb.learn.strainnet import StrainNetSet, load_strainnet, time_ordered_split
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
