"""Label flags of the processed table in training and in the scores: the training filter
(``valid & label_ok``), the robust error figures, the flagged fraction, and notebook 04's
training and scores of a rig (hallnb.face.pipeline.train_rig, hallnb.face.steps_04) on
hand-made tables whose labels are the truth plus 40 rad/m where flagged."""

from __future__ import annotations

import os

import numpy as np
import pandas as pd
import pytest

from hallnb.data.markerfit import LABEL_BRIDGED, LABEL_NONE, LABEL_OK, LABEL_UNCERTAIN
from hallnb.data.tables import read_table, table_arrays, table_strains
from hallnb.data.takes import training_table
from hallnb.errors import InputError
from hallnb.face import pipeline, steps_04
from hallnb.learn import (
    read_strainnet,
    time_ordered_split,
    train_strainnet,
    training_row_counts,
    training_rows_text,
)
from hallnb.learn.metrics import compare_with_paper, error_rows, strain_errors
from hallnb.paper import STRAIN_ERRORS
from tests.rigs import table_rig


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
    assert d.label_status is not None and len(d.t) == valid.sum()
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
    assert d.label_flagged is None and d.label_status is None
    assert d.label_ok.all() and len(d.t) == valid.sum()
    assert d.q_sd.shape == d.q.shape and np.isnan(d.q_sd).all()
    t = read_table(path, label_ok_only=True).t
    assert len(t) == valid.sum()
    # and so does one of the processed tables that have label_ok but no label_status
    tab2 = _table(status=False)
    tab2["label_ok"] = tab2["truth_ok"]
    tab2.to_parquet(path, index=False)
    d2 = read_table(path)
    assert d2.label_status is None and d2.label_ok.all() and len(d2.t) == valid.sum()


def test_read_table_names_the_file_of_a_bad_table(tmp_path):
    path = tmp_path / "bad.parquet"
    _table().drop(columns=["t"]).to_parquet(path, index=False)
    with pytest.raises(InputError, match=r"bad\.parquet"):
        read_table(path)


def test_table_arrays_equal_the_column_by_column_reference(tmp_path):
    """table_arrays and table_strains against plain column loops."""
    t, B, q = _arrays(300, 3, seed=4)
    B[5:9, 1], q[40:50, 2] = np.nan, np.nan  # a sensor error, a gap in the labels
    tab = training_table(t, B, q, label_status=np.zeros(300, np.int8))
    assert 0 < tab["valid"].sum() < len(tab)
    tab = tab.iloc[np.random.default_rng(1).permutation(len(tab))]  # out of time order
    valid = tab[tab["valid"].to_numpy(bool)]
    fields = [[f"B{i}_{a}" for a in "xyz"] for i in (1, 2, 3)]
    strains = [[f"q{i}_{a}" for a in (1, 2, 3)] for i in (1, 2, 3)]
    ref = valid.sort_values("t", kind="stable")
    t = ref["t"].to_numpy(dtype=float)
    B = np.stack([ref[g].to_numpy(dtype=float) for g in fields], axis=1)
    q = np.stack([ref[g].to_numpy(dtype=float) for g in strains], axis=1)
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
    c = training_row_counts(rows, split)
    assert c == {
        "valid": 100,
        "trained": 70 - 2 + 15 - 1,
        "left_out_flagged": 3,
        "test_block": 15,
        "test_block_flagged": 2,
    }
    assert "3 of 100" in training_rows_text(c)


# ----------------------------------------------------------------- a rig of hand-made tables
def _labelled(n, seed, n_seg=1):
    """A take's table whose labels are the truth plus 40 rad/m where flagged (NaN where
    there is none; stated standard deviation 5 rad/m flagged, 0.1 else), and its truth."""
    t, B, q_true = _arrays(n, n_seg, seed)
    st = _status(n, seed + 1)
    q = q_true.copy()
    q[st == LABEL_UNCERTAIN] += 40.0
    q[st == LABEL_NONE] = np.nan
    sd = np.where((st == LABEL_UNCERTAIN)[:, None, None], 5.0, 0.1) * np.ones(q.shape)
    return training_table(t, B, q, seq=np.arange(n), q_sd=sd, label_status=st), q_true


