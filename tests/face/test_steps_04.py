"""Notebook 04's parameters resolved (hallnb.face.steps_04.settings) and a rig's processed
tables read back (hallnb.face.rigdata.rig_tables, rig_segments)."""

from __future__ import annotations

import numpy as np

from hallnb.data.takes import training_table
from hallnb.face import pipeline, steps_04
from hallnb.face import rigdata as R


def test_settings_fill_in_the_pipelines_defaults():
    s = steps_04.settings(quick=True, segments=[1, 3])
    assert s.segments == (1, 3)
    assert s.epochs == {1: 15, 3: 15} and s.time_limit_s == pipeline.TRAIN_TIME_LIMIT_S
    assert s.programs == {1: ["twist-circle"], 3: ["cs-y"]}
    full = steps_04.settings(quick=False, segments=3, seed=2, time_limit_s=60)
    assert full.segments == (3,) and full.seed == 2 and full.time_limit_s == 60.0
    assert full.epochs == {1: 150, 3: 25}
    assert full.programs[3] == list(pipeline.TEST_PROGRAMS[3])
    given = steps_04.settings(segments=(3.0,), epochs=4, test_programs=["combined"])
    assert given.epochs == {1: 4, 3: 4} and given.programs[3] == ["combined"]
    assert given.rig_epochs(3) == 4 and steps_04.settings().rig_epochs(2) == 15
    assert full.results() == {
        "quick": False,
        "seed": 2,
        "epochs": {"3": 25},
        "time_limit_s": 60.0,
        "truth_target": "pcas",
        "test_programs": {"3": list(pipeline.TEST_PROGRAMS[3])},
    }
    text = steps_04.settings_text(s)
    assert text.startswith("segments [1, 3]; LM, at most [15, 15] epochs per network")
    assert "{1: ['twist-circle'], 3: ['cs-y']}" in text


def test_rig_tables_read_the_processed_tables_and_count_the_segments(tmp_path, capsys):
    rig = R.Rig(
        "rig",
        tmp_path / "rig",
        None,
        (R.Take("a", tmp_path / "a", None),),
        (R.Take("cs-y", tmp_path / "cs-y", None),),
    )
    o = R.rig_outputs(tmp_path / "out", rig)
    o.processed.mkdir(parents=True)
    rng = np.random.default_rng(0)
    tabs = {}
    for name, n in (("a", 50), ("cs-y", 30)):
        B, q = rng.normal(size=(n, 3, 3)) * 1e-3, rng.normal(size=(n, 3, 3))
        tabs[name] = training_table(np.arange(n) / 90.0, B, q)
        tabs[name].to_parquet(o.processed / f"{name}.parquet", index=False)
    got = R.rig_tables(rig, tmp_path / "out")
    assert list(got) == ["a", "cs-y"]
    np.testing.assert_array_equal(got["cs-y"]["q3_2"], tabs["cs-y"]["q3_2"])
    assert "making it" not in capsys.readouterr().out  # nothing made again
    assert R.rig_segments(got, rig) == 3
