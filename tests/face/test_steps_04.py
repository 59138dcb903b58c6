"""Notebook 04's training budget and options (hallnb.face.pipeline, steps_04.train) and a
rig's processed tables read back (hallnb.face.pipeline.rig_tables)."""

from __future__ import annotations

import numpy as np

from hallnb.data.takes import training_table
from hallnb.face import pipeline, steps_04
from tests.evaluation.test_label_scores import _labelled
from tests.rigs import table_rig


def test_the_training_budget_and_what_train_passes_on(tmp_path, capsys):
    assert pipeline.training_budget(1, True) == pipeline.training_budget(3, True) == 15
    assert pipeline.training_budget(1, False) == 150
    assert pipeline.training_budget(3, False) == 25
    assert pipeline.TRAIN_TIME_LIMIT_S == 900.0
    rig, out = table_rig(tmp_path, {"a": ("train", _labelled(300, 0)[0])})
    models = steps_04.train([rig], out, seed=2, epochs=3, time_limit_s=60)
    m = models["rig"]
    assert m.options == {"seed": 2, "epochs": 3, "time_limit": 60.0}
    assert m.net.nets[0].history.epochs <= 3
    said = capsys.readouterr().out
    assert "training 1 network(s) of rig: at most 3 epochs" in said and m.text() in said
    quick = steps_04.train([rig], out)["rig"]  # the budget and the safety net
    assert quick.options == {"seed": 0, "epochs": 15, "time_limit": pipeline.TRAIN_TIME_LIMIT_S}
    full = pipeline.train_rig(rig, pipeline.rig_tables(rig, out), out, quick=False, epochs=None)
    assert full.options["epochs"] == 150
    # the same seed, the same networks
    again = steps_04.train([rig], out, seed=2, epochs=3, time_limit_s=60)["rig"]
    np.testing.assert_array_equal(again.net.predict(m.B[:30]), m.net.predict(m.B[:30]))


def test_rig_tables_read_the_processed_tables_and_leave_out_a_failed_take(tmp_path, capsys):
    rng = np.random.default_rng(0)
    tabs = {}
    for name, n in (("a", 50), ("cs-y", 30), ("rotate", 20)):
        B, q = rng.normal(size=(n, 3, 3)) * 1e-3, rng.normal(size=(n, 3, 3))
        tabs[name] = training_table(np.arange(n) / 90.0, B, q)
    roles = {"a": "train", "cs-y": "test", "rotate": "test"}
    rig, out = table_rig(tmp_path, {k: (roles[k], v) for k, v in tabs.items()}, segments=3)
    o = pipeline.rig_outputs(rig, out)
    (o.processed / "rotate.parquet").unlink()
    o.failed("rotate").write_text("the field does not follow the tracked strains\n")
    got = pipeline.rig_tables(rig, out)
    assert list(got) == ["a", "cs-y"]  # training takes first; the failed take left out
    np.testing.assert_array_equal(got["cs-y"]["q3_2"], tabs["cs-y"]["q3_2"])
    assert "making it" not in capsys.readouterr().out  # nothing made again
    assert o.failed("rotate").is_file() and rig.manipulator.n_segments == 3


def test_rig_tables_make_them_again_where_a_take_is_newer(tmp_path, monkeypatch, capsys):
    import os

    tab = training_table(np.arange(20) / 90.0, np.zeros((20, 1, 3)), np.zeros((20, 1, 3)))
    rig, out = table_rig(tmp_path, {"a": ("train", tab), "b": ("test", tab)})
    calls = []
    monkeypatch.setattr(pipeline, "process_rig", lambda r, o: calls.append((r, o)))
    pipeline.rig_tables(rig, out)
    assert calls == [] and "making it" not in capsys.readouterr().out
    table = pipeline.rig_outputs(rig, out).processed / "b.parquet"
    later = table.stat().st_mtime_ns + 10**9
    os.utime(rig.test[0].path / "motive.csv", ns=(later, later))  # the take changed
    pipeline.rig_tables(rig, out)
    assert calls == [(rig, out)]  # every take of the rig, once
    assert (
        f"rig: no current ground truth under {table.parent}; making it" in capsys.readouterr().out
    )
