"""Tests of hallnb.paper: the paper's numbers as transcribed, and typed in nowhere else.

The values below are copied by hand from SPEC section 8 (and section 3 / Table I-II of
the paper for the design numbers); the tests check the transcription in hallnb/paper.py
against this second, independent copy.
"""

from __future__ import annotations

import ast
import dataclasses
import io
import json
import subprocess
import sys
import tokenize
from pathlib import Path

import pytest

from hallnb import paper

ROOT = Path(__file__).resolve().parents[1]


def test_strain_errors_are_spec_section_8s():
    # SPEC section 8; paper Sec. III-C (Fig. 6) and III-D (Fig. 8), rad/m
    one = paper.STRAIN_ERRORS["one segment"]
    three = paper.STRAIN_ERRORS["three segments"]
    assert one.max_abs == (3, 3.4, 3)
    assert one.mean_abs == (0.89, 0.82, 0.6)
    assert three.max_abs == (5.17, 4.61, 3.39)
    assert three.mean_abs == (0.73, 0.48, 0.53)
    assert list(paper.STRAIN_ERRORS) == ["one segment", "three segments"]


def test_tip_and_marker_errors_are_spec_section_8s():
    # SPEC section 8; paper Sec. IV-A: mean below 1 mm, max 3.1 mm, 50 mm rod, < 2 %
    assert (paper.TIP_ERROR.mean_mm, paper.TIP_ERROR.max_mm) == (1, 3.1)
    assert (paper.TIP_ERROR.length_mm, paper.TIP_ERROR.pct_of_length) == (50, 2)
    # SPEC section 8; paper Sec. IV-B: max marker error 11 mm (< 5 % of 240 mm)
    assert paper.THREE_SEGMENT.max_marker_mm == 11
    assert (paper.THREE_SEGMENT.length_mm, paper.THREE_SEGMENT.pct_of_length) == (240, 5)


def test_table3_is_spec_section_8s():
    # SPEC section 8; paper Table III, error per marker m1..m5 (mm), rows in its order
    rows = [
        [4.3, 4.3, 3.5, 4.3, 5.5],  # C & S bending (y)
        [6.1, 5.9, 6.5, 7.0, 9.5],  # C & S bending (y & z)
        [5.7, 5.3, 5.1, 6.0, 7.8],  # C bending (y & z) + torsion
        [4.1, 5.1, 6.3, 7.5, 9.0],  # S bending (y & z) + torsion
        [3.4, 5.5, 6.5, 8.9, 11.5],  # combined bending with torsion
    ]
    assert [list(v) for v in paper.TABLE3.values()] == rows
    labels = list(paper.TABLE3)
    assert "(y-axis)" in labels[0] and "Torsion" in labels[2] and labels[4].startswith("Combined")
    assert max(max(v) for v in paper.TABLE3.values()) == pytest.approx(11, abs=0.5)


def test_earth_field_and_data_sizes_are_spec_section_8s():
    # SPEC section 8: orientation alone about 37 uT, deformation about 1500 uT
    assert (paper.EARTH_FIELD.orientation_uT, paper.EARTH_FIELD.deformation_uT) == (37, 1500)
    assert 100 * 37 / 1500 < paper.EARTH_FIELD.pct_of_deformation == 3
    # SPEC section 8: 28,450 samples in 5 min; 150,054 in 25 min
    assert (paper.DATA[1].samples, paper.DATA[1].minutes) == (28450, 5)
    assert (paper.DATA[3].samples, paper.DATA[3].minutes) == (150054, 25)


def test_design_numbers_are_the_papers():
    # paper Table I: strain range and design box (SPEC section 3 names the chosen design)
    assert dict(paper.TABLE1_RANGES) == {
        "strain": (-30, 30),
        "h_mm": (1.5, 3),
        "d_mm": (4, 6),
        "theta_deg": (10, 90),
    }
    # paper Table II: (h mm, d mm, theta deg) -> Omega (1e-3 mT per rad/m)
    table2 = [
        (1.5, 4, 10, 2.6),
        (1.5, 4, 90, 0.44),
        (1.5, 6, 10, 0.33),
        (1.5, 6, 90, 11.3),
        (3, 4, 10, 0.311),
        (3, 4, 90, 20.6),
        (3, 6, 10, 0.15),
        (3, 6, 90, 9.6),
        (2.25, 5, 50, 0.92),
        (1.8, 4.8, 65, 23.6),
    ]
    assert [(r.h_mm, r.d_mm, r.theta_deg, r.omega) for r in paper.TABLE2] == table2
    assert [r.row for r in paper.TABLE2] == ["vertex"] * 8 + ["centroid", "chosen"]
    # the vertices are the corners of Table I's box, the centroid its middle
    box = [paper.TABLE1_RANGES[k] for k in ("h_mm", "d_mm", "theta_deg")]
    corners = {(a, b, c) for a in box[0] for b in box[1] for c in box[2]}
    assert {(r.h_mm, r.d_mm, r.theta_deg) for r in paper.TABLE2[:8]} == corners
    assert (paper.TABLE2[8].h_mm, paper.TABLE2[8].d_mm) == (2.25, 5)
    assert paper.CHOSEN_DESIGN == paper.TABLE2[-1]
    assert (paper.MAGNET.diameter_mm, paper.MAGNET.height_mm) == (6, 2)  # Sec. II-C