TAKES = {"a": ("train", 500, 0), "b": ("train", 300, 5), "cs-y": ("test", 300, 7),
         "twist-circle": ("test", 200, 9)}  # fmt: skip


def _make_rig(root, takes=TAKES, truth=tuple(TAKES)):
    made = {name: _labelled(n, seed) for name, (_, n, seed) in takes.items()}
    tables = {name: (takes[name][0], tab) for name, (tab, _) in made.items()}
    truths = {name: made[name][1] for name in truth}
    rig, out = table_rig(root, tables, truths=truths)
    return rig, out, {k: v[0] for k, v in made.items()}, truths


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """The rig of :data:`TAKES` with truth, its networks (2 epochs) and their scores."""
    rig, out, tables, truths = _make_rig(tmp_path_factory.mktemp("rig"))
    model = pipeline.train_rig(rig, pipeline.rig_tables(rig, out), out, epochs=2, time_limit=30.0)
    scored, errors = steps_04.score({"rig": model}, out)
    return rig, out, tables, truths, model, scored, errors


def _valid(tab):
    return table_arrays(tab)


def test_train_rig_trains_on_the_rows_whose_label_is_ok_and_says_what_it_left_out(trained):
    rig, out, tables, _, model, _, _ = trained
    parts = [_valid(tables[n]) for n in ("a", "b")]  # the training takes, by name
    ok = np.concatenate([p.label_ok for p in parts])
    assert len(model.B) == sum(len(p.t) for p in parts) == len(ok)
    np.testing.assert_array_equal(model.t, np.concatenate([p.t for p in parts]))
    np.testing.assert_array_equal(model.label_ok, ok)
    flagged = np.concatenate([p.label_status for p in parts]) == LABEL_UNCERTAIN
    np.testing.assert_array_equal(model.label_flagged, flagged)
    assert model.takes == (("a", len(parts[0].t)), ("b", len(parts[1].t)))
    sp = model.split
    hist = model.net.nets[0].history
    assert hist.n_train == ok[sp.train].sum() < len(range(*sp.train.indices(sp.n)))
    assert hist.n_val == ok[sp.val].sum()
    assert model.training_rows == training_row_counts(ok, sp)
    left = (~ok[sp.train]).sum() + (~ok[sp.val]).sum()
    assert f"{left} of {len(ok)} valid rows left out" in model.text()
    assert model.options == {"seed": 0, "epochs": 2, "time_limit": 30.0}
    assert model.path == pipeline.rig_outputs(rig, out).model
    saved = read_strainnet(model.path)
    np.testing.assert_array_equal(saved.predict(model.B[:20]), model.net.predict(model.B[:20]))
    meta = saved.nets[0].metadata["trained_on"]
    assert {k: meta[k] for k in ("rig", "takes", "labels", "source")} == {
        "rig": "rig", "takes": ["a", "b"], "labels": "mocap", "source": "rig: recorded takes a, b"
    }  # fmt: skip


