"""Notebook 04 against the simulator's truth (hallnb.evaluation.strainnet): the networks of
a simulated data folder's rigs (steps_04.score) against the truth, the strain-rate check,
and the networks' file round trip (hallnb.face.pipeline.load_model)."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pandas as pd
import pytest

from hallnb.data.folder import find_rigs
from hallnb.errors import InputError
from hallnb.evaluation import strainnet as truth_04
from hallnb.evaluation.truth import truth_rows
from hallnb.face import pipeline
from hallnb.learn import StrainNetSet, read_strainnet, time_ordered_split
from hallnb.learn.metrics import motion_blocks, rate_check
from hallnb.rig.board.capture import read_capture
from hallnb.rig.sim import read_truth
from hallnb.rig.sim.folder import write_data_folder
from tests.rigs import snapshot


def _take(rigs, rig, name):
    r = next(r for r in rigs if r.name == rig)
    return next(t for t in r.takes if t.name == name)


@pytest.fixture(scope="module")
def truth(sim_rigs, sim_models, sim_scored):
    return truth_04.truth_scores(sim_rigs, sim_models, sim_scored[0])


def test_truth_on_samples_matches_the_sample_each_row_came_from(sim_rigs):
    take = _take(sim_rigs, "one", "rate")
    cap = read_capture(take.path / "serial.log")
    tr = read_truth(take.path)
    q = truth_04.truth_on_samples(cap.t_board_s, tr)
    idx = truth_rows(tr, cap.t_board_s)
    assert np.all(idx >= 0) and len(np.unique(idx)) == len(idx)
    # oracle: the matched sample's counts are the counts the reader parsed from that line
    np.testing.assert_array_equal(tr["sensor_counts"][idx], cap.counts)
    np.testing.assert_array_equal(q, tr["sensor_pcas"][idx])
    np.testing.assert_array_equal(
        truth_04.truth_on_samples(cap.t_board_s, tr, "u"), tr["sensor_u"][idx]
    )
    # a row whose stamp is 0.5 ms off matches nothing
    t = np.array(cap.t_board_s[:5]) + np.array([0, 5e-4, 0, 0, 0])
    q5 = truth_04.truth_on_samples(t, tr)
    assert np.all(np.isnan(q5[1])) and np.all(np.isfinite(q5[[0, 2, 3, 4]]))


def test_truth_on_samples_rejects_bad_input(sim_rigs):
    tr = read_truth(_take(sim_rigs, "one", "rate").path)
    with pytest.raises(InputError, match="target"):
        truth_04.truth_on_samples(np.zeros(3), tr, "mocap")
    with pytest.raises(InputError, match="t_board_s"):
        truth_04.truth_on_samples(np.zeros((3, 2)), tr)


def test_the_networks_of_the_simulated_rigs_against_the_truth(sim_rigs, sim_scored, truth):
    """The labels (eq. 6 on the rigid bodies, eq. 7 on the markers) and the networks
    trained on them, against the simulator's true PCAS strains of the same samples."""
    scored, _ = sim_scored
    keys = ["rig", "data", "network", "reference", "segment", "axis"]
    e = truth.errors.astype({"segment": str}).set_index(keys).sort_index()
    assert set(truth.q_truth) == set(scored)  # every take has its truth here
    for (rig, data), s in scored.items():
        take = next((t for r in sim_rigs for t in r.test if (r.name, t.name) == (rig, data)), None)
        if take is not None:  # the rows of a take are its samples: the truth of each
            q = truth_04.truth_on_samples(s.t, read_truth(take.path))
            np.testing.assert_array_equal(truth.q_truth[rig, data], q)
    one = e.loc[("one", "twist-circle")]
    # eq. (6) on two tracked bodies: noise, offsets and the clock map, a tenth of a rad/m
    assert (one.loc[("none (tracking)", "truth", "all"), "mean_abs"] < 0.3).all()
    # a 30 s take and 8 epochs: within a rad/m of the truth on average, and the twin
    # trained on the true strains no better by more than a fraction of that
    net = one.loc[("mocap-trained", "truth", "all"), "mean_abs"]
    twin = one.loc[("truth-trained", "truth", "all"), "mean_abs"]
    assert (net < 1.5).all() and (twin < 1.5).all() and (twin > 0.5 * net).all()
    three = e.loc[("three", "cs-y")]
    # eq. (7): the PCAS model error of the 80 mm segments, under a rad/m on average
    assert (three.loc[("none (tracking)", "truth", "all"), "mean_abs"] < 1.0).all()
    assert (three.loc[("mocap-trained", "truth", "all"), "mean_abs"] < 2.0).all()
    per_seg = three.loc[("mocap-trained", "truth")].drop(index="all", level="segment")
    assert sorted(per_seg.index.get_level_values("segment").unique()) == ["1", "2", "3"]
    # the pooled rows are the segments pooled: their mean is the mean of the segments'
    pooled = three.loc[("mocap-trained", "truth", "all"), "mean_abs"]
    by_axis = per_seg["mean_abs"].groupby(level="axis").mean()
    np.testing.assert_allclose(pooled, by_axis[pooled.index], rtol=1e-12)


