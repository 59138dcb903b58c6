"""Shape reconstruction and the error tables: closed forms, an independent oracle, hand cases."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd
import pytest
from scipy.linalg import expm

from hallnb import InputError
from hallnb.kernels.lie import _hat_se3 as hat_se3
from hallnb.kernels.manipulator import Manipulator, MarkerLayout
from hallnb.kernels.rod import screw_strain
from hallnb.paper import TABLE3
from hallnb.shape.plot import animate_take, plot_marker_errors, plot_snapshots
from hallnb.shape.reconstruct import (
    marker_distances,
    marker_error_summary,
    marker_errors,
    reconstruct,
    table_iii,
    tip_error_summary,
)
from tests.conftest import ROUND_OFF, TIGHT


def test_zero_strain_gives_a_straight_rod_of_the_right_length():
    man = Manipulator.three_segment()
    rec = reconstruct(man, np.zeros((2, 3, 3)), n_points=31)
    L = 0.24
    assert rec.backbone.shape == (2, 31, 3)
    assert np.allclose(rec.backbone[..., 0], np.linspace(0, L, 31), atol=TIGHT)
    assert np.allclose(rec.backbone[..., 1:], 0, atol=TIGHT)
    arc = np.linalg.norm(np.diff(rec.backbone, axis=1), axis=-1).sum(axis=1)
    assert np.allclose(arc, L, atol=TIGHT)
    assert np.allclose(rec.tip, [L, 0, 0], atol=TIGHT)
    # markers sit at (s, p_local) of a straight rod
    lay = man.markers
    want = lay.p_array + np.c_[lay.s_array, np.zeros((len(lay), 2))]
    assert np.allclose(rec.markers, want, atol=TIGHT)
    assert rec.marker_names == lay.names


def _oracle_points(lengths, q, s, p_local):
    """Marker positions by scipy.linalg.expm of the 4x4 twists, segment by segment."""
    cum = np.concatenate([[0.0], np.cumsum(lengths)])
    out = []
    for sm, pm in zip(s, p_local):
        g = np.eye(4)
        for i, L in enumerate(lengths):
            X = min(max(sm - cum[i], 0.0), L)
            if X > 0:
                g = g @ expm(hat_se3(screw_strain(q[i]) * X))
            if sm <= cum[i + 1]:
                break
        out.append((g @ np.r_[pm, 1.0])[:3])
    return np.array(out)


def test_true_strains_of_a_constant_strain_rod_give_the_markers_exactly(rng):
    man = Manipulator.three_segment()
    q = rng.uniform(-10, 10, size=(4, 3, 3))
    lay = man.markers
    true = np.stack([_oracle_points(man.lengths, qt, lay.s, lay.p_array) for qt in q])
    rec = reconstruct(man, q)
    assert np.allclose(rec.markers, true, atol=ROUND_OFF)
    err = marker_errors(rec.markers, true, lay.names, "constant")
    assert np.all(err["max_mm"] < 1e-9)
    # the tip too, for the single segment with its own oracle
    one = Manipulator.one_segment()
    q1 = rng.uniform(-20, 20, size=(3, 1, 3))
    tip = np.stack([expm(hat_se3(screw_strain(x[0]) * 0.05))[:3, 3] for x in q1])
    assert np.allclose(reconstruct(one, q1).tip, tip, atol=1e-13)
    assert reconstruct(one, q1).markers is None


def _hand_case():
    """Two markers, four frames; errors in mm chosen to be checked by hand."""
    true = np.zeros((4, 2, 3))
    pred = np.zeros((4, 2, 3))
    pred[0, 0] = [3e-3, 0, 0]  # marker A: 3 mm
    pred[1, 0] = [0, 4e-3, 0]  # 4 mm
    pred[2, 0] = [0, 0, 0]  # 0 mm
    true[3, 0] = np.nan  # occluded
    pred[:, 1] = [1e-3, 2e-3, 2e-3]  # marker B: 3 mm every frame
    return pred, true


def test_marker_errors_match_a_hand_calculation():
    pred, true = _hand_case()
    df = marker_errors(pred, true, ["Rod:A", "Rod:B"], "hand")
    a, b = df.iloc[0], df.iloc[1]
    assert list(df["m"]) == ["m1", "m2"] and list(df["marker"]) == ["Rod:A", "Rod:B"]
    assert a["mean_mm"] == pytest.approx((3 + 4 + 0) / 3)
    assert a["rmse_mm"] == pytest.approx(np.sqrt((9 + 16 + 0) / 3))
    assert a["max_mm"] == pytest.approx(4.0)
    assert (a["n_frames"], a["n_missing"]) == (3, 1)
    assert b["mean_mm"] == pytest.approx(3) and b["rmse_mm"] == pytest.approx(3)
    assert (b["max_mm"], b["n_frames"], b["n_missing"]) == (pytest.approx(3), 4, 0)
    d = marker_distances(pred, true)
    assert np.isnan(d[3, 0]) and d[1, 0] == pytest.approx(4e-3)


def test_a_marker_never_seen_gives_nan_not_zero():
    pred, true = _hand_case()
    true[:, 1] = np.nan
    df = marker_errors(pred, true, ["a", "b"])
    assert df.loc[1, ["mean_mm", "rmse_mm", "max_mm"]].isna().all()
    assert df.loc[1, "n_frames"] == 0


def test_table_iii_puts_the_papers_cells_beside_ours():
    pred, true = _hand_case()
    names = [f"Rod:M{i}" for i in range(1, 6)]
    pred5 = np.concatenate([pred, pred, pred[:, :1]], axis=1)
    true5 = np.concatenate([true, true, true[:, :1]], axis=1)
    mode = "C & S bending (y-axis)"
    ours = marker_errors(pred5, true5, names, mode)
    other = marker_errors(2 * pred5, true5, names, "our extra mode")
    tab = table_iii({mode: ours, "our extra mode": other})
    assert list(tab.index[:5]) == list(TABLE3)
    assert tab.index[5] == "our extra mode"
    for k in range(5):
        # ours come from the data, the paper's from the one constant
        assert tab.loc[mode, f"m{k + 1} ours"] == ours["mean_mm"].iloc[k]
        assert tab.loc["our extra mode", f"m{k + 1} ours"] == other["mean_mm"].iloc[k]
        for row, vals in TABLE3.items():
            assert tab.loc[row, f"m{k + 1} paper"] == vals[k]
    assert np.isnan(tab.loc["our extra mode", "m1 paper"])
    # modes we did not run stay empty on our side
    assert (
        tab.loc["Combined bending with Torsion", [f"m{k} ours" for k in range(1, 6)]].isna().all()
    )
    assert tab.loc[mode, "max ours"] == ours["mean_mm"].max()
    assert tab.loc["Combined bending with Torsion", "max paper"] == 11.5
    # the same from one concatenated frame, another statistic, and a label mapping
    cat = pd.concat([ours.assign(mode="cs_y")], ignore_index=True)
    tab2 = table_iii(cat, stat="rmse_mm", labels={"cs_y": mode})
    assert tab2.loc[mode, "m2 ours"] == ours["rmse_mm"].iloc[1]


def test_summaries_beside_the_paper():
    pred, true = _hand_case()
    tip = tip_error_summary(pred[:, 0], true[:, 0], length=0.05)
    assert tip.loc["mean", "ours"] == pytest.approx(7 / 3)
    assert tip.loc["max", "ours"] == pytest.approx(4)
    assert tip.loc["max / length", "ours"] == pytest.approx(100 * 4 / 50)
    assert tip.loc["mean", "paper"] == 1.0 and tip.loc["mean", "paper is"] == "upper bound"
    assert tip.loc["max", "paper"] == 3.1
    assert tip.loc["frames", "ours"] == 3
    df = marker_errors(pred, true, ["a", "b"], "x")
    summ = marker_error_summary({"x": df}, total_length=0.24)
    assert summ.loc["largest mean marker error", "ours"] == pytest.approx(3.0)
    assert summ.loc["largest single-frame marker error", "ours"] == pytest.approx(4.0)
    assert summ.loc["largest mean marker error / length", "ours"] == pytest.approx(300 / 240)
    assert summ.loc["largest mean marker error", "paper"] == 11.0


def test_bad_inputs_give_clear_errors():
    man = Manipulator.three_segment()
    with pytest.raises(InputError, match=r"expected shape \(\.\.\., 3, 3\)"):
        reconstruct(man, np.zeros((5, 2, 3)))
    with pytest.raises(InputError, match="finite"):
        reconstruct(man, np.full((1, 3, 3), np.nan))
    with pytest.raises(InputError, match="Manipulator or a Rod"):
        reconstruct("rod", np.zeros((1, 3, 3)))
    with pytest.raises(InputError, match="same shape"):
        marker_errors(np.zeros((4, 5, 3)), np.zeros((4, 4, 3)), ["a"] * 5)
    with pytest.raises(InputError, match="5 marker names"):
        marker_errors(np.zeros((4, 5, 3)), np.zeros((4, 5, 3)), ["a"])
    with pytest.raises(InputError, match="inf"):
        marker_errors(np.zeros((1, 1, 3)), np.full((1, 1, 3), np.inf), ["a"])
    with pytest.raises(InputError, match="predicted"):
        marker_errors(np.full((1, 1, 3), np.nan), np.zeros((1, 1, 3)), ["a"])
    with pytest.raises(InputError, match="stat"):
        table_iii({}, stat="mse")
    with pytest.raises(InputError, match="missing"):
        table_iii(pd.DataFrame({"mode": ["a"]}))
    twice = marker_errors(np.zeros((2, 1, 3)), np.zeros((2, 1, 3)), ["a"], "x")
    with pytest.raises(InputError, match="more than once"):
        table_iii(pd.concat([twice, twice]))
    with pytest.raises(InputError, match="positive length"):
        tip_error_summary(np.zeros((2, 3)), np.zeros((2, 3)), length=0)


def test_plots_return_figures_and_the_animation_is_small(tmp_path, rng):
    man = Manipulator.three_segment(markers=MarkerLayout.rings(np.linspace(0.048, 0.24, 5)))
    q = np.cumsum(rng.normal(scale=0.5, size=(30, 3, 3)), axis=0)
    rec = reconstruct(man, q, n_points=20)
    true = rec.markers + rng.normal(scale=1e-3, size=rec.markers.shape)
    true[3, 2] = np.nan
    t = np.arange(30) / 90
    fig = plot_snapshots(rec.backbone, [0, 10, 29], true, rec.markers, times=t, title="x")
    assert len(fig.axes) == 3
    plt.close(fig)
    err = marker_distances(rec.markers, true)
    fig = plot_marker_errors(t, err, rec.marker_names, ylabel="distance")
    assert len(fig.axes[0].lines) == 5
    # the errors are metres in, millimetres on the axis, and the label says so
    assert fig.axes[0].get_ylabel() == "distance (mm)"
    y = fig.axes[0].lines[0].get_ydata()
    assert np.allclose(y, err[:, 0] * 1e3, equal_nan=True)
    plt.close(fig)
    gif = animate_take(rec.backbone, true, t, tmp_path / "take.gif", every=5)
    assert gif.read_bytes()[:6] in (b"GIF89a", b"GIF87a")
    assert gif.stat().st_size < 500_000
    html = animate_take(rec.backbone, true, t, None, every=10)
    assert "<script" in html
    with pytest.raises(InputError, match="frames"):
        plot_snapshots(rec.backbone, [30])
    with pytest.raises(InputError, match=r"\.gif or \.html"):
        animate_take(rec.backbone, path=tmp_path / "x.mp4")