def test_load_model_trains_where_missing_or_older_than_the_tables(tmp_path, capsys):
    rig, out, tables, _ = _make_rig(tmp_path, {"a": ("train", 400, 0)}, ())
    path = pipeline.rig_outputs(rig, out).processed / "a.parquet"
    tab = tables["a"].assign(label_status=LABEL_OK)
    tab["label_ok"] = tab["truth_ok"]
    tab.to_parquet(path, index=False)  # nothing flagged
    net = pipeline.load_model(rig, out)
    assert "no current networks" in capsys.readouterr().out
    valid = tab["valid"].to_numpy(bool)
    assert net.nets[0].history.n_train == time_ordered_split(valid.sum()).sizes()[0]
    model_file = pipeline.rig_outputs(rig, out).model
    stamp = model_file.stat().st_mtime_ns
    pipeline.load_model(rig, out)  # current: read, not trained
    assert "training" not in capsys.readouterr().out and model_file.stat().st_mtime_ns == stamp
    # notebook 03 flags every 4th row: a newer table, the networks are trained again without them
    st = np.where(np.arange(len(tab)) % 4 == 0, LABEL_UNCERTAIN, LABEL_OK).astype(np.int8)
    tab["label_status"] = st
    tab["label_ok"] = tab["truth_ok"] & (st == LABEL_OK)
    tab.to_parquet(path, index=False)
    os.utime(path, ns=(stamp + 10**9, stamp + 10**9))
    net = pipeline.load_model(rig, out)
    assert "training them" in capsys.readouterr().out
    ok = tab["label_ok"].to_numpy(bool)[valid]
    split = time_ordered_split(len(ok))
    assert net.nets[0].history.n_train == ok[split.train].sum() < split.sizes()[0]
    assert net.nets[0].history.n_val == ok[split.val].sum()


def test_score_reads_the_flags_of_the_processed_tables(trained):
    _, _, tables, _, model, scored, errors = trained
    d = _valid(tables["cs-y"])
    s = scored["rig", "cs-y"]
    np.testing.assert_array_equal(s.q, d.q)
    np.testing.assert_array_equal(s.q_hat, model.net.predict(d.B))
    np.testing.assert_array_equal(s.q_sd, d.q_sd)
    e = errors[(errors.data == "cs-y") & (errors.segment == "all")]
    assert list(e.reference.unique()) == ["mocap", "mocap (unflagged labels)"]
    np.testing.assert_allclose(e[e.reference == "mocap"].label_flagged, d.label_flagged.mean())
    keep = ~d.label_flagged
    ref = strain_errors(d.q[keep], s.q_hat[keep])
    un = e[e.reference == "mocap (unflagged labels)"].set_index("axis")
    for col in ("max_abs", "mean_abs", "p99_abs", "rmse", "n"):
        np.testing.assert_allclose(un[col].to_numpy(), ref[col].to_numpy(), rtol=1e-12)
    assert (un["n"] == keep.sum()).all() and (un["label_flagged"] == 0).all()
    # the flagged labels (40 rad/m off) make the maximum against mocap, not the network
    assert (e[e.reference == "mocap"].max_abs > 30).all() and (un.max_abs < 30).all()


