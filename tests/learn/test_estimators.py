"""The learning curve of the network, the inversion and the hybrid."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")

import numpy as np
import pandas as pd
import pytest

from hallnb.errors import InputError
from hallnb.kernels.rod import STRAIN_AXIS_LABELS
from hallnb.learn.estimators import (
    ALL_TAKES,
    curve_errors,
    curve_results,
    learning_curve,
    learning_curve_summary,
    winners,
)
from hallnb.learn.inversion import invert_pairs
from hallnb.learn.plot import plot_learning_curve
from hallnb.physics.magnetics import (
    RIG_LAYOUT,
)
from tests.learn.fabrication import (
    measured,
    perturbed_layout,
    smooth_take,
)


# ----------------------------------------------------------------------------- learning curve
@pytest.fixture(scope="module")
def fabricated_takes():
    """A fabricated pair with a magnet rotated about an axis the calibration does not fit:
    a 3000-frame training take and two test takes."""
    rng = np.random.default_rng(11)
    lay, off = perturbed_layout(rng)
    lay = lay.with_(magnet_rotvec=(0.0, 0.0, np.deg2rad(4.0)))
    q = smooth_take(4000, rng)[:, None]
    B = measured(lay, q[:, 0], rng, off)[:, None]
    tests = {"a": B[3000:3600], "b": B[3600:]}
    return dict(B=B[:3000], q=q[:3000], tests=tests, q_tests={"a": q[3000:3600], "b": q[3600:]})


def test_learning_curve_hybrid_removes_unmodelled_fabrication(fabricated_takes):
    d = fabricated_takes
    lc = learning_curve(
        d["B"], d["q"], d["tests"], layouts0=[RIG_LAYOUT], estimators=("inversion", "hybrid"),
        fractions=(0.1, 1.0), max_frames=1000, degree=3,
    )  # fmt: skip
    assert set(lc.predictions) == {(e, f) for e in ("inversion", "hybrid") for f in (0.1, 1.0)}
    assert lc.runs.set_index(["estimator", "fraction"]).loc[("hybrid", 0.1), "n_train"] == 300
    errs = {
        e: np.mean([np.abs(lc.predictions[(e, 1.0)][k] - d["q_tests"][k]).mean() for k in "ab"])
        for e in ("inversion", "hybrid")
    }
    assert errs["hybrid"] < 0.5 * errs["inversion"], errs
    # the inversion's predictions are invert_pairs with the stored calibration
    again = invert_pairs(lc.calibrations[1.0], d["tests"]["b"]).q
    np.testing.assert_array_equal(again, lc.predictions[("inversion", 1.0)]["b"])


def test_curve_errors_are_the_errors_of_the_stored_predictions(fabricated_takes):
    d = fabricated_takes
    lc = learning_curve(
        d["B"], d["q"], d["tests"], layouts0=[RIG_LAYOUT], fractions=(0.3, 1.0), max_frames=300,
        network={"epochs": 3, "hidden": (6,)}, test_stride=2, suffix=" (x)",
    )  # fmt: skip
    assert {e for e, _ in lc.predictions} == {"inversion (x)", "hybrid (x)", "network (x)"}
    assert lc.predictions[("network (x)", 1.0)]["a"].shape == (300, 1, 3)
    assert lc.options["test_stride"] == 2 and lc.options["layouts0"] == [RIG_LAYOUT]
    refs = {k: q[::2] for k, q in d["q_tests"].items()}
    df = curve_errors(lc, {"mocap": refs, "shifted": {k: q + 1.0 for k, q in refs.items()}})
    assert set(df["take"]) == {"a", "b", ALL_TAKES} and set(df.segment) == {"all", 1}
    row = df.set_index(
        ["reference", "estimator", "fraction", "take", "segment", "axis"]
    ).sort_index()
    p = lc.predictions[("inversion (x)", 1.0)]
    e = np.abs(np.concatenate([p["a"], p["b"]]) - np.concatenate([refs["a"], refs["b"]]))
    got = row.loc[("mocap", "inversion (x)", 1.0, ALL_TAKES, "all", "bending y")]
    assert got["mean_abs"] == pytest.approx(e[:, 0, 1].mean())
    assert got["max_abs"] == pytest.approx(e[:, 0, 1].max())
    assert got["n_train"] == 3000
    # the inversion recovers this pair to a small fraction of the 30 rad/m range
    assert row.loc[("mocap", "inversion (x)", 1.0, ALL_TAKES, "all")]["mean_abs"].max() < 0.5
    # a reference shifted by 1 rad/m costs about 1 rad/m
    shifted = row.loc[("shifted", "inversion (x)", 1.0, ALL_TAKES, "all")]["mean_abs"]
    np.testing.assert_allclose(shifted, 1.0, atol=0.5)
    res = curve_results(df)
    one = res["hybrid (x)"]["mocap"]["a"]["0.3"]["strain_error_mean"]["ours"]
    want = row.loc[("mocap", "hybrid (x)", 0.3, "a", "all")]["mean_abs"]
    assert one == want.loc[list(STRAIN_AXIS_LABELS)].tolist()
    summ = learning_curve_summary(df.assign(rig="r")[["rig", *df.columns]])
    assert summ.loc[("r", "mocap", "hybrid (x)", "a"), ("mean_abs", 0.3)] == pytest.approx(
        np.mean(one)
    )
    fig = plot_learning_curve(df[df.reference == "mocap"], title="t")
    assert len(fig.axes) == 3


def test_winners_pick_the_lowest_error():
    rows = []
    for est, errs in {"a": (1.0, 2.0, 3.0), "b": (2.0, 1.0, 0.5)}.items():
        for axis, e in zip(STRAIN_AXIS_LABELS, errs):
            for take in ("x", ALL_TAKES):
                rows.append(dict(reference="r", estimator=est, fraction=1.0, take=take,
                                 segment="all", axis=axis, mean_abs=e, max_abs=10 * e))  # fmt: skip
    df = pd.DataFrame(rows)
    win = winners(df, "r")
    assert [w.split()[0] for w in win.loc[1.0]] == ["a", "b", "b"]
    assert win.loc[1.0, "torsion"] == "a 1"
    assert winners(df, "other").empty


def test_learning_curve_rejects_bad_input(fabricated_takes):
    d = fabricated_takes
    args = (d["B"], d["q"], d["tests"])
    with pytest.raises(InputError, match="fractions"):
        learning_curve(*args, layouts0=[RIG_LAYOUT], fractions=[0.0])
    with pytest.raises(InputError, match="test_stride"):
        learning_curve(*args, layouts0=[RIG_LAYOUT], test_stride=0)
    with pytest.raises(InputError, match="estimators"):
        learning_curve(*args, layouts0=[RIG_LAYOUT], estimators=("network",))  # no options
    with pytest.raises(InputError, match="expected B_train"):
        learning_curve(d["B"], d["q"], {"a": np.zeros((5, 2, 3))}, layouts0=[RIG_LAYOUT])
