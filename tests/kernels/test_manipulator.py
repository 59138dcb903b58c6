"""Manipulator descriptions: presets, JSON round trip, clear errors."""

from __future__ import annotations

import json

import numpy as np
import pytest

from hallnb import InputError
from hallnb.kernels.manipulator import MARKER_LAYOUTS, Manipulator, MarkerLayout
from hallnb.kernels.placement import BodyOffset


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
    with pytest.raises(
        InputError, match=r"m.json: max_strain_rad_per_m: expected a positive .*, got \"x\""
    ):
        Manipulator.load(bad)


GOOD = (
    '{"format": "hallnb-manipulator 1", "lengths_m": [0.08, 0.08, 0.08],'
    ' "sensor_s_m": [0.04, 0.12, 0.2], "markers": {"names": ["M1"], "s": [0.24],'
    ' "p_local": [[0, 0.012, 0]]}, "tip_body": null}'
)


@pytest.mark.parametrize(
    ("old", "new", "match"),
    [
        (GOOD, "[0.08, 0.04]", r"expected a JSON object, got a list"),
        ("[0.08, 0.08, 0.08]", '"0.24"', r"lengths_m: expected a list of .*, got \"0.24\""),
        ("[0.08, 0.08, 0.08]", "0.24", r"lengths_m: expected a list of .*, got 0.24"),
        ("[0.08, 0.08, 0.08]", "[true, true, true]", r"lengths_m\[0\]: expected a positive"),
        (
            "[0.08, 0.08, 0.08]",
            "[0.08, true, 0.08]",
            r"m.json: lengths_m\[1\]: expected a positive number of metres, got true",
        ),
        ("[0.08, 0.08, 0.08]", '[0.08, "8", 0.08]', r"lengths_m\[1\]: .*, got \"8\""),
        ("[0.08, 0.08, 0.08]", "[0.08, 0.08, 1" + "0" * 400 + "]", r"lengths_m\[2\]: expected"),
        ("[0.08, 0.08, 0.08]", "[]", r"lengths_m: expected a non-empty list"),
        ("[0.04, 0.12, 0.2]", "[0.04, null, 0.2]", r"sensor_s_m\[1\]: expected a number"),
        ('"markers": {', '"markers": [1], "x": {', r"markers: expected an object .*, got \[1\]"),
        ('["M1"]', '"M1"', r"markers.names: expected a list of strings, got \"M1\""),
        ('["M1"]', "[1]", r"markers.names\[0\]: expected a string, got 1"),
        ("[0.24]", "[false]", r"markers.s\[0\]: expected a number of metres >= 0, got false"),
        ("[[0, 0.012, 0]]", "[[0, 0.012]]", r"markers.p_local\[0\]: expected 3 numbers"),
        ("[[0, 0.012, 0]]", '[[0, "a", 0]]', r"markers.p_local\[0\]\[1\]: expected a number"),
        (
            "hallnb-manipulator 1",
            "hallnb-manipulator 2",
            r"format: expected \"hallnb-manipulator 1\"",
        ),
        ('"hallnb-manipulator 1"', "1", r"format: expected \"hallnb-manipulator 1\", got 1"),
        ('"tip_body": null', '"tip_body": 3', r"tip_body: expected a string or null, got 3"),
        ('"tip_body": null', '"base_body": ["B"]', r"base_body: expected a string, got \[\"B\"\]"),
        ('"tip_body": null', '"name": 7', r"name: expected a string, got 7"),
        ('"tip_body": null', '"max_strain_rad_per_m": true', r"max_strain_rad_per_m: expected a"),
    ],
)
def test_load_checks_every_field(tmp_path, old, new, match):
    path = tmp_path / "m.json"
    path.write_text(GOOD.replace(old, new, 1))
    assert path.read_text() != GOOD
    with pytest.raises(InputError, match=match):
        Manipulator.load(path)


def test_load_accepts_bom_and_refuses_what_is_not_utf8_json(tmp_path):
    path = tmp_path / "manipulator.json"
    path.write_bytes(b"\xef\xbb\xbf" + GOOD.encode())  # as Windows editors save UTF-8
    man = Manipulator.load(path)
    assert man.lengths == (0.08, 0.08, 0.08) and man.markers.names == ("M1",)
    assert man.tip_body is None
    path.write_bytes(GOOD.replace('"M1"', '"M\xe91"').encode("latin-1"))
    with pytest.raises(
        InputError, match=r"manipulator.json: line 1: expected UTF-8 text, got byte 0xe9"
    ):
        Manipulator.load(path)
    folder = tmp_path / "take"
    folder.mkdir()
    with pytest.raises(InputError, match=r"take: expected a manipulator.json file, got a folder"):
        Manipulator.load(folder)
    # a format that is absent is version 1 (descriptions written by hand)
    path.write_text(GOOD.replace('"format": "hallnb-manipulator 1", ', ""))
    assert Manipulator.load(path) == man