def test_the_truth_trained_twin_is_trained_as_the_networks_were(sim_models, truth):
    for name, model in sim_models.items():
        twin = truth.nets[name]
        assert isinstance(twin, StrainNetSet) and twin.n_segments == model.net.n_segments
        for a, b in zip(twin.nets, model.net.nets, strict=True):
            assert a.history.n_train == b.history.n_train  # same rows, same split
            assert a.history.epochs <= model.options["epochs"]
        assert not np.allclose(twin.predict(model.B[:50]), model.net.predict(model.B[:50]))


def test_motion_blocks_finds_each_speed():
    t, r = _rate_signal()
    blocks = motion_blocks(t, r)
    assert len(blocks) == 5
    np.testing.assert_allclose([b[2] for b in blocks], [8, 4, 2, 1, 0.5], rtol=0.1)
    for (a, b, _), P0 in zip(blocks, [8, 4, 2, 1, 0.5], strict=True):
        assert (t[b - 1] - t[a]) == pytest.approx(3 * P0, rel=0.1)
    assert motion_blocks(t, np.zeros_like(t)) == []


def _rate_signal(periods=(8.0, 4.0, 2.0, 1.0, 0.5), fs=90.0, amp=20.0):
    """Three cycles at each period with 1 s rests between, as the rate program."""
    parts = [np.zeros(int(fs))]
    for P in periods:
        tau = np.arange(round(3 * P * fs)) / fs
        parts += [amp * np.sin(2 * np.pi * tau / P), np.zeros(int(fs))]
    r = np.concatenate(parts)
    return np.arange(len(r)) / fs, r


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


def test_the_simulated_rate_take_has_the_five_speeds(sim_scored, truth):
    q = truth.q_truth["one", "rate"]
    blocks = motion_blocks(sim_scored[0]["one", "rate"].t, q[:, 0, 1])
    np.testing.assert_allclose([b[2] for b in blocks], [8, 4, 2, 1, 0.5], rtol=0.15)


class _Zero:
    """A stand-in network that predicts zero strain."""

    def predict(self, B):
        return np.zeros(np.shape(B))


def test_rate_truth_table_compares_network_tracking_and_truth(sim_rigs, sim_scored, truth):
    scored, _ = sim_scored
    s = scored["one", "rate"]
    zero = dict(scored)
    zero["one", "rate"] = dataclasses.replace(s, q_hat=np.zeros_like(s.q))
    plain = dataclasses.replace(truth, nets={"one": None, "three": None})
    df = truth_04.rate_truth_table(sim_rigs, zero, plain)
    assert set(df.rig) == {"one"}  # the three-segment rig has no rate take
    assert list(df.compared.unique()) == ["network vs tracking", "network vs truth",
                                          "tracking vs truth"]  # fmt: skip
    q_truth = truth.q_truth["one", "rate"]
    ref = rate_check(s.t, q_truth, {"network vs truth": (np.zeros_like(q_truth), q_truth)})
    got = df[df.compared == "network vs truth"].reset_index(drop=True)
    np.testing.assert_allclose(got.mean_abs, ref.mean_abs, rtol=1e-12)
    np.testing.assert_allclose(got.max_abs, ref.max_abs, rtol=1e-12)
    assert len(got) == 5  # the five speeds
    # a zero prediction: its error against the truth is the truth's own size
    a, b, _ = motion_blocks(s.t, q_truth[:, 0, 1])[0]
    assert got.mean_abs[0] == pytest.approx(np.abs(q_truth[a:b]).mean(), rel=1e-12)
    # the tracking follows the truth at every speed; with the twin, a fourth comparison
    tr = df[df.compared == "tracking vs truth"]
    assert (tr.mean_abs < 0.5).all() and (np.abs(tr.peak_ratio - 1) < 0.1).all()
    twin = dataclasses.replace(truth, nets={"one": _Zero(), "three": None})
    both = truth_04.rate_truth_table(sim_rigs, zero, twin)
    tw = both[both.compared == "truth-trained vs truth"].reset_index(drop=True)
    np.testing.assert_allclose(tw.mean_abs, got.mean_abs, rtol=1e-12)
    assert truth_04.rate_truth_table(sim_rigs[1:], scored, truth).empty