def test_truth_scores_against_the_truth_first_and_without_flagged_labels(trained, capsys):
    from hallnb.evaluation.strainnet import truth_scores

    rig, _, tables, truths, model, scored, _ = trained
    truth = truth_scores([rig], {"rig": model}, scored)
    e = truth.errors[truth.errors.segment == "all"]
    d = _valid(tables["cs-y"])
    q_true = truths["cs-y"][tables["cs-y"]["valid"].to_numpy(bool)]
    np.testing.assert_array_equal(truth.q_truth["rig", "cs-y"], q_true)
    s = scored["rig", "cs-y"]
    got = e[(e.data == "cs-y") & (e.network == "mocap-trained")]
    assert list(got.reference.unique()) == ["truth"]
    ref = strain_errors(q_true, s.q_hat)
    np.testing.assert_allclose(got.p99_abs, ref.p99_abs, rtol=1e-12)
    np.testing.assert_allclose(got.max_abs, ref.max_abs, rtol=1e-12)
    # the tracking against the truth: the labels are the truth where they are not flagged
    tr = e[(e.data == "cs-y") & (e.network == "none (tracking)")]
    assert list(tr.reference) == ["truth"] * 3 + ["truth (unflagged labels)"] * 3
    np.testing.assert_allclose(tr[tr.reference == "truth"].max_abs, 40.0, rtol=1e-12)
    np.testing.assert_allclose(tr[tr.reference == "truth (unflagged labels)"].max_abs, 0.0)
    np.testing.assert_allclose(tr.label_flagged.iloc[0], d.label_flagged.mean())
    # the twin trained on the true strains of the same rows, split and options
    tw = e[(e.data == "cs-y") & (e.network == "truth-trained")]
    assert list(tw.reference.unique()) == ["truth", "mocap", "mocap (unflagged labels)"]
    q_t = truth.nets["rig"].predict(s.B)
    np.testing.assert_allclose(tw[tw.reference == "truth"].mean_abs,
                               strain_errors(q_true, q_t).mean_abs, rtol=1e-12)  # fmt: skip
    assert truth.nets["rig"].nets[0].history.epochs <= 2
    # the test split: the true strains of the training rows' test block, flagged ones kept
    te = model.split.test
    q_train = np.concatenate([truths[n][tables[n]["valid"].to_numpy(bool)] for n in ("a", "b")])
    np.testing.assert_array_equal(truth.q_truth["rig", "test split"], q_train[te])
    ts = e[(e.data == "test split") & (e.network == "mocap-trained")]
    assert (ts.n == len(model.t[te])).all()
    # the test takes pooled: the takes one after the other
    pooled = np.concatenate([truth.q_truth["rig", t] for t in ("cs-y", "twist-circle")])
    np.testing.assert_array_equal(truth.q_truth["rig", steps_04.ALL_TEST], pooled)
    # a rig without truth files: one line, no rows
    capsys.readouterr()
    plain, out2, _, _ = _make_rig(trained[1].parent / "plain", truth=())
    m2 = pipeline.train_rig(plain, pipeline.rig_tables(plain, out2), out2, epochs=1)
    none = truth_scores([plain], {"rig": m2}, steps_04.score({"rig": m2}, out2)[0])
    assert none.errors.empty and none.nets == {"rig": None}
    assert "no take has a truth file" in capsys.readouterr().out


def test_error_numbers_of_one_comparison_and_the_papers_beside_them(trained):
    k = np.arange(1.0, 101.0)
    qt = np.zeros((100, 1, 3))
    qp = np.stack([k, -2 * k, 3 * k], 1)[:, None, :]  # |e| = 1..100 times 1, 2, 3
    flagged = np.zeros(100, bool)
    flagged[:25] = True
    df = error_rows({"a": (qt, qp, flagged), "b": (qt, qp)}, unflagged=False)
    a = steps_04.error_numbers(df[df.case == "a"])
    np.testing.assert_allclose(a["max"], [100, 200, 300])
    np.testing.assert_allclose(a["mean"], [50.5, 101, 151.5])
    np.testing.assert_allclose(a["median"], [50.5, 101, 151.5])
    np.testing.assert_allclose(a["p95"], np.array([1, 2, 3]) * (1 + 0.95 * 99))
    np.testing.assert_allclose(a["p99"], np.array([1, 2, 3]) * (1 + 0.99 * 99))
    np.testing.assert_allclose(a["rmse"], np.array([1, 2, 3]) * np.sqrt(np.mean(k**2)))
    assert a["unit"] == "rad/m" and a["label_flagged"] == 0.25
    assert "label_flagged" not in steps_04.error_numbers(df[df.case == "b"])  # flags unknown
    rig, _, _, _, model, scored, errors = trained
    _, res = steps_04.results([rig], {"rig": model}, scored, errors)
    one = res["one_segment"]
    _, head = steps_04.headline(rig, errors)
    assert one["strain_error_max"] == {
        "ours": head.max_abs.tolist(), "paper": list(STRAIN_ERRORS["one segment"].max_abs),
        "unit": "rad/m", "source": "rig: recorded takes twist-circle",
    }  # fmt: skip
    assert one["strain_error_mean"]["paper"] == list(STRAIN_ERRORS["one segment"].mean_abs)
    assert one["new_experiment"] == "twist-circle" and "three_segments" not in res


