"""Label flags of the processed table in training and in the scores: the training filter
(``valid & label_ok``), the robust error figures and the flagged fraction."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from hallnb.data.markerfit import LABEL_BRIDGED, LABEL_NONE, LABEL_OK, LABEL_UNCERTAIN
from hallnb.data.tables import read_table, table_arrays, table_strains
from hallnb.data.takes import training_table
from hallnb.errors import InputError
from hallnb.evaluation.strainnet import (
    comparison,
    device_results,
    error_numbers,
    error_rows,
    evaluate_device,
    evaluate_rig_model,
    headline_comparison,
    out_of_range_fraction,
    paper_numbers,
    pooled_take_errors,
    results_by_device,
    rig_headline,
    summary_table,
)
from hallnb.face import pipeline
from hallnb.face import rigdata as R
from hallnb.learn.metrics import compare_with_paper, strain_errors
from hallnb.learn.strainnet import load_strainnet, time_ordered_split, train_strainnet
from hallnb.paper import STRAIN_ERRORS


def _arrays(n=400, n_seg=1, seed=0):
    """A smooth field-to-strain relation, so that a network can learn it."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) / 90.0
    q = (
        np.stack(
            [
                np.stack([np.sin(t + s), np.cos(0.7 * t + s), np.sin(1.3 * t - s)], -1)
                for s in range(n_seg)
            ],
            axis=1,
        )
        * 5.0
    )
    B = 1e-3 * np.tanh(0.1 * q) + 1e-7 * rng.standard_normal(q.shape)
    return t, B, q


