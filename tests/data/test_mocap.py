"""Motive CSV reader against real exports (shared fixtures) and malformed variants."""

from __future__ import annotations

import csv
import re
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

import hallnb.data._motive_rows as motive_rows
import hallnb.data.mocap as mocap
from hallnb.data.mocap import read_motive, read_motive_assets
from hallnb.errors import HallnbWarning, MocapFormatError
from tests.conftest import CLOSE, MACHINE, ROUND_OFF
from tests.fixtures import SKIP_REASON, motive_fixtures_dir

FIXTURES = motive_fixtures_dir()
needs_fixtures = pytest.mark.skipif(FIXTURES is None, reason=SKIP_REASON)
RIGID = "motive_pathviewr_rigidbody_100hz_meters.csv"
EULER = "motive_pathviewr_unlabeled_100hz_meters_euler.csv"
ROFUNC = "motive_rofunc_v1.23_rb_markers_120hz_mm_EXCERPT.csv"


def _fixture(name: str) -> Path:
    return FIXTURES / name


def _raw_rows(path: Path) -> list[list[str]]:
    """The independent oracle: the csv module's reading of the raw text."""
    with open(path, newline="", encoding="utf-8", errors="replace") as fh:
        return list(csv.reader(fh))


def _all_fixtures() -> list[str]:
    return sorted(p.name for p in FIXTURES.glob("*.csv")) if FIXTURES else []


