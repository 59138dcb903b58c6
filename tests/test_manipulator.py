"""Manipulator descriptions: presets, JSON round trip, clear errors."""

from __future__ import annotations

import numpy as np
import pytest

from hallnb import InputError
from hallnb.manipulator import MARKER_LAYOUTS, Manipulator, MarkerLayout


def test_presets_and_round_trip(tmp_path):
    for m in (Manipulator.one_segment(), Manipulator.three_segment()):
        path = m.save(tmp_path / "manipulator.json")
        assert Manipulator.load(path) == m
    three = Manipulator.three_segment()
    assert three.rod.total_length == pytest.approx(0.24)
    assert np.allclose(three.sensor_s, [0.04, 0.12, 0.2])
    assert len(three.markers) == 5 and three.markers.names[-1] == "Rod:M5"
    # the default layout: one marker on segment 1, one on segment 2, three on segment 3
    seg, _ = three.rod.segment_of(three.markers.s_array - 1e-9)
    assert np.bincount(seg).tolist() == [1, 1, 3]
    # the fit's bound: half a turn per segment, or the rig's own value, kept in the JSON
    assert np.allclose(three.strain_bound, np.pi / 0.08)
    own = Manipulator.three_segment()
    own = Manipulator(own.lengths, own.sensor_s, own.markers, tip_body=None, max_strain=25.0)
    assert Manipulator.load(own.save(tmp_path / "m2.json")) == own
    assert np.allclose(own.strain_bound, 25.0) and own.strain_bound.shape == (3, 3)


def test_marker_rings_geometry():
    lay = MARKER_LAYOUTS["spread"]
    assert np.allclose(np.linalg.norm(lay.p_array[:, 1:], axis=1), 0.012)
    assert np.allclose(lay.p_array[:, 0], 0)
    assert np.allclose(lay.s_array[-1], 0.24)


def test_bad_descriptions(tmp_path):
    with pytest.raises(InputError, match="one sensor per segment"):
        Manipulator((0.08, 0.08), (0.04,))
    with pytest.raises(InputError, match="one of each per marker"):
        MarkerLayout(("a", "b"), (0.1,), ((0, 0, 0),))
    bad = tmp_path / "m.json"
    bad.write_text('{"lengths_m": [0.05],\n "sensor_s_m": [0.025,]}')
    with pytest.raises(InputError, match=r"m.json: line 2"):
        Manipulator.load(bad)
    bad.write_text('{"lengths_m": [0.05]}')
    with pytest.raises(InputError, match="missing key 'sensor_s_m'"):
        Manipulator.load(bad)
    bad.write_text('{"lengths_m": [0.05], "sensor_s_m": [0.025], "max_strain_rad_per_m": "x"}')
    with pytest.raises(InputError, match=r"m.json: Manipulator.max_strain: expected a positive"):
        Manipulator.load(bad)