def test_truth_results_list_each_rate_comparison_slowest_block_first():
    tab = pd.DataFrame(
        {
            "compared": ["network vs truth", "network vs truth", "a", "a"],
            "period_s": [0.49261, 7.98765, 1.0, 4.0],
            "mean_abs": [0.3, 0.1, 0.5, 0.6],
            "peak_ratio": [0.9, 1.0, 1.1, 1.2],
        }
    )
    empty = truth_04.TruthScores(pd.DataFrame(), {}, {})
    s = truth_04.truth_results(empty, tab)
    assert list(s) == ["strain_rate"] and list(s["strain_rate"]) == ["a", "network_vs_truth"]
    assert s["strain_rate"]["network_vs_truth"] == {
        "period_s": [7.988, 0.493],
        "mean_abs": [0.1, 0.3],
        "peak_ratio": [1.0, 0.9],
        "unit": "rad/m",
    }
    assert s["strain_rate"]["a"]["period_s"] == [4.0, 1.0]
    assert truth_04.truth_results(empty, tab.iloc[:0]) == {}


def test_rate_check_figure_plots_the_table():
    from hallnb.learn.plot import plot_rate_check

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


def test_the_saved_networks_round_trip(sim_rigs, sim_out, sim_models, sim_gt):
    """One segment: the saved file is a set; load_model reads it back (not trained again)."""
    rig = sim_rigs[0]
    model = sim_models["one"]
    stamp = model.path.stat().st_mtime_ns
    net = pipeline.load_model(rig, sim_out)
    assert model.path.stat().st_mtime_ns == stamp  # current: read, not trained again
    assert isinstance(net, StrainNetSet) and net.n_segments == 1
    B = model.B
    q_hat = net.predict(B)
    assert q_hat.shape == B.shape == (len(model.t), 1, 3) and np.all(np.isfinite(q_hat))
    np.testing.assert_array_equal(q_hat, model.net.predict(B))
    np.testing.assert_array_equal(q_hat[:, 0], net[0].predict(B[:, 0]))
    hist = net[0].history  # the file holds the trained weights, its history and data hash
    assert hist.n_train == time_ordered_split(len(B)).sizes()[0]  # nothing flagged in eq. (6)
    assert 0 < hist.epochs <= 8 and min(hist.train_mse) < hist.train_mse[0]
    assert net[0].metadata["train_data_sha256"]
    assert net[0].metadata["trained_on"]["source"] == "one: simulated takes random"
    assert read_strainnet(pipeline.rig_outputs(sim_rigs[1], sim_out).model).n_segments == 3


def test_a_simulated_take_of_another_rig_is_simulated_again(tmp_path, capsys):
    """A take folder on disk whose manipulator.json is not the simulator's rig any more
    (an older rig, say) is simulated again; the others are kept as they are."""
    root = write_data_folder(tmp_path / "sim", segments=(1,), progress=False)
    rig = find_rigs(root)[0]
    train = rig.train[0].path
    d = json.loads((train / "manipulator.json").read_text())
    d["lengths_m"] = [0.06]
    d["sensor_s_m"] = [0.03]
    (train / "manipulator.json").write_text(json.dumps(d))
    others = {t.name: snapshot(t.path) for t in rig.test}
    stamp = (train / "serial.log").stat().st_mtime_ns
    capsys.readouterr()
    write_data_folder(root, segments=(1,), progress=False)
    assert capsys.readouterr().out.splitlines() == ["simulating one-segment/train/random (60 s)"]
    assert json.loads((train / "manipulator.json").read_text())["lengths_m"] == [0.05]
    assert (train / "serial.log").stat().st_mtime_ns > stamp
    assert {t.name: snapshot(t.path) for t in rig.test} == others