@needs_fixtures
@pytest.mark.parametrize("name", _all_fixtures())
def test_every_fixture_parses_and_matches_raw_text(name):
    path = _fixture(name)
    take = read_motive(path)
    rows = _raw_rows(path)
    header = {rows[0][k]: rows[0][k + 1] for k in range(0, len(rows[0]) - 1, 2)}
    scale = mocap.LENGTH_UNITS[header["Length Units"]]
    data_rows = [r for r in rows[7:] if r]
    assert take.n_frames == len(data_rows)
    assert take.data.shape == (len(data_rows), len(rows[6]) - 2)
    assert take.frame_rate == float(header["Export Frame Rate"])
    quantities = rows[5]
    for k in sorted({0, len(data_rows) // 2, len(data_rows) - 1}):
        raw = data_rows[k]
        assert take.frame[k] == int(raw[0])
        assert take.time[k] == pytest.approx(int(raw[0]) / take.frame_rate, abs=ROUND_OFF)
        assert take.time_column[k] == pytest.approx(float(raw[1]), abs=ROUND_OFF)
        for c in range(2, len(raw)):
            got = take.data.iloc[k, c - 2]
            if raw[c] == "":
                assert np.isnan(got)
            else:
                s = scale if quantities[c] in ("Position", "Mean Marker Error") else 1.0
                assert got == pytest.approx(float(raw[c]) * s, rel=ROUND_OFF, abs=MACHINE)
    # blank cells are exactly the NaNs
    n_blank = sum(cell == "" for r in data_rows for cell in r[2:])
    assert int(np.isnan(take.data.to_numpy()).sum()) == n_blank


@needs_fixtures
def test_rigid_body_fixture_details():
    take = read_motive(_fixture(RIGID))
    assert take.format_version == "1.23" and take.rotation_type == "Quaternion"
    assert take.names("Rigid Body") == ["device02", "device03", "device05"]
    rb = take.rigid_body("device02")
    assert list(rb.columns) == ["qx", "qy", "qz", "qw", "x", "y", "z", "mean_marker_error"]
    assert rb.index[0] == 72210 and take.time[0] == pytest.approx(722.1)
    # first data row, verbatim: 72210,722.1,0.134648,-0.97705,-0.111668,0.121543,0.142319,...
    assert rb.iloc[0]["qw"] == 0.121543 and rb.iloc[0]["x"] == 0.142319
    ids = set(take.data.columns.get_level_values("id"))
    assert "9E207518D8A311E969D7AB6B1FACE49B" in ids  # quotes removed
    axes = take.data.xs("Mean Marker Error", axis=1, level="quantity").columns
    assert set(axes.get_level_values("axis")) == {""}
    g = take.rigid_body_poses("device02")
    rot, ok = take.rotations("device02")
    assert np.allclose(g[ok, :3, :3], rot.as_matrix()[ok])
    assert np.all(np.isnan(g[~ok]))
    q = rb[["qx", "qy", "qz", "qw"]].to_numpy()
    assert np.array_equal(
        ok, np.all(np.isfinite(q), axis=1) & np.all(np.isfinite(rb[["x", "y", "z"]]), axis=1)
    )


@needs_fixtures
def test_rofunc_millimetres_and_repeated_names():
    take = read_motive(_fixture(ROFUNC))
    assert take.length_unit == "Millimeters" and take.frame_rate == 120.0
    assert take.meta["Capture Start Frame"] == "87471"
    # the same name as rigid-body marker and as marker: keyed apart by type
    rbm = take.rigid_body_markers["Box:Marker1"]
    mk = take.markers["Box:Marker1"]
    assert not np.allclose(rbm[["x", "y", "z"]], mk[["x", "y", "z"]])
    rows = _raw_rows(_fixture(ROFUNC))
    cols = [
        c for c in range(2, len(rows[2])) if rows[2][c] == "Marker" and rows[3][c] == "Box:Marker1"
    ]
    assert len(cols) == 3
    assert np.allclose(mk.iloc[2].to_numpy(), [float(rows[9][c]) * 1e-3 for c in cols])
    # time from Frame / rate: frame 3 at 120 Hz is 0.025 s exactly; the column says 0.025000
    assert take.time[3] == 3 / 120
    left = take.rigid_body("Left")
    assert left.iloc[0]["x"] == pytest.approx(-79.610710e-3)
    pos = take.marker_positions(["Box:Marker1", "Box:Marker2"])
    assert pos.shape == (4, 2, 3)
    with pytest.raises(MocapFormatError, match="Nope"):
        take.marker_positions(["Nope"])


@needs_fixtures
def test_unlabelled_euler_fixture():
    take = read_motive(_fixture(EULER))
    assert take.rotation_type == "XYZ"
    assert take.names("Rigid Body") == []
    assert len(take.markers) == 5 and "Unlabeled 2379" in take.markers
    m = take.markers["Unlabeled 2379"]
    # line 101 of the file: 94,0.940000,-0.053677,0.625315,1.035577,,,...
    assert m.loc[94].tolist() == pytest.approx([-0.053677, 0.625315, 1.035577])
    assert np.isnan(m.loc[93]).all()


@needs_fixtures
def test_crlf_and_lf_give_the_same_take(tmp_path):
    raw = _fixture(RIGID).read_bytes()
    assert b"\r\n" in raw
    lf = tmp_path / "lf.csv"
    lf.write_bytes(raw.replace(b"\r\n", b"\n"))
    a, b = read_motive(_fixture(RIGID)), read_motive(lf)
    assert a.data.equals(b.data) and np.array_equal(a.frame, b.frame)
    nofinal = tmp_path / "no_final_newline.csv"
    nofinal.write_bytes(raw.rstrip(b"\r\n"))
    assert read_motive(nofinal).data.equals(a.data)


def _text(name: str) -> str:
    return _fixture(name).read_text(encoding="utf-8")


@needs_fixtures
def test_format_121_header_and_later_parent_row(tmp_path):
    ref = read_motive(_fixture(ROFUNC))
    lines = _text(ROFUNC).split("\n")
    # 1.21: no words in the label cells, a bare "Time" column
    old = list(lines)
    old[0] = old[0].replace("Format Version,1.23", "Format Version,1.21")
    for k in (2, 3, 4):
        old[k] = re.sub(r"^,(Type|Name|ID),", ",,", old[k])
    old[6] = old[6].replace("Time (Seconds)", "Time")
    p121 = tmp_path / "v121.csv"
    p121.write_text("\n".join(old), encoding="utf-8")
    t121 = read_motive(p121)
    assert t121.format_version == "1.21"
    assert t121.data.equals(ref.data)
    assert t121.data.columns.equals(ref.data.columns)
    # later versions: a Parent row after ID
    new = list(lines)
    n_cells = len(new[2].split(","))
    new.insert(5, ",Parent," + ",".join(["Box"] * (n_cells - 2)))
    pnew = tmp_path / "parent.csv"
    pnew.write_text("\n".join(new), encoding="utf-8")
    tnew = read_motive(pnew)
    assert tnew.data.equals(ref.data) and tnew.data.columns.equals(ref.data.columns)


@needs_fixtures
@pytest.mark.parametrize("order", ["XYZ", "ZYX", "YZX"])
@pytest.mark.parametrize("convention", ["extrinsic", "intrinsic"])
def test_euler_rotation_types_convert_like_scipy(tmp_path, order, convention):
    ref = read_motive(_fixture(RIGID))
    rot, ok = ref.rotations("device02")
    seq = order.lower() if convention == "extrinsic" else order
    ang = rot[ok].as_euler(seq, degrees=True)[:50]  # angles in the order of `order`
    xyz = np.empty_like(ang)
    for k, c in enumerate(order):
        xyz[:, "XYZ".index(c)] = ang[:, k]
    head = (
        f"Format Version,1.23,Export Frame Rate,100.0,Rotation Type,{order},"
        "Length Units,Centimeters\n\n"
        ",Type,Rigid Body,Rigid Body,Rigid Body,Rigid Body,Rigid Body,Rigid Body\n"
        ",Name,RB,RB,RB,RB,RB,RB\n,ID,1,1,1,1,1,1\n"
        ",,Rotation,Rotation,Rotation,Position,Position,Position\n"
        "Frame,Time (Seconds),X,Y,Z,X,Y,Z\n"
    )
    body = "".join(
        f"{k},{k / 100:.6f},{a[0]:.10f},{a[1]:.10f},{a[2]:.10f},1.5,2.5,-3.5\n"
        for k, a in enumerate(xyz)
    )
    path = tmp_path / "euler.csv"
    path.write_text(head + body)
    take = read_motive(path, euler=convention)
    got, gok = take.rotations("RB")
    assert gok.all()
    want = rot[ok][:50]
    assert np.allclose(got.as_matrix(), want.as_matrix(), atol=CLOSE)
    assert take.rigid_body("RB")["x"].iloc[0] == pytest.approx(0.015)  # cm -> m


def _variant(tmp_path, name: str, edit) -> Path:
    lines = _text(ROFUNC).split("\n")
    edit(lines)
    p = tmp_path / f"bad_{name}.csv"
    p.write_text("\n".join(lines), encoding="utf-8")
    return p


def _drop_cell(lines):
    lines[9] = lines[9].rsplit(",", 1)[0]


def _non_numeric(lines):
    cells = lines[8].split(",")
    cells[5] = "1.2.3x"
    lines[8] = ",".join(cells)


def _cell(k: int, c: int, text: str):
    def edit(lines):
        cells = lines[k].split(",")
        cells[c] = text
        lines[k] = ",".join(cells)

    return edit


def _extra_cell(lines):
    lines[7] = lines[7] + ",0.5"


@needs_fixtures
@pytest.mark.parametrize(
    ("name", "edit", "line", "what"),
    [
        ("truncated_header", lambda ls: ls.__delitem__(slice(5, None)), None, "header ends"),
        ("truncated_row", lambda ls: ls.__setitem__(10, ls[10][:200]), 11, "cells"),
        ("drop_cell", _drop_cell, 10, "cells"),
        ("extra_cell", _extra_cell, 8, "cells"),
        (
            "bad_unit",
            lambda ls: ls.__setitem__(0, ls[0].replace("Millimeters", "Furlongs")),
            1,
            "Length Units",
        ),
        (
            "bad_rotation",
            lambda ls: ls.__setitem__(0, ls[0].replace("Quaternion", "Euler")),
            1,
            "Rotation Type",
        ),
        ("non_numeric", _non_numeric, 9, "1.2.3x"),
        # what float() takes and the C parser does not: still located
        ("nan_cell", _cell(9, 6, "nan"), 10, "'nan'"),
        ("underscore_cell", _cell(8, 4, "1_000"), 9, "'1_000'"),
        ("short_header_row", lambda ls: ls.__setitem__(3, ls[3].rsplit(",", 1)[0]), 4, "Name row"),
    ],
)
def test_malformed_files_name_file_and_line(tmp_path, name, edit, line, what):
    path = _variant(tmp_path, name, edit)
    with pytest.raises(MocapFormatError) as exc:
        read_motive(path)
    msg = str(exc.value)
    assert path.name in msg and what in msg
    if line is not None:
        assert f"line {line}" in msg
    else:
        assert re.search(r"line \d+", msg)


def test_not_a_motive_file(tmp_path):
    p = tmp_path / "x.csv"
    p.write_text("a,b,c\n1,2,3\n")
    with pytest.raises(MocapFormatError, match="line 1"):
        read_motive(p)
    with pytest.raises(MocapFormatError, match="cannot open"):
        read_motive(tmp_path / "missing.csv")


@needs_fixtures
def test_block_boundaries_do_not_change_the_result(tmp_path, monkeypatch):
    # a longer take: the rigid-body fixture's rows repeated with new frame numbers
    lines = _text(RIGID).replace("\r\n", "\n").rstrip("\n").split("\n")
    head, rows = lines[:7], lines[7:]
    big = [f"{k},{k / 100:.2f}," + rows[k % len(rows)].split(",", 2)[2] for k in range(5000)]
    p = tmp_path / "big.csv"
    p.write_text("\r\n".join(head + big) + "\r\n")
    one = read_motive(p)
    monkeypatch.setattr(motive_rows, "_BLOCK_BYTES", 4096)
    many = read_motive(p)
    assert one.n_frames == 5000
    assert one.data.equals(many.data) and np.array_equal(one.frame, many.frame)


def test_rotation_mean_is_scipy_quaternion_order():
    # Motive's X,Y,Z,W is scipy's scalar-last order: a 90 deg turn about Y
    r = Rotation.from_quat([0.0, np.sin(np.pi / 4), 0.0, np.cos(np.pi / 4)])
    assert np.allclose(r.apply([1.0, 0.0, 0.0]), [0.0, 0.0, -1.0])


# ------------------------------------------------------------------ frame numbers
def _set_frame(k: int, text: str):
    """Edit: the Frame cell of data line ``k`` (0-based list index) becomes ``text``."""

    def edit(lines):
        lines[k] = text + "," + lines[k].split(",", 1)[1]

    return edit


def _swap_rows(lines):
    lines[8], lines[9] = lines[9], lines[8]


@needs_fixtures
@pytest.mark.parametrize(
    ("name", "edit", "line", "what"),
    [
        ("blank_frame", _set_frame(8, ""), 9, "blank"),
        ("inf_frame", _set_frame(9, "inf"), 10, "inf"),
        ("huge_frame", _set_frame(10, "1e30"), 11, "1e+30"),
        ("minus_inf_frame", _set_frame(7, "-inf"), 8, "inf"),
        ("fraction_frame", _set_frame(8, "1.5"), 9, "1.5"),
        ("out_of_order", _swap_rows, 10, "increase"),
        ("repeated_frame", _set_frame(9, "1"), 10, "increase"),
        ("backwards_to_start", _set_frame(10, "0"), 11, "increase"),
    ],
)
def test_frames_must_be_finite_increasing_integers(tmp_path, name, edit, line, what):
    path = _variant(tmp_path, name, edit)
    with pytest.raises(MocapFormatError) as exc:
        read_motive(path)
    msg = str(exc.value)
    assert path.name in msg and f"line {line}:" in msg and what in msg and "frame" in msg


@needs_fixtures
def test_frame_errors_give_the_line_across_blocks_and_blank_lines(tmp_path, monkeypatch):
    lines = _text(RIGID).replace("\r\n", "\n").rstrip("\n").split("\n")
    head, rows = lines[:7], lines[7:]
    big = [f"{k},{k / 100:.2f}," + rows[k % len(rows)].split(",", 2)[2] for k in range(3000)]
    big[2500] = "17," + big[2500].split(",", 1)[1]  # line 7 + 2500 + 1, after 2 blank lines
    body = [*big[:100], "", "", *big[100:]]
    p = tmp_path / "late_backwards.csv"
    p.write_text("\n".join(head + body) + "\n")
    for block in (motive_rows._BLOCK_BYTES, 4096):
        monkeypatch.setattr(motive_rows, "_BLOCK_BYTES", block)
        with pytest.raises(MocapFormatError, match=rf"line {7 + 2500 + 1 + 2}: .*frame 17"):
            read_motive(p)


@needs_fixtures
def test_frames_may_start_anywhere_and_jump(tmp_path):
    # stitched segments: increasing, not consecutive, not from 0 (as in the RIGID fixture)
    frames = [5, 6, 40, 41]
    lines = _text(ROFUNC).split("\n")
    for k, f in enumerate(frames):
        lines[7 + k] = f"{f}," + lines[7 + k].split(",", 1)[1]
    p = tmp_path / "jumps.csv"
    p.write_text("\n".join(lines), encoding="utf-8")
    take = read_motive(p)
    assert take.frame.tolist() == frames
    assert take.time.tolist() == [f / 120 for f in frames]
    assert take.data.to_numpy().tobytes() == read_motive(_fixture(ROFUNC)).data.to_numpy().tobytes()


# ------------------------------------------------------------------ length units
def _without_units(lines):
    lines[0] = lines[0].replace("Length Units,Millimeters,", "")
    assert "Length Units" not in lines[0]


@needs_fixtures
def test_length_units_key_required_or_passed(tmp_path):
    ref = read_motive(_fixture(ROFUNC))
    path = _variant(tmp_path, "no_units", _without_units)
    with pytest.raises(MocapFormatError) as exc:
        read_motive(path)
    msg = str(exc.value)
    assert path.name in msg and "line 1" in msg and "Length Units" in msg
    assert "length_units=" in msg  # says how to pass it
    take = read_motive(path, length_units="Millimeters")
    assert take.length_unit == "Millimeters" and take.data.equals(ref.data)
    assert read_motive(path, length_units="Meters").data.iloc[0, 4] == pytest.approx(
        1e3 * ref.data.iloc[0, 4]
    )
    # the argument agrees with the key, or the file is refused
    assert read_motive(_fixture(ROFUNC), length_units="Millimeters").data.equals(ref.data)
    with pytest.raises(MocapFormatError, match=r"Millimeters.*Meters|Meters.*Millimeters"):
        read_motive(_fixture(ROFUNC), length_units="Meters")
    with pytest.raises(MocapFormatError, match=r"length_units: expected one of .*got 'mm'"):
        read_motive(path, length_units="mm")


# ------------------------------------------------------------------ encodings, line ends
@needs_fixtures
@pytest.mark.parametrize("name", [RIGID, ROFUNC])
@pytest.mark.parametrize(
    "recode",
    [
        pytest.param(lambda t: b"\xef\xbb\xbf" + t.encode("utf-8"), id="utf8-bom"),
        pytest.param(
            lambda t: t.replace("\r\n", "\n").replace("\n", "\r").encode("utf-8"), id="cr-only"
        ),
        pytest.param(lambda t: t.encode("utf-16"), id="utf16-bom"),
        pytest.param(lambda t: t.encode("utf-16-le"), id="utf16le"),
        pytest.param(lambda t: t.encode("utf-16-be"), id="utf16be"),
        pytest.param(
            lambda t: t.replace("\r\n", "\n").replace("\n", "\r").encode("utf-16"),
            id="utf16-cr-only",
        ),
    ],
)
def test_bom_cr_only_and_utf16_read_as_the_original(tmp_path, name, recode):
    with open(_fixture(name), encoding="utf-8", newline="") as fh:
        text = fh.read()
    ref = read_motive(_fixture(name))
    p = tmp_path / "recoded.csv"
    p.write_bytes(recode(text))
    take = read_motive(p)
    assert take.meta == ref.meta
    assert take.data.columns.equals(ref.data.columns)
    assert take.data.equals(ref.data) and np.array_equal(take.frame, ref.frame)
    assert np.array_equal(take.time_column, ref.time_column)


@needs_fixtures
def test_cr_only_file_reads_across_blocks(tmp_path, monkeypatch):
    ref = read_motive(_fixture(RIGID))
    p = tmp_path / "cr.csv"
    p.write_bytes(_fixture(RIGID).read_bytes().replace(b"\r\n", b"\r"))
    monkeypatch.setattr(motive_rows, "_BLOCK_BYTES", 4096)
    take = read_motive(p)
    assert take.data.equals(ref.data) and np.array_equal(take.frame, ref.frame)


def _lone_cr(k: int, cut: int):
    def edit(lines):
        lines[k] = lines[k][:cut] + "\r" + lines[k][cut:]

    return edit


@needs_fixtures
@pytest.mark.parametrize(
    ("name", "edit", "line"),
    [
        ("cr_in_meta", _lone_cr(0, 30), 1),
        ("cr_in_name_row", _lone_cr(3, 20), 4),
        ("cr_in_axis_row", _lone_cr(6, 18), 7),
        ("cr_in_data_row", _lone_cr(9, 40), 10),
        ("huge_cell_in_id_row", lambda ls: ls.__setitem__(4, ls[4] + "x" * 200_000), 5),
    ],
)
def test_stray_cr_or_unreadable_header_names_file_and_line(tmp_path, name, edit, line):
    path = _variant(tmp_path, name, edit)
    with pytest.raises(MocapFormatError) as exc:
        read_motive(path)
    msg = str(exc.value)
    assert path.name in msg and f"line {line}:" in msg


@needs_fixtures
def test_stray_cr_in_a_crlf_file(tmp_path):
    raw = _fixture(RIGID).read_bytes()
    lines = raw.split(b"\r\n")
    lines[3] = lines[3][:15] + b"\r" + lines[3][15:]
    p = tmp_path / "crlf_stray_cr.csv"
    p.write_bytes(b"\r\n".join(lines))
    with pytest.raises(MocapFormatError, match=r"line 4: .*carriage return"):
        read_motive(p)


# ------------------------------------------------------------------ asset names
@needs_fixtures
def test_missing_names_name_file_and_the_names_it_has():
    take = read_motive(_fixture(ROFUNC))
    calls = [
        lambda: take.rigid_body("Nope"),
        lambda: take.rotations("Nope"),
        lambda: take.rigid_body_poses("Nope"),
        lambda: take.marker_positions(["Box:Marker1", "Nope"]),
    ]
    for call in calls:
        with pytest.raises(MocapFormatError) as exc:
            call()
        msg = str(exc.value)
        assert ROFUNC in msg and "'Nope'" in msg
        assert "'Left'" in msg or "'Box:Marker1'" in msg  # the names the file has
    with pytest.raises(MocapFormatError, match=r"'Box:Marker2' is a .*Marker.*not a Rigid Body"):
        take.rigid_body_poses("Box:Marker2")
    none = read_motive(_fixture(EULER))
    with pytest.raises(MocapFormatError, match=r"'Base'.*no Rigid Body"):
        none.rigid_body_poses("Base")


@needs_fixtures
def test_rigid_body_without_rotation_columns(tmp_path):
    # a rigid body exported with positions only: a clear error, not a pandas KeyError
    head = (
        "Format Version,1.23,Export Frame Rate,100.0,Rotation Type,Quaternion,"
        "Length Units,Meters\n\n"
        ",Type,Rigid Body,Rigid Body,Rigid Body\n,Name,RB,RB,RB\n,ID,1,1,1\n"
        ",,Position,Position,Position\nFrame,Time (Seconds),X,Y,Z\n"
        "0,0.0,1,2,3\n1,0.01,1,2,3\n"
    )
    p = tmp_path / "pos_only.csv"
    p.write_text(head)
    take = read_motive(p)
    assert take.rigid_body("RB")["x"].tolist() == [1.0, 1.0]
    with pytest.raises(MocapFormatError, match=r"pos_only.csv: .*'RB'.*Rotation"):
        take.rigid_body_poses("RB")


# ------------------------------------------------------------------ Motive 1.21 columns
@needs_fixtures
def test_error_per_marker_of_121_is_mean_marker_error_in_metres(tmp_path):
    ref = read_motive(_fixture(RIGID))
    raw = _fixture(RIGID).read_bytes()
    lines = raw.split(b"\r\n")
    assert b"Mean Marker Error" in lines[5]
    lines[0] = lines[0].replace(b"Length Units,Meters", b"Length Units,Millimeters")
    lines[5] = lines[5].replace(b"Mean Marker Error", b"Error Per Marker")
    p = tmp_path / "v121_error_per_marker.csv"
    p.write_bytes(b"\r\n".join(lines))
    take = read_motive(p)
    assert take.data.columns.equals(ref.data.columns)
    err = take.data.xs("Mean Marker Error", axis=1, level="quantity")
    want = ref.data.xs("Mean Marker Error", axis=1, level="quantity")
    assert np.allclose(err.to_numpy(), 1e-3 * want.to_numpy(), rtol=ROUND_OFF, equal_nan=True)
    assert "mean_marker_error" in take.rigid_body("device02").columns


# ------------------------------------------------------------------ bad inputs
def _rigid_lines() -> list[bytes]:
    return _fixture(RIGID).read_bytes().split(b"\r\n")  # the last item is b""


@needs_fixtures
@pytest.mark.parametrize(
    ("name", "cut"),
    [
        ("inside_the_last_cell", lambda ln: ln[:-3]),  # 149.873291 -> 149.873
        ("after_the_point", lambda ln: ln[: ln.rindex(b".") + 1]),
        ("before_the_point", lambda ln: ln[: ln.rindex(b".")]),  # 149: no decimals
        ("before_the_last_cell", lambda ln: ln[: ln.rindex(b",") + 1]),  # a blank last cell
        ("inside_an_earlier_cell", lambda ln: ln[: len(ln) // 2]),  # fewer cells
        ("inside_the_frame_number", lambda ln: ln[:1]),
    ],
)
@pytest.mark.parametrize("fixture", [ROFUNC, RIGID])
def test_a_torn_last_line_is_dropped_with_a_warning(tmp_path, name, cut, fixture):
    raw = _fixture(fixture).read_bytes()
    end = b"\r\n" if b"\r\n" in raw else b"\n"
    lines = raw.split(end)  # the last item is b""
    last = cut(lines[-2])
    if fixture == RIGID and name in ("inside_the_last_cell", "before_the_point"):
        # its numbers have no fixed number of decimals (0.0001, 0.000162): a cut that
        # leaves a whole-looking number cannot be seen, and the row is kept
        return
    ref = read_motive(_fixture(fixture))
    p = tmp_path / f"torn_{name}.csv"
    p.write_bytes(end.join(lines[:-2]) + end + last)  # no line end at EOF
    with pytest.warns(HallnbWarning, match=rf"torn_{name}\.csv: line {len(lines) - 1}: ") as rec:
        take = read_motive(p)
    assert "dropped" in str(rec[0].message)
    assert take.n_frames == ref.n_frames - 1
    assert take.data.equals(ref.data.iloc[:-1]) and np.array_equal(take.frame, ref.frame[:-1])


@needs_fixtures
def test_a_complete_last_line_without_a_line_end_is_kept(tmp_path):
    ref = read_motive(_fixture(ROFUNC))
    p = tmp_path / "no_final_newline.csv"
    p.write_bytes(_fixture(ROFUNC).read_bytes().rstrip(b"\n"))
    take = read_motive(p)  # no warning (warnings are errors in the tests)
    assert take.data.equals(ref.data)


@needs_fixtures
@pytest.mark.parametrize("text", ["1e308", "-1e308", "inf", "2e9", "1e400"])
def test_absurd_values_are_read_as_occluded_with_a_warning(tmp_path, text):
    lines = _text(ROFUNC).split("\n")
    cells = lines[8].split(",")
    cells[7] = text  # a Position cell (mm): 2e9 mm is 2e6 m, beyond 1e6 m
    lines[8] = ",".join(cells)
    p = tmp_path / "absurd.csv"
    p.write_text("\n".join(lines), encoding="utf-8")
    ref = read_motive(_fixture(ROFUNC))
    with pytest.warns(HallnbWarning, match=r"absurd\.csv: line 9, column 8: .*occluded"):
        take = read_motive(p)
    assert np.isnan(take.data.iloc[1, 5])
    want = ref.data.copy()
    want.iloc[1, 5] = np.nan
    assert take.data.equals(want)
    # up to 1e6 m is data
    cells[7] = "999999000"
    lines[8] = ",".join(cells)
    p.write_text("\n".join(lines), encoding="utf-8")
    assert read_motive(p).data.iloc[1, 5] == pytest.approx(999999.0)


@needs_fixtures
@pytest.mark.parametrize("rate", ["1e-300", "0.5", "20000", "inf", "nan", "-100", "fast", ""])
@pytest.mark.parametrize("field", ["Export Frame Rate", "Capture Frame Rate"])
def test_frame_rates_outside_a_physical_range_are_refused(tmp_path, rate, field):
    path = _variant(
        tmp_path,
        "rate",
        lambda ls: ls.__setitem__(0, re.sub(rf"{field},[^,]*", f"{field},{rate}", ls[0])),
    )
    with pytest.raises(MocapFormatError) as exc:
        read_motive(path)
    msg = str(exc.value)
    assert path.name in msg and "line 1" in msg and f"'{field}'" in msg and "Hz" in msg


@needs_fixtures
def test_a_header_only_file_has_no_frames(tmp_path):
    lines = _text(ROFUNC).split("\n")
    for name, text in (
        ("header_only", "\n".join(lines[:7]) + "\n"),
        ("blank_rows", "\n".join(lines[:7]) + "\n\n\r\n"),
    ):
        p = tmp_path / f"{name}.csv"
        p.write_text(text, encoding="utf-8")
        with pytest.raises(MocapFormatError, match=rf"{name}\.csv: no frames"):
            read_motive(p)
    assert read_motive_assets(p)  # the header alone is still readable


def test_an_over_long_header_line_is_refused_with_bounded_memory(tmp_path):
    import tracemalloc

    p = tmp_path / "one_line.csv"
    with open(p, "wb") as fh:
        fh.write(b"Format Version,1.23,Export Frame Rate,100,Length Units,Meters,")
        for _ in range(48):
            fh.write(b"x," * (1 << 19))  # 48 MiB, no line end
    tracemalloc.start()
    try:
        with pytest.raises(MocapFormatError, match=r"one_line\.csv: line 1: .*longer than"):
            read_motive(p)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert peak < 32e6, peak


@needs_fixtures
def test_an_over_long_data_line_is_refused(tmp_path, monkeypatch):
    lines = _text(ROFUNC).split("\n")
    p = tmp_path / "long_row.csv"
    p.write_text("\n".join(lines[:9]) + "\n" + "1" * 3_000_000, encoding="utf-8")
    monkeypatch.setattr(motive_rows, "_BLOCK_BYTES", 4096)
    with pytest.raises(MocapFormatError, match=r"long_row\.csv: line 10: .*longer than"):
        read_motive(p)


@needs_fixtures
@pytest.mark.parametrize(
    ("name", "first"),
    [
        ("other", "Format Vrsion," + "SECRET-" * 40),
        ("binary", "\x00\x01\x1b[2J" + "é" * 100),
        (
            "rotation",
            "Format Version,1.23,Export Frame Rate,100,Rotation Type,"
            + "Q" * 500
            + ",Length Units,m",
        ),
        ("unit", "Format Version,1.23,Export Frame Rate,100,Length Units," + "m" * 500),
        ("rate", "Format Version,1.23,Export Frame Rate," + "9" * 500 + ",Length Units,Meters"),
    ],
)
def test_errors_quote_a_short_escaped_excerpt(tmp_path, name, first):
    other = tmp_path / f"{name}.txt"
    rest = _text(ROFUNC).split("\n")[1:]
    other.write_text("\n".join([first, *rest]), encoding="utf-8")
    link = tmp_path / "motive.csv"
    link.symlink_to(other)
    with pytest.raises(MocapFormatError) as exc:
        read_motive(link)
    msg = str(exc.value)
    assert "motive.csv" in msg and "line 1" in msg
    assert len(msg) < len(str(link)) + 300, msg
    assert "SECRET-" * 10 not in msg and "\x1b" not in msg and "Q" * 100 not in msg


@needs_fixtures
def test_header_errors_quote_a_short_excerpt(tmp_path):
    long = "Z" * 5000
    edits = {
        "axis": lambda ls: ls.__setitem__(6, long + "," + ls[6]),
        "label": lambda ls: ls.__setitem__(3, "," + long + ls[3][len(",Name") :]),
        "cell": _cell(8, 5, "x" + long),
    }
    for name, edit in edits.items():
        path = _variant(tmp_path, name, edit)
        with pytest.raises(MocapFormatError) as exc:
            read_motive(path)
        assert "Z" * 100 not in str(exc.value) and len(str(exc.value)) < 600, str(exc.value)


# ------------------------------------------------------------------ the block checks
def _synthetic(rng: np.random.Generator, n: int, end: str) -> list[str]:
    """A small export (mm, one rigid body, two markers), values of varied widths, some
    blank cells and blank lines."""
    head = [
        "Format Version,1.23,Capture Frame Rate,120.0,Export Frame Rate,120.0,"
        "Rotation Type,Quaternion,Length Units,Millimeters",
        "",
        ",Type," + ",".join(["Rigid Body"] * 7 + ["Marker"] * 6),
        ",Name," + ",".join(["RB"] * 7 + ["M1"] * 3 + ["M2"] * 3),
        ",ID," + ",".join(["1"] * 7 + ["2"] * 3 + ["3"] * 3),
        ",," + ",".join(["Rotation"] * 4 + ["Position"] * 9),
        "Frame,Time (Seconds)," + ",".join(list("XYZW") + list("XYZ") * 3),
    ]
    rows = []
    for k in range(n):
        v = rng.normal(0, 10.0 ** rng.integers(-2, 4), 13)
        cells = [f"{x:.{int(rng.integers(0, 9))}f}" for x in v]
        for c in np.flatnonzero(rng.random(13) < 0.1):
            cells[c] = ""
        rows.append(f"{3 * k + 7},{(3 * k + 7) / 120:.6f}," + ",".join(cells))
        if rng.random() < 0.01:
            rows.append("")
    return [ln + end for ln in head + rows]


def _oracle(lines: list[str]) -> np.ndarray:
    """Frame and values of the data rows by the csv module (mm to m for positions)."""
    rows = [r for r in csv.reader(ln.rstrip("\r\n") for ln in lines[7:]) if r]
    out = np.array([[float(c) if c else np.nan for c in r] for r in rows])
    out = np.column_stack([out[:, 0], out[:, 2:]])  # the time column is kept apart
    out[:, 5:] *= 1e-3
    return out


DEFECTS = {
    "extra cell": (lambda ln: ln.rstrip("\r\n") + ",1" + ln[len(ln.rstrip("\r\n")) :], "cells"),
    "missing cell": (lambda ln: ln.split(",", 1)[1], "cells"),
    "not a number": (lambda ln: ln.replace(",", ",x", 1), "expected a number"),
    "stray CR": (lambda ln: ln.replace(",", ",\r", 1), "carriage return"),
    "quoted comma": (lambda ln: ln.replace(",", ',"1,', 1).replace(",", '2",', 2), "cells"),
    "spaces only": (lambda ln: "   " + ln[len(ln.rstrip("\r\n")) :], "cells"),
}


@pytest.mark.parametrize("seed", range(6))
def test_the_block_checks_read_what_the_csv_module_reads(tmp_path, monkeypatch, seed):
    rng = np.random.default_rng(seed)
    end = "\r\n" if seed % 2 else "\n"
    lines = _synthetic(rng, 300, end)
    p = tmp_path / "take.csv"
    p.write_text("".join(lines), newline="")
    want = _oracle(lines)
    for block in (8 << 20, 4096, 777, 97):
        monkeypatch.setattr(motive_rows, "_BLOCK_BYTES", block)
        take = read_motive(p)
        got = np.column_stack([take.frame, take.data.to_numpy()])
        assert np.array_equal(np.isnan(got), np.isnan(want))
        assert np.allclose(got, want, rtol=1e-15, atol=0, equal_nan=True)
    # one defect on a random data line: the same error, naming that line, whatever the blocks
    for name, (edit, what) in DEFECTS.items():
        k = int(rng.integers(7, len(lines)))
        while not lines[k].strip():
            k -= 1
        bad = list(lines)
        bad[k] = edit(bad[k])
        p.write_text("".join(bad), newline="")
        msgs = set()
        for block in (8 << 20, 4096, 777, 97):
            monkeypatch.setattr(motive_rows, "_BLOCK_BYTES", block)
            with pytest.raises(MocapFormatError) as exc:
                read_motive(p)
            msgs.add(str(exc.value))
        (msg,) = msgs
        assert f"line {k + 1}" in msg and what in msg, (name, msg)