def _offset_json(tmp_path, bodies):
    d = Manipulator.one_segment().to_dict()
    d["rigid_bodies"] = bodies
    path = tmp_path / "manipulator.json"
    path.write_text(json.dumps(d))
    return path


def test_rigid_body_offsets_round_trip_and_are_checked(tmp_path):
    from scipy.spatial.transform import Rotation

    R = Rotation.from_rotvec([0.1, -0.4, 0.2]).as_matrix()
    off = BodyOffset(tuple(map(tuple, R)), (0.004, -0.002, 0.007))
    one = Manipulator.one_segment()
    m = Manipulator(one.lengths, one.sensor_s, rigid_bodies={"Tip": off}, name="one-segment")
    back = Manipulator.load(m.save(tmp_path / "m.json"))
    assert back == m and np.allclose(back.body_offset("Tip")[:3, :3], R)
    assert np.allclose(back.body_offset("Tip")[:3, 3], [0.004, -0.002, 0.007])
    assert back.body_offset("Base") is None and one.body_offset("Tip") is None
    # a matrix rounded to 4 digits by hand is a rotation; a scaled one is not
    rounded = np.round(R, 4).tolist()
    got = Manipulator.load(
        _offset_json(tmp_path, {"Tip": {"R_body_to_frame": rounded, "p_m": [0, 0, 0]}})
    )
    assert np.allclose(got.body_offset("Tip")[:3, :3], R, atol=1e-3)
    bad = [
        ({"Tip": [1, 2]}, r"rigid_bodies.Tip: expected an object with R_body_to_frame and p_m"),
        ({"Tip": {"p_m": [0, 0, 0]}}, r"rigid_bodies.Tip: missing key 'R_body_to_frame'"),
        (
            {"Tip": {"R_body_to_frame": (2 * R).tolist(), "p_m": [0, 0, 0]}},
            r"rigid_bodies.Tip: .*expected a rotation matrix",
        ),
        (
            {"Tip": {"R_body_to_frame": (-np.eye(3)).tolist(), "p_m": [0, 0, 0]}},
            r"determinant \+1\), got .* determinant -1",
        ),
        (
            {"Tip": {"R_body_to_frame": [[1, 0, 0], [0, 1, 0]], "p_m": [0, 0, 0]}},
            r"R_body_to_frame: expected 3 rows of 3 numbers",
        ),
        (
            {"Tip": {"R_body_to_frame": np.eye(3).tolist(), "p_m": [0, "1", 0]}},
            r"rigid_bodies.Tip.p_m\[1\]: expected a number \(m\), got \"1\"",
        ),
        (
            {"Tip": {"R_body_to_frame": np.eye(3).tolist(), "p_m": [0, 0]}},
            r"p_m: expected 3 numbers \[x, y, z\] \(m\), got \[0, 0\]",
        ),
        (
            {"Clamp": {"R_body_to_frame": np.eye(3).tolist(), "p_m": [0, 0, 0]}},
            r"expected offsets of \['Base', 'Tip'\], got one for 'Clamp'",
        ),
        ([1], r"rigid_bodies: expected an object of body name"),
    ]
    for bodies, match in bad:
        with pytest.raises(InputError, match=match):
            Manipulator.load(_offset_json(tmp_path, bodies))


MAGNET = {
    "d_m": 0.007,
    "h_m": 0.0025,
    "theta_deg": 65,
    "azimuth_deg": 20,
    "diameter_m": 0.006,
    "height_m": 0.002,
    "polarization_T": 1.44,
}


def test_magnet_layout_one_for_all_or_one_per_sensor(tmp_path):
    d = Manipulator.three_segment().to_dict()
    assert "magnet_layout" not in d  # absent unless given
    d["magnet_layout"] = MAGNET
    man = Manipulator.from_dict(d)
    assert len(man.magnet_layout) == 3 and len(set(man.magnet_layout)) == 1
    assert man.magnet_layout[0].azimuth_deg == 20.0
    per = [dict(MAGNET, d_m=0.007 + 1e-4 * i) for i in range(3)]
    man2 = Manipulator.from_dict(dict(d, magnet_layout=per))
    assert [m.d_m for m in man2.magnet_layout] == [0.007, 0.0071, 0.0072]
    path = man2.save(tmp_path / "manipulator.json")
    assert Manipulator.load(path) == man2
    short = {k: MAGNET[k] for k in ("d_m", "h_m", "theta_deg", "azimuth_deg")}
    assert Manipulator.from_dict(dict(d, magnet_layout=short)).magnet_layout[0].diameter_m == 0.006