def test_the_headline_is_the_papers_new_experiment_else_the_test_takes_pooled(trained):
    rig, _, tables, _, model, _, errors = trained
    data, head = steps_04.headline(rig, errors)
    assert data == "twist-circle" and list(head.index) == ["torsion", "bending y", "bending z"]
    d = _valid(tables["twist-circle"])
    ref = strain_errors(d.q, model.net.predict(d.B))
    np.testing.assert_allclose(head["mean_abs"], ref["mean_abs"], rtol=1e-12)
    np.testing.assert_allclose(head["p99_abs"], ref["p99_abs"], rtol=1e-12)
    vs = compare_with_paper(head, "one segment")
    np.testing.assert_allclose(vs["max_abs ours"], ref["max_abs"], rtol=1e-12)
    np.testing.assert_allclose(vs["max_abs paper"], STRAIN_ERRORS["one segment"].max_abs)
    other = errors[errors.data != "twist-circle"]
    assert steps_04.headline(rig, other)[0] == steps_04.ALL_TEST
    assert steps_04.headline(rig, errors[errors.data == "cs-y"])[0] == "cs-y"
    assert steps_04.headline(rig, errors[errors.data == "test split"])[0] == "test split"


class _Flags:
    """A stand-in network: sensor 1's field x above zero is out of range, and so on."""

    def __init__(self, net):
        self.net = net

    def out_of_range(self, B):
        return np.asarray(B)[..., 0] > 2e-4

    def predict(self, B):
        return self.net.predict(B)


def test_out_of_range_fraction_counts_samples_with_any_sensor_out(trained):
    import dataclasses

    rig, _, _, _, model, scored, errors = trained
    stand_in = dataclasses.replace(model, net=_Flags(model.net))
    _, res = steps_04.results([rig], {"rig": stand_in}, scored, errors)
    got = res["rigs"]["rig"]["out_of_range_fraction"]
    assert list(got) == [d for r, d in scored if r == "rig"]
    for data, frac in got.items():
        B = scored["rig", data].B
        loop = np.mean([any(b[s, 0] > 2e-4 for s in range(B.shape[1])) for b in B])
        assert frac == pytest.approx(loop, rel=1e-12) and 0 < frac < 1


def test_results_name_every_comparison(trained):
    from hallnb.evaluation.strainnet import truth_results, truth_scores

    rig, _, _, _, model, scored, errors = trained
    truth = truth_scores([rig], {"rig": model}, scored)
    res = truth_results(truth, pd.DataFrame())
    assert set(res) == {"vs_truth"}
    got = res["vs_truth"]["rig"]["twist-circle"]
    assert {k for k in got if "segment" not in k} == {
        "none_vs_truth", "none_vs_truth_unflagged", "mocap-trained_vs_truth",
        "truth-trained_vs_truth", "truth-trained_vs_mocap", "truth-trained_vs_mocap_unflagged",
    }  # fmt: skip
    assert "mocap-trained_vs_truth.segment_1" in got
    np.testing.assert_allclose(got["none_vs_truth_unflagged"]["max"], 0.0)
    e = truth.errors
    g = e[(e.data == "test split") & (e.network == "truth-trained") & (e.reference == "truth")]
    g = g[g.segment == "all"]
    assert (
        res["vs_truth"]["rig"]["test split"]["truth-trained_vs_truth"]["max"] == g.max_abs.tolist()
    )
    _, r04 = steps_04.results([rig], {"rig": model}, scored, errors)
    entry = r04["rigs"]["rig"]
    assert set(entry["cs-y"]) == {"mocap", "mocap_unflagged", "mocap.segment_1",
                                  "mocap_unflagged.segment_1"}  # fmt: skip
    assert entry["samples_train"] == len(model.B) and entry["model_path"] == str(model.path)
    assert entry["training_rows"] == model.training_rows
    assert entry["source"] == "rig: recorded takes a, b, cs-y, twist-circle"