def _status(n, seed=1):
    """OK everywhere, some rows flagged, some bridged, a gap without a label."""
    st = np.full(n, LABEL_OK, dtype=np.int8)
    rng = np.random.default_rng(seed)
    st[rng.choice(n, n // 8, replace=False)] = LABEL_UNCERTAIN
    st[10:20] = LABEL_BRIDGED
    st[30:35] = LABEL_NONE
    return st


def _table(n=400, n_seg=1, status=True, seed=0):
    t, B, q = _arrays(n, n_seg, seed)
    st = _status(n) if status else None
    q = q.copy()
    if st is not None:
        q[st == LABEL_NONE] = np.nan  # no label: no ground truth
    sd = np.full(q.shape, 0.1)
    if st is not None:
        sd[st == LABEL_UNCERTAIN] = 5.0
    sensor_status = np.zeros((n, n_seg), dtype=np.int8)
    sensor_status[40:43] = 0x10  # the ERROR bit: not valid
    tab = training_table(
        t,
        B,
        q,
        seq=np.arange(n),
        sensor_status=sensor_status,
        q_sd=sd if status else None,
        label_status=st,
    )
    if not status:  # an older table: neither label_status nor label_ok
        tab = tab.drop(columns=["label_ok"])
    return tab


def test_strain_errors_robust_figures_are_numpy_percentiles():
    rng = np.random.default_rng(3)
    q_true = rng.normal(size=(501, 2, 3))
    q_pred = q_true + rng.standard_t(2, size=q_true.shape)
    e = strain_errors(q_true, q_pred)
    a = np.abs(q_pred - q_true).reshape(-1, 3)
    np.testing.assert_allclose(e["median_abs"], np.median(a, axis=0), rtol=1e-12)
    np.testing.assert_allclose(e["p95_abs"], np.percentile(a, 95, axis=0), rtol=1e-12)
    np.testing.assert_allclose(e["p99_abs"], np.percentile(a, 99, axis=0), rtol=1e-12)
    np.testing.assert_allclose(e["max_abs"], a.max(axis=0), rtol=1e-12)
    assert (e["median_abs"] < e["p95_abs"]).all() and (e["p95_abs"] < e["p99_abs"]).all()
    assert (e["p99_abs"] <= e["max_abs"]).all()
    # closed form: |e| = 1..100 on every axis
    k = np.arange(1.0, 101.0)
    c = strain_errors(np.zeros((100, 3)), np.stack([k, -k, k], 1))
    np.testing.assert_allclose(c["median_abs"], 50.5)
    np.testing.assert_allclose(c["p95_abs"], 1 + 0.95 * 99)
    per = strain_errors(q_true, q_pred, per_segment=True)
    np.testing.assert_allclose(
        per.loc[2, "p99_abs"], np.percentile(np.abs(q_pred - q_true)[:, 1], 99, axis=0)
    )
    # the paper's comparison still takes the frame
    assert compare_with_paper(e, "one segment").shape == (3, 5)


def test_error_rows_flagged_fraction_and_the_unflagged_row():
    rng = np.random.default_rng(4)
    n = 300
    qt = rng.normal(size=(n, 3, 3))
    qp = qt + 0.1 * rng.normal(size=qt.shape)
    flagged = np.zeros(n, bool)
    flagged[::7] = True
    qt[::7] += 30.0  # the flagged labels are the outliers
    qt[5, 0, 0] = np.nan  # an unscored row, not flagged
    qt[14, 1, 2] = np.nan  # an unscored row, flagged
    df = error_rows({"take": (qt, qp, flagged)})
    assert list(df["case"].unique()) == ["take", "take (unflagged labels)"]
    scored = np.all(np.isfinite(qt), axis=(1, 2))
    allr = df[df.case == "take"]
    np.testing.assert_allclose(allr["label_flagged"], flagged[scored].mean())
    assert (allr["n"] == 3 * scored.sum()).all()  # frames of the three segments pooled
    keep = scored & ~flagged
    ref = strain_errors(qt[keep], qp[keep])
    un = df[df.case == "take (unflagged labels)"].set_index("axis")
    for col in ("max_abs", "mean_abs", "median_abs", "p95_abs", "p99_abs", "rmse", "n"):
        np.testing.assert_allclose(un[col].to_numpy(), ref[col].to_numpy(), rtol=1e-12)
    np.testing.assert_allclose(un["label_flagged"], 0.0)
    assert (un["max_abs"] < 1.0).all() and (allr["max_abs"] > 25.0).all()
    # without flags: the fraction is unknown and there is no second row
    plain = error_rows({"take": (qt, qp)})
    assert list(plain["case"].unique()) == ["take"] and plain["label_flagged"].isna().all()
    # flags, none set: the fraction is 0, no second row
    none = error_rows({"take": (qt, qp, np.zeros(n, bool))})
    assert list(none["case"].unique()) == ["take"] and (none["label_flagged"] == 0).all()
    # the unflagged row is optional
    one = error_rows({"take": (qt, qp, flagged)}, unflagged=False)
    assert list(one["case"].unique()) == ["take"]
    with pytest.raises(InputError, match="flags of 'take'"):
        error_rows({"take": (qt, qp, flagged[:-1])})
    empty = error_rows({})
    assert {"median_abs", "p95_abs", "p99_abs", "label_flagged"} <= set(empty.columns)


def test_read_table_trains_on_valid_and_label_ok_rows_only(tmp_path):
    tab = _table()
    path = tmp_path / "take.parquet"
    tab.to_parquet(path, index=False)
    st = tab["label_status"].to_numpy()
    valid = tab["valid"].to_numpy(bool)
    want = valid & np.isin(st, [LABEL_OK, LABEL_BRIDGED])
    assert 0 < want.sum() < valid.sum() < len(tab)
    t = read_table(path, label_ok_only=True).t
    assert len(t) == want.sum()
    np.testing.assert_array_equal(t, tab["t"].to_numpy()[want])
    # the current callers: every valid row, flagged ones included
    all_rows = read_table(path)
    t_all, B_all = all_rows.t, all_rows.B
    assert len(t_all) == valid.sum() and B_all.shape == (valid.sum(), 1, 3)
    # the flags and standard deviations of the rows returned
    d = read_table(path)
    assert d.flags_known and len(d.t) == valid.sum()
    np.testing.assert_array_equal(d.label_flagged, st[valid] == LABEL_UNCERTAIN)
    np.testing.assert_array_equal(d.label_ok, want[valid])
    np.testing.assert_array_equal(d.label_status, st[valid])
    np.testing.assert_allclose(d.q_sd[d.label_flagged], 5.0)
    np.testing.assert_allclose(d.q_sd[~d.label_flagged], 0.1)
    ok = read_table(path, label_ok_only=True)
    assert len(ok.t) == want.sum() and not ok.label_flagged.any()


def test_an_older_table_without_label_columns_still_loads(tmp_path):
    tab = _table(status=False)
    assert not {"label_status", "label_ok", "q1_1_sd"} & set(tab.columns)
    path = tmp_path / "old.parquet"
    tab.to_parquet(path, index=False)
    valid = tab["valid"].to_numpy(bool)
    d = read_table(path)
    assert not d.flags_known and d.label_flagged is None and d.label_status is None
    assert d.label_ok.all() and len(d.t) == valid.sum()
    assert d.q_sd.shape == d.q.shape and np.isnan(d.q_sd).all()
    t = read_table(path, label_ok_only=True).t
    assert len(t) == valid.sum()
    # and so does one of the processed tables that have label_ok but no label_status
    tab2 = _table(status=False)
    tab2["label_ok"] = tab2["truth_ok"]
    tab2.to_parquet(path, index=False)
    d2 = read_table(path)
    assert not d2.flags_known and d2.label_ok.all() and len(d2.t) == valid.sum()


def test_read_table_names_the_file_of_a_bad_table(tmp_path):
    path = tmp_path / "bad.parquet"
    _table().drop(columns=["t"]).to_parquet(path, index=False)
    with pytest.raises(InputError, match=r"bad\.parquet"):
        read_table(path)


def test_table_arrays_equal_the_column_by_column_reference(tmp_path):
    """table_arrays against learn's arrays_from_table and a plain column loop."""
    from hallnb.learn.strainnet import arrays_from_table

    t, B, q = _arrays(300, 3, seed=4)
    B[5:9, 1], q[40:50, 2] = np.nan, np.nan  # a sensor error, a gap in the labels
    tab = training_table(t, B, q, label_status=np.zeros(300, np.int8))
    assert 0 < tab["valid"].sum() < len(tab)
    tab = tab.iloc[np.random.default_rng(1).permutation(len(tab))]  # out of time order
    valid = tab[tab["valid"].to_numpy(bool)]
    fields = [[f"B{i}_{a}" for a in "xyz"] for i in (1, 2, 3)]
    strains = [[f"q{i}_{a}" for a in (1, 2, 3)] for i in (1, 2, 3)]
    t, B, q = arrays_from_table(valid, fields, strains, "t")
    d = table_arrays(tab)
    np.testing.assert_array_equal(d.t, t)
    np.testing.assert_array_equal(d.B, B)
    np.testing.assert_array_equal(d.q, q)
    kept = table_arrays(tab, sort=False)
    np.testing.assert_array_equal(kept.t, valid["t"].to_numpy())
    loop = np.array(
        [[[row[f"q{i}_{a}"] for a in (1, 2, 3)] for i in (1, 2, 3)] for _, row in tab.iterrows()]
    )
    np.testing.assert_array_equal(table_strains(tab), loop)
    tab.to_parquet(tmp_path / "t.parquet", index=False)
    np.testing.assert_array_equal(read_table(tmp_path / "t.parquet").B, B)
    with pytest.raises(InputError, match="strain columns"):
        table_strains(tab[["t"]])


def test_train_strainnet_leaves_the_rows_out_of_training_and_validation_only():
    t, B, q = _arrays(600)
    rows = np.ones(len(t), bool)
    rows[::5] = False
    split = time_ordered_split(len(t))
    net, sp = train_strainnet(B[:, 0], q[:, 0], epochs=2, train_rows=rows)
    assert sp == split  # the split is over every row: the test block keeps them all
    assert net.history.n_train == rows[split.train].sum()
    assert net.history.n_val == rows[split.val].sum()
    # a flagged label far off changes nothing: it is not trained on
    q2 = q.copy()
    q2[~rows] += 1e3
    net2, _ = train_strainnet(B[:, 0], q2[:, 0], epochs=2, train_rows=rows)
    np.testing.assert_array_equal(net2.predict(B[:50, 0]), net.predict(B[:50, 0]))
    with pytest.raises(InputError, match="train_rows"):
        train_strainnet(B[:, 0], q[:, 0], epochs=1, train_rows=rows[:-1])
    with pytest.raises(InputError, match="train_rows"):
        train_strainnet(B[:, 0], q[:, 0], epochs=1, train_rows=np.zeros(len(t), bool))


def test_training_row_counts_say_what_was_left_out():
    rows = np.ones(100, bool)
    rows[[3, 50, 80, 90, 95]] = False
    split = time_ordered_split(100)
    c = pipeline.training_row_counts(rows, split)
    assert c == {
        "valid": 100,
        "trained": 70 - 2 + 15 - 1,
        "left_out_flagged": 3,
        "test_block": 15,
        "test_block_flagged": 2,
    }
    assert "3 of 100" in pipeline.training_rows_text(c)


def test_train_rig_and_its_scores_use_the_flags(tmp_path):
    tabs = {"a": _table(500, seed=0), "b": _table(300, seed=5)}
    rig = R.Rig(
        "rig",
        tmp_path / "rig",
        None,
        (R.Take("a", tmp_path / "a", None), R.Take("b", tmp_path / "b", None)),
        (),
    )
    model = R.train_rig(rig, tabs, tmp_path / "out", epochs=2, time_limit=30.0)
    valid = np.concatenate([tb["valid"].to_numpy(bool) for tb in tabs.values()])
    ok = np.concatenate([tb["label_ok"].to_numpy(bool) for tb in tabs.values()])[valid]
    st = np.concatenate([tb["label_status"].to_numpy() for tb in tabs.values()])[valid]
    assert len(model.B) == valid.sum()
    np.testing.assert_array_equal(model.label_ok, ok)
    np.testing.assert_array_equal(model.label_flagged, st == LABEL_UNCERTAIN)
    sp = model.split
    n_block = len(range(*sp.train.indices(sp.n)))
    assert model.net.nets[0].history.n_train == ok[sp.train].sum() < n_block
    assert model.net.nets[0].history.n_val == ok[sp.val].sum()
    assert model.training_rows == pipeline.training_row_counts(ok, sp)


def test_strain_errors_from_files_reads_the_flags_of_the_processed_table(tmp_path):
    n = 200
    tab = _table(n)
    rig = R.Rig("rig", tmp_path / "rig", None, (), (R.Take("cs-y", tmp_path / "cs-y", None),))
    o = R.rig_outputs(tmp_path / "out", rig)
    for d in (o.groundtruth, o.predictions, o.processed):
        d.mkdir(parents=True, exist_ok=True)
    t_us = R._t_us_printed(tab["t"].to_numpy())
    gt = pd.DataFrame({"seq": np.arange(n), "t_us": t_us, "t_mocap_s": tab["t"]})
    pr = gt.copy()
    for k in (1, 2, 3):
        gt[f"q1_k{k}"] = tab[f"q1_{k}"]
        pr[f"q1_k{k}"] = tab[f"q1_{k}"] + 0.5
    pr.loc[tab["label_status"] == LABEL_UNCERTAIN, "q1_k2"] += 20.0
    gt["status"] = np.where(tab["valid"], "ok", "no_mocap")
    gt.to_csv(o.groundtruth / "cs-y.csv", index=False)
    pr.to_csv(o.predictions / "cs-y.csv", index=False)
    # without the processed table: flags unknown
    plain = R.strain_errors_from_files(rig, tmp_path / "out")
    assert list(plain["take"].unique()) == ["cs-y"] and plain["label_flagged"].isna().all()
    tab.to_parquet(o.processed / "cs-y.parquet", index=False)
    errs = R.strain_errors_from_files(rig, tmp_path / "out")
    assert list(errs["take"].unique()) == ["cs-y", "cs-y (unflagged labels)"]
    valid = tab["valid"].to_numpy(bool)
    flagged = tab["label_status"].to_numpy()[valid] == LABEL_UNCERTAIN
    np.testing.assert_allclose(errs[errs["take"] == "cs-y"]["label_flagged"], flagged.mean())
    un = errs[errs["take"] == "cs-y (unflagged labels)"]
    np.testing.assert_allclose(un["max_abs"], 0.5, rtol=1e-9)
    assert (un["n"] == (~flagged).sum()).all()


def test_ensure_models_trains_on_the_rows_whose_label_is_ok(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(pipeline, "sizes", lambda segments, quick: pipeline.Sizes(20.0, 5.0))
    path = pipeline.ensure_models(1, data_dir=tmp_path, epochs=2, time_limit=20.0)
    take = tmp_path / "takes" / pipeline.sim_take_name(1, "train", pipeline.take_seed(0, "train"))
    table = pipeline.processed_path(take, tmp_path)
    tab = pd.read_parquet(table)
    valid = tab["valid"].to_numpy(bool)
    n_all = time_ordered_split(valid.sum()).sizes()[0]
    assert load_strainnet(path)[0].history.n_train == n_all  # nothing flagged yet
    # the ground-truth stage flags every 4th row: they are left out of training
    st = np.where(np.arange(len(tab)) % 4 == 0, LABEL_UNCERTAIN, LABEL_OK).astype(np.int8)
    tab["label_status"] = st
    tab["label_ok"] = tab["truth_ok"] & (st == LABEL_OK)
    tab.to_parquet(table, index=False)
    capsys.readouterr()
    pipeline.ensure_models(1, data_dir=tmp_path, epochs=2, time_limit=20.0, force=True)
    ok = tab["label_ok"].to_numpy(bool)[np.argsort(tab["t"].to_numpy(), kind="stable")]
    ok = ok[valid[np.argsort(tab["t"].to_numpy(), kind="stable")]]
    split = time_ordered_split(len(ok))
    hist = load_strainnet(path)[0].history
    assert hist.n_train == ok[split.train].sum() < n_all
    assert hist.n_val == ok[split.val].sum()
    left = (~ok[split.train]).sum() + (~ok[split.val]).sum()
    assert f"{left} of {len(ok)} valid rows left out" in capsys.readouterr().out


def _device_run(flags=True, program="cs-y", truth_net=False):
    """A DeviceRun of synthetic takes: labels = truth, plus 40 rad/m on the flagged rows;
    with ``truth_net``, a second network trained on the truth stands for the truth-trained
    one."""
    from hallnb.evaluation.strainnet import DeviceRun, TakeArrays

    def take(name, n, seed):
        t, B, q_truth = _arrays(n, 1, seed)
        flagged = np.zeros(n, bool)
        flagged[np.random.default_rng(seed).choice(n, n // 10, replace=False)] = True
        q = q_truth.copy()
        q[flagged] += 40.0
        return TakeArrays(name, t, B, q, q_truth, None, ~flagged, flagged if flags else None, None)

    train = take("train", 600, 0)
    net, split = train_strainnet(train.B, train.q_truth, epochs=3, train_rows=train.label_ok)
    tests = {program: take(program, 300, 7)}
    net_t = None
    if truth_net:
        net_t, _ = train_strainnet(train.B, train.q_truth, epochs=2, seed=1)
    counts = pipeline.training_row_counts(train.label_ok, split)
    return DeviceRun(1, train, split, net, "m.npz", net_t, None, tests, counts)


def test_evaluate_device_scores_against_the_truth_first_and_without_flagged_labels():
    run = _device_run()
    df = evaluate_device(run)
    d = df[(df.data == "new experiment: cs-y") & (df.network == "mocap-trained")]
    assert list(d.reference.unique()) == ["truth", "mocap", "mocap (unflagged labels)"]
    test = run.tests["cs-y"]
    q_hat = run.net.predict(test.B)
    np.testing.assert_allclose(d[d.reference == "mocap"].label_flagged, test.label_flagged.mean())
    keep = ~test.label_flagged
    ref = strain_errors(test.q[keep], q_hat[keep])
    un = d[d.reference == "mocap (unflagged labels)"].set_index("axis")
    np.testing.assert_allclose(un["p99_abs"].to_numpy(), ref["p99_abs"].to_numpy(), rtol=1e-12)
    np.testing.assert_allclose(un["max_abs"].to_numpy(), ref["max_abs"].to_numpy(), rtol=1e-12)
    # the flagged labels make the maximum against mocap, not the network
    assert (d[d.reference == "mocap"].max_abs > 30).all() and (un.max_abs < 30).all()
    tr = df[(df.data == "new experiment: cs-y") & (df.network == "none (tracking)")]
    assert list(tr.reference) == ["truth"] * 3 + ["truth (unflagged labels)"] * 3
    np.testing.assert_allclose(tr[tr.reference == "truth (unflagged labels)"].max_abs, 0.0)
    # the test split is scored on every row of the test block, flagged ones included
    ts = df[(df.data == "test split") & (df.reference == "mocap")]
    f = run.train.label_flagged[run.split.test]
    np.testing.assert_allclose(ts.label_flagged, f.mean())
    assert (ts.n == len(f)).all()
    # a take whose table does not flag its labels: the fraction is unknown, no second row
    old = evaluate_device(_device_run(flags=False))
    assert not old.reference.str.contains("unflagged").any() and old.label_flagged.isna().all()


def test_error_numbers_and_paper_numbers_of_one_comparison():
    k = np.arange(1.0, 101.0)
    qt = np.zeros((100, 1, 3))
    qp = np.stack([k, -2 * k, 3 * k], 1)[:, None, :]  # |e| = 1..100 times 1, 2, 3
    flagged = np.zeros(100, bool)
    flagged[:25] = True
    df = error_rows({"a": (qt, qp, flagged), "b": (qt, qp)}, unflagged=False)
    a = error_numbers(df[df.case == "a"])
    np.testing.assert_allclose(a["max"], [100, 200, 300])
    np.testing.assert_allclose(a["mean"], [50.5, 101, 151.5])
    np.testing.assert_allclose(a["median"], [50.5, 101, 151.5])
    np.testing.assert_allclose(a["p95"], np.array([1, 2, 3]) * (1 + 0.95 * 99))
    np.testing.assert_allclose(a["rmse"], np.array([1, 2, 3]) * np.sqrt(np.mean(k**2)))
    assert a["unit"] == "rad/m" and a["label_flagged"] == 0.25
    assert "label_flagged" not in error_numbers(df[df.case == "b"])  # flags unknown
    p = paper_numbers(df[df.case == "a"], "three segments")
    assert p["strain_error_max"] == {
        "ours": [100.0, 200.0, 300.0],
        "paper": list(STRAIN_ERRORS["three segments"].max_abs),
        "unit": "rad/m",
    }
    assert p["strain_error_mean"]["paper"] == list(STRAIN_ERRORS["three segments"].mean_abs)
    with pytest.raises(InputError, match="case"):
        paper_numbers(df, "two segments")


def test_comparison_picks_one_row_per_axis_and_the_headline_is_the_papers():
    run = _device_run(program="twist-circle")
    df = evaluate_device(run)
    d = run.tests["twist-circle"]
    q_hat = run.net.predict(d.B)
    c = comparison(df, "new experiment: twist-circle", "mocap-trained", "truth")
    assert list(c.index) == ["torsion", "bending y", "bending z"]
    ref = strain_errors(d.q_truth, q_hat)
    np.testing.assert_allclose(c["mean_abs"], ref["mean_abs"], rtol=1e-12)
    np.testing.assert_allclose(c["p99_abs"], ref["p99_abs"], rtol=1e-12)
    assert comparison(df, "new experiment: twist-circle", "truth-trained").empty
    vs, head = headline_comparison(df, 1)
    mocap = strain_errors(d.q, q_hat)
    np.testing.assert_allclose(head["max_abs"], mocap["max_abs"], rtol=1e-12)
    np.testing.assert_allclose(vs["max_abs ours"], mocap["max_abs"], rtol=1e-12)
    np.testing.assert_allclose(vs["max_abs paper"], STRAIN_ERRORS["one segment"].max_abs)


class _Flags:
    """A stand-in network whose out-of-range flags are given."""

    def __init__(self, flags):
        self.flags = np.asarray(flags, bool)

    def out_of_range(self, B):
        assert len(B) == len(self.flags)
        return self.flags


def test_out_of_range_fraction_counts_samples_with_any_sensor_out():
    flags = [[False, False], [True, False], [False, True], [False, False]]
    assert out_of_range_fraction(_Flags(flags), np.zeros((4, 2, 3))) == 0.5
    assert out_of_range_fraction(_Flags([[False]] * 3), np.zeros((3, 1, 3))) == 0.0


def test_device_results_name_every_comparison_and_the_headline():
    run = _device_run(program="twist-circle", truth_net=True)
    df = evaluate_device(run)
    res = device_results(df, run)
    _, head = headline_comparison(df, 1)
    assert res["strain_error_max"]["ours"] == head["max_abs"].tolist()
    assert res["strain_error_mean"]["ours"] == head["mean_abs"].tolist()
    assert set(res["new_twist-circle"]) == {
        "mocap_net_vs_mocap",
        "mocap_net_vs_mocap_unflagged",
        "mocap_net_vs_truth",
        "truth_net_vs_mocap",
        "truth_net_vs_mocap_unflagged",
        "truth_net_vs_truth",
        "tracking_vs_truth",
        "tracking_vs_truth_unflagged",
    }
    g = df[(df.data == "test split") & (df.network == "truth-trained") & (df.reference == "truth")]
    assert res["test_split"]["truth_net_vs_truth"]["p95"] == g.p95_abs.tolist()
    # the tracking against the truth over the unflagged labels: the labels are the truth there
    np.testing.assert_allclose(res["new_twist-circle"]["tracking_vs_truth_unflagged"]["max"], 0)
    assert res["samples_train"] == len(run.train.t) and res["model_path"] == "m.npz"
    assert res["training_rows"] == run.training_rows
    d = run.tests["twist-circle"]
    ood = float(run.net.out_of_range(d.B).any(axis=-1).mean())
    assert res["new_experiment_out_of_range_fraction"] == {"twist-circle": ood}
    assert list(results_by_device({1: df}, {1: run})) == ["one_segment"]


def test_summary_table_rows_are_the_comparisons_and_skip_a_missing_truth_net():
    run = _device_run(program="twist-circle", truth_net=True)
    df = evaluate_device(run)
    s = summary_table({1: df}, {1: run})
    assert len(s) == 4 and (s.case == "one segment").all()
    c = comparison(df, "new experiment: twist-circle", "truth-trained", "truth")
    row = s[s.what.str.startswith("truth-trained")].iloc[0]
    assert row["mean torsion"] == c.loc["torsion", "mean_abs"]
    assert row["p99 bending z"] == c.loc["bending z", "p99_abs"]
    t = comparison(df, "test split")
    row = s[s.what.str.startswith("test split")].iloc[0]
    assert row["max bending y"] == t.loc["bending y", "max_abs"]
    assert row["label_flagged"] == t.label_flagged.iloc[0]
    plain = _device_run(program="twist-circle")
    s2 = summary_table({1: evaluate_device(plain)}, {1: plain})
    assert len(s2) == 3 and not s2.what.str.startswith("truth-trained").any()


def test_a_rigs_scores_are_the_error_rows_of_its_test_split_and_takes(tmp_path):
    tabs = {"a": _table(500, seed=0), "cs-y": _table(300, seed=5)}
    rig = R.Rig(
        "rig",
        tmp_path / "rig",
        None,
        (R.Take("a", tmp_path / "a", None),),
        (R.Take("cs-y", tmp_path / "cs-y", None),),
    )
    model = R.train_rig(rig, tabs, tmp_path / "out", epochs=2, time_limit=30.0)
    err, ood = evaluate_rig_model(model, {"cs-y": tabs["cs-y"]})
    assert list(err.data.unique()) == [
        "test split",
        "test split (unflagged labels)",
        "test take: cs-y",
        "test take: cs-y (unflagged labels)",
    ]
    d = table_arrays(tabs["cs-y"], sort=False)
    q_hat = model.net.predict(d.B)
    ref = error_rows({"x": (d.q, q_hat, d.label_flagged)})
    got = err[err.data.str.startswith("test take")]
    np.testing.assert_allclose(got["p99_abs"], ref["p99_abs"], rtol=1e-12)
    np.testing.assert_allclose(got["label_flagged"], ref["label_flagged"], rtol=1e-12)
    te = model.split.test
    ts = strain_errors(model.q[te], model.net.predict(model.B[te]))
    np.testing.assert_allclose(err[err.data == "test split"]["mean_abs"], ts["mean_abs"])
    assert ood == {"cs-y": out_of_range_fraction(model.net, d.B)}
    # the test takes pooled: two copies of one take give that take's numbers
    pooled = pooled_take_errors(model.net, [tabs["cs-y"], tabs["cs-y"]])
    np.testing.assert_allclose(pooled["max_abs"], ref["max_abs"], rtol=1e-12)
    np.testing.assert_allclose(pooled["median_abs"], ref["median_abs"], rtol=1e-12)
    assert list(pooled.case.unique()) == ["", " (unflagged labels)"]
    head = rig_headline(pooled, "one segment", ood)
    assert list(head) == [
        "strain_error_max",
        "strain_error_mean",
        "new_experiment_out_of_range_fraction",
        "new_experiment_errors",
    ]
    assert list(head["new_experiment_errors"]) == ["all labels", "unflagged labels"]
    assert head["strain_error_mean"]["ours"] == pooled[pooled.case == ""].mean_abs.tolist()