@pytest.mark.parametrize(
    ("value", "match"),
    [
        ([MAGNET, MAGNET], r"one MagnetPlacement per sensor \(3\)"),
        ([], r"magnet_layout: expected one object per sensor"),
        ({k: v for k, v in MAGNET.items() if k != "h_m"}, r"magnet_layout: missing key 'h_m'"),
        (dict(MAGNET, tilt=3), r"unknown key\(s\) \['tilt'\]"),
        (dict(MAGNET, theta_deg=120), r"theta_deg: expected a tilt in \[0, 90\] deg"),
        (dict(MAGNET, d_m=True), r"magnet_layout.d_m: expected a number, got true"),
        (dict(MAGNET, polarization_T=-1), r"polarization_T: expected > 0"),
        ([MAGNET, MAGNET, "x"], r"magnet_layout\[2\]: expected an object"),
    ],
)
def test_magnet_layout_is_checked(value, match):
    d = Manipulator.three_segment().to_dict()
    with pytest.raises(InputError, match=match):
        Manipulator.from_dict(dict(d, magnet_layout=value), source="rig/manipulator.json")


@pytest.mark.parametrize(
    ("old", "new", "match"),
    [
        # a typo is refused with the key it was meant to be, not read as the default
        (
            '"tip_body": null',
            '"tip_body": null, "max_strain_rad_per_meter": 20',
            r"m.json: unknown key\(s\) \['max_strain_rad_per_meter'\] \(did you mean "
            r"'max_strain_rad_per_m' for 'max_strain_rad_per_meter'\?\); expected format, name",
        ),
        ('"tip_body": null', '"tip_body": null, "colour": 1', r"unknown key\(s\) \['colour'\];"),
        (
            '"p_local"',
            '"p_locals": [], "p_local"',
            r"markers: unknown key\(s\) \['p_locals'\] \(did",
        ),
        # values beyond any rig, each named with its field
        (
            "[0.08, 0.08, 0.08]",
            "[0.08, 0.08, 1e300]",
            r"m.json: lengths_m\[2\]: expected a segment length of 0.001 to 10 m, got 1e\+300",
        ),
        ("[0.08, 0.08, 0.08]", "[0.08, 0.0001, 0.08]", r"lengths_m\[1\]: .* got 0.0001"),
        (
            "[[0, 0.012, 0]]",
            "[[0, 1e6, 0]]",
            r"markers.p_local\[0\]: expected a marker position in its cross-section within 1 m,"
            r" got \[0.0, 1000000.0, 0.0\] \(1e\+06 m away\)",
        ),
        (
            '"tip_body": null',
            '"tip_body": null, "max_strain_rad_per_m": 1e9',
            r"max_strain_rad_per_m: expected a positive number \(rad/m\) up to 1000 .*got 1e\+09",
        ),
        (
            '"tip_body": null',
            '"tip_body": null, "rigid_bodies": {"Base": {"R_body_to_frame": '
            '[[1, 0, 0], [0, 1, 0], [0, 0, 1]], "p_m": [0, 1e300, 0]}}',
            r"rigid_bodies.Base.p_m: expected the body's pivot within 1 m, "
            r"got \[0.0, 1e\+300, 0.0\]",
        ),
        (
            '"tip_body": null',
            '"tip_body": null, "rigid_bodies": {"Base": {"R_body_to_frame": '
            '[[1, 0, 0], [0, 1, 0], [0, 0, 1]], "pm": [0, 0, 0]}}',
            r"rigid_bodies.Base: missing key 'p_m'",
        ),
    ],
)
def test_load_refuses_unknown_keys_and_values_beyond_any_rig(tmp_path, old, new, match):
    path = tmp_path / "m.json"
    path.write_text(GOOD.replace(old, new, 1))
    assert path.read_text() != GOOD
    with pytest.raises(InputError, match=match):
        Manipulator.load(path)


@pytest.mark.parametrize(
    ("value", "match"),
    [
        (dict(MAGNET, theta=3), r"unknown key\(s\) \['theta'\] \(did you mean 'theta_deg'"),
        (dict(MAGNET, d_m=5.0), r"magnet_layout.d_m: expected at most 1 m, got 5"),
        (dict(MAGNET, polarization_T=40.0), r"polarization_T: expected at most 3 T"),
    ],
)
def test_magnet_layout_names_typos_and_absurd_values(value, match):
    d = Manipulator.three_segment().to_dict()
    with pytest.raises(InputError, match=match):
        Manipulator.from_dict(dict(d, magnet_layout=value), source="rig/manipulator.json")


def test_the_limits_keep_every_rig_hallnb_writes(tmp_path):
    from hallnb.rig.sim import make_device

    for seg in (1, 3):
        man = make_device(seg, 0).manipulator
        assert Manipulator.load(man.save(tmp_path / f"{seg}.json")) == man
    for layout in MARKER_LAYOUTS.values():
        man = Manipulator.three_segment(markers=layout)
        assert Manipulator.load(man.save(tmp_path / "m.json")) == man