def test_summary_table_rows_are_the_comparisons_and_skip_a_missing_truth_net(trained, tmp_path):
    from hallnb.evaluation.strainnet import SUMMARY_ROWS, summary_table, truth_scores

    rig, _, _, _, model, scored, errors = trained
    truth = truth_scores([rig], {"rig": model}, scored)
    s = summary_table([rig], errors, truth, {"rig": "twist-circle"})
    assert list(s.what) == [w for w, *_ in SUMMARY_ROWS] and (s.rig == "rig").all()
    e = truth.errors[truth.errors.segment == "all"]
    c = e[(e.data == "twist-circle") & (e.network == "truth-trained") & (e.reference == "truth")]
    row = s[s.what.str.startswith("truth-trained")].iloc[0]
    assert row["mean torsion"] == c.set_index("axis").loc["torsion", "mean_abs"]
    assert row["p99 bending z"] == c.set_index("axis").loc["bending z", "p99_abs"]
    t = errors[(errors.data == "test split") & (errors.reference == "mocap")]
    t = t[t.segment == "all"].set_index("axis")
    row = s[s.what.str.startswith("test split")].iloc[0]
    assert row["max bending y"] == t.loc["bending y", "max_abs"]
    assert row["label_flagged"] == t.label_flagged.iloc[0]
    # the training takes without truth: no twin, no test split against the truth
    rig2, out2, _, _ = _make_rig(tmp_path, truth=("cs-y", "twist-circle"))
    m2 = pipeline.train_rig(rig2, pipeline.rig_tables(rig2, out2), out2, epochs=1)
    sc2, er2 = steps_04.score({"rig": m2}, out2)
    tr2 = truth_scores([rig2], {"rig": m2}, sc2)
    s2 = summary_table([rig2], er2, tr2, {"rig": "twist-circle"})
    assert len(s2) == 3 and not s2.what.str.startswith("truth-trained").any()
    assert tr2.nets == {"rig": None} and ("rig", "test split") not in tr2.q_truth


def test_a_rigs_scores_are_the_error_rows_of_its_test_split_and_takes(trained, tmp_path):
    _, _, tables, _, model, _, errors = trained
    assert list(dict.fromkeys(errors.data)) == [
        "test split", "cs-y", "twist-circle", steps_04.ALL_TEST
    ]  # fmt: skip
    for take in ("cs-y", "twist-circle"):
        d = _valid(tables[take])
        ref = error_rows({"mocap": (d.q, model.net.predict(d.B), d.label_flagged)},
                         per_segment=True)  # fmt: skip
        got = errors[errors.data == take]
        np.testing.assert_allclose(got["p99_abs"], ref["p99_abs"], rtol=1e-12)
        np.testing.assert_allclose(got["label_flagged"], ref["label_flagged"], rtol=1e-12)
    te = model.split.test
    ts = strain_errors(model.q[te], model.net.predict(model.B[te]))
    got = errors[(errors.data == "test split") & (errors.segment == "all")]
    got = got[got.reference == "mocap"]
    np.testing.assert_allclose(got["mean_abs"], ts["mean_abs"], rtol=1e-12)
    assert got["label_flagged"].notna().all()
    # the test takes pooled: two copies of one take give that take's numbers
    copies = {"a": TAKES["a"], "x": TAKES["cs-y"], "y": TAKES["cs-y"]}
    rig2, out2, _, _ = _make_rig(tmp_path, copies, truth=())
    m2 = pipeline.train_rig(rig2, pipeline.rig_tables(rig2, out2), out2, epochs=1)
    er2 = steps_04.score({"rig": m2}, out2)[1]
    pool, one = er2[er2.data == steps_04.ALL_TEST], er2[er2.data == "x"]
    for col in ("max_abs", "median_abs", "mean_abs", "rmse"):  # not p99: it interpolates
        np.testing.assert_allclose(pool[col].to_numpy(), one[col].to_numpy(), rtol=1e-12)
    assert (pool["n"].to_numpy() == 2 * one["n"].to_numpy()).all()
