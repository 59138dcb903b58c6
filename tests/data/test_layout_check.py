"""The conditioning of eq. (7) for a manipulator's own marker layout."""

import json

import numpy as np
import pytest

from hallnb import data as gt
from hallnb.errors import InputError
from hallnb.kernels.manipulator import Manipulator, MarkerLayout
from tests.conftest import CLOSE

#: two markers on the distal segment (160-240 mm): one 5 mm past its start, one at the tip
TWO_DISTAL = MarkerLayout.rings(np.array([80.0, 140.0, 165.0, 240.0]) * 1e-3)


def test_default_layout_passes():
    check = gt.check_marker_layout(Manipulator.three_segment(), n_samples=60)
    assert check.ok and check.messages == [] and len(check.candidates) == 0
    assert len(check.table) == 9 and not check.table["over_bound"].any()
    assert check.table["crb_std_median_rad_per_m"].max() < check.max_bound
    assert check.results()["warnings"] == []


def test_two_markers_on_the_distal_segment_are_flagged_and_a_marker_suggested():
    man = Manipulator.three_segment(markers=TWO_DISTAL)
    check = gt.check_marker_layout(man, n_samples=60)
    over = check.table[check.table["over_bound"]]
    assert set(over["segment"]) == {3}
    assert len(check.messages) == 1 and "segment 3" in check.messages[0]
    before = float(over["crb_std_median_rad_per_m"].max())
    assert before > 2.0
    best = check.candidates.loc[check.candidates["bound_after"].idxmin()]
    assert 0.16 <= best["s_m"] <= 0.24 and best["bound_after"] < before
    assert f"s = {1e3 * best['s_m']:.0f} mm" in check.messages[0]
    # the suggested layout, through the conditioning table itself: the bound drops
    a = np.deg2rad(best["angle_deg"])
    r = best["radius_m"]
    more = MarkerLayout(
        (*TWO_DISTAL.names, "new"),
        (*TWO_DISTAL.s, best["s_m"]),
        (*TWO_DISTAL.p_local, (0.0, r * np.cos(a), r * np.sin(a))),
    )
    tab = gt.conditioning_table({"more": more}, man.rod, n_samples=60)
    after = tab[tab["segment"] == 3]["crb_std_median_rad_per_m"].max()
    assert after == pytest.approx(best["bound_after"], rel=CLOSE) and after < 0.5 * before
    res = check.results()
    json.dumps(res)  # plain JSON for the results file
    assert res["suggested_marker"][0]["segment"] == 3 and res["warnings"] == check.messages


def test_layout_check_needs_markers():
    with pytest.raises(InputError, match="expected a manipulator with markers"):
        gt.check_marker_layout(Manipulator.one_segment())