def test_table2_frame_holds_table2():
    df = paper.table2_frame()
    assert list(df.columns) == ["row", "h_mm", "d_mm", "theta_deg", "omega_paper_uT_per_rad_m"]
    assert df["omega_paper_uT_per_rad_m"].tolist() == [r.omega for r in paper.TABLE2]
    assert df.iloc[-1]["row"] == "chosen" and df.iloc[-1]["theta_deg"] == 65


def test_numbers_are_frozen():
    with pytest.raises(dataclasses.FrozenInstanceError):
        paper.TIP_ERROR.max_mm = 2.0  # type: ignore[misc]
    with pytest.raises(TypeError):
        paper.TABLE3["new"] = (1, 2, 3, 4, 5)  # type: ignore[index]
    with pytest.raises(TypeError):
        paper.STRAIN_ERRORS["one segment"] = paper.STRAIN_ERRORS["three segments"]  # type: ignore[index]


def test_paper_is_a_leaf_without_pandas():
    code = (
        "import sys; import hallnb; before = set(sys.modules); import hallnb.paper; "
        "new = {m for m in set(sys.modules) - before if m.startswith('hallnb')}; "
        "print(sorted(new), 'pandas' in sys.modules)"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd=ROOT
    ).stdout
    new, pandas = out.strip().rsplit(" ", 1)
    assert ast.literal_eval(new) == ["hallnb.paper"]
    assert pandas == "False"


# --------------------------------------------------------------- no copies elsewhere
#: Numbers of the paper distinctive enough that a literal of them is a copy wherever it
#: stands (Table II and III cells, strain errors, sample counts).
DISTINCTIVE = {
    0.89, 0.82, 0.73, 0.48, 0.53, 5.17, 4.61, 3.39,  # strain errors
    2.6, 0.44, 0.33, 11.3, 0.311, 20.6, 9.6, 0.92, 23.6,  # Table II
    4.3, 6.1, 5.9, 5.7, 7.8, 8.9, 11.5,  # Table III
    28450, 150054,  # data sizes
}  # fmt: skip
#: Numbers of the paper that are a copy when the line they stand on says "paper".
ON_A_PAPER_LINE = DISTINCTIVE | {37, 1500, 3.1, 6.2, 11, 50, 240, 3.4, 0.6, 5.5, 9.5, 9.0}
ALLOWED = {"hallnb/paper.py"}
#: Tables of other sources whose cells may equal a paper number by chance: module -> name.
OTHER_SOURCES = {"hallnb/physics/mlx90393.py": {"DATASHEET_NOISE_MG"}}  # the datasheet's


def _lines_of(source: str, names: set[str]) -> set[int]:
    """The line numbers of the module-level assignments to ``names``."""
    lines: set[int] = set()
    for node in ast.parse(source).body:
        targets = node.targets if isinstance(node, ast.Assign) else [getattr(node, "target", None)]
        if any(isinstance(t, ast.Name) and t.id in names for t in targets):
            lines.update(range(node.lineno, node.end_lineno + 1))
    return lines


def _number_tokens(source: str):
    """``(line number, value, line text)`` of every numeric literal in Python source."""
    lines = source.splitlines()
    for tok in tokenize.generate_tokens(io.StringIO(source).readline):
        if tok.type == tokenize.NUMBER and not tok.string.endswith(("j", "J")):
            yield tok.start[0], ast.literal_eval(tok.string), lines[tok.start[0] - 1]


def _sources():
    for p in sorted((ROOT / "hallnb").rglob("*.py")):
        yield p.relative_to(ROOT).as_posix(), p.read_text()
    for p in sorted((ROOT / "notebooks").glob("*.ipynb")):
        nb = json.loads(p.read_text())
        for i, cell in enumerate(nb["cells"]):
            if cell["cell_type"] == "code":
                src = "".join(cell["source"])
                # IPython magics and shell lines are not Python
                src = "\n".join("" if ln.lstrip().startswith(("%", "!")) else ln
                                for ln in src.splitlines())  # fmt: skip
                yield f"{p.relative_to(ROOT).as_posix()} cell {i}", src


def _copies(name: str, source: str) -> list[str]:
    found = []
    skip = _lines_of(source, OTHER_SOURCES[name]) if name in OTHER_SOURCES else set()
    for line, value, text in _number_tokens(source):
        if line in skip:
            continue
        if value in DISTINCTIVE or (value in ON_A_PAPER_LINE and "paper" in text.lower()):
            found.append(f"{name}:{line}: {value!r} in {text.strip()!r}")
    return found


def test_the_scan_finds_a_copy():
    src = 'x = {"paper": 37, "unit": "uT"}\ny = (0.89, 0.82, 0.6)\nz = 37\n'
    assert [c.split(":")[1] for c in _copies("m.py", src)] == ["1", "2", "2"]


def test_the_scan_skips_only_the_named_table_of_another_source():
    src = "DATASHEET_NOISE_MG = {\n    (0, 5): (11.5, 17.5),\n}\nOTHER = 11.5\n"
    assert [c.split(":")[1] for c in _copies("hallnb/physics/mlx90393.py", src)] == ["4"]
    assert len(_copies("hallnb/other.py", src)) == 2


def test_no_module_or_notebook_holds_a_paper_number():
    found = [c for name, src in _sources() if name not in ALLOWED for c in _copies(name, src)]
    assert not found, "paper numbers typed in outside hallnb/paper.py:\n" + "\n".join(found)
