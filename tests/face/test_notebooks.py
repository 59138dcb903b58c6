"""Notebook hygiene: every pipeline notebook is committed clean and follows the conventions.

The conventions are in docs/reproduce.md; nbmake (pyproject addopts) executes each one.
"""

from __future__ import annotations

import ast
from pathlib import Path

import nbformat
import pytest

from hallnb.face.reproduce.notebooks import (
    NOTEBOOK_NAME,
    find_notebooks,
    parameters_cell,
)

NOTEBOOKS_DIR = Path(__file__).resolve().parents[2] / "notebooks"
NOTEBOOKS = sorted(NOTEBOOKS_DIR.glob("*.ipynb"))


def test_there_are_notebooks_and_their_numbers_are_unique():
    assert NOTEBOOKS, f"no notebooks in {NOTEBOOKS_DIR}"
    found = find_notebooks(NOTEBOOKS_DIR)  # raises on a repeated number
    assert [nb.path for nb in found] == NOTEBOOKS


@pytest.fixture(params=NOTEBOOKS, ids=[p.name for p in NOTEBOOKS])
def path(request) -> Path:
    return request.param


def test_file_name_is_NN_name(path):
    assert NOTEBOOK_NAME.match(path.name), f"{path.name}: expected NN_name.ipynb (lower case)"


def test_committed_without_outputs(path):
    nb = nbformat.read(path, as_version=4)
    nbformat.validate(nb)
    dirty = [
        i + 1
        for i, c in enumerate(nb.cells)
        if c.cell_type == "code" and (c.outputs or c.execution_count is not None)
    ]
    assert not dirty, f"{path.name}: cells {dirty} have outputs or execution counts; clear them"
    assert "papermill" not in nb.metadata, f"{path.name}: an executed copy, not a source"
    injected = [c for c in nb.cells if "injected-parameters" in c.metadata.get("tags", [])]
    assert not injected, f"{path.name}: has papermill's injected-parameters cell"


def test_kernel_is_the_default_python3(path):
    nb = nbformat.read(path, as_version=4)
    assert nb.metadata.get("kernelspec", {}).get("name") == "python3", (
        f"{path.name}: kernelspec must be python3 so papermill and nbmake find it everywhere"
    )


def test_one_parameters_cell_with_the_standard_names(path):
    nb = nbformat.read(path, as_version=4)
    tagged = [i for i, c in enumerate(nb.cells) if "parameters" in c.metadata.get("tags", [])]
    assert len(tagged) == 1, f"{path.name}: expected one cell tagged parameters, got {tagged}"
    assert parameters_cell(nb) == tagged[0]
    assert nb.cells[tagged[0]].cell_type == "code"
    params = find_notebooks(path.parent, [path.stem])[0].parameters
    for name in ("out_dir", "seed"):
        assert name in params, f"{path.name}: the parameters cell must declare {name}"
    defaults = {k: ast.literal_eval(v["default"]) for k, v in params.items()}
    assert defaults["out_dir"] is None, f"{path.name}: out_dir must default to None"
    assert isinstance(defaults["seed"], int) and not isinstance(defaults["seed"], bool)
    if "data_dir" in params:
        assert defaults["data_dir"] is None, f"{path.name}: data_dir must default to None"
    if "quick" in params:  # nbmake runs the defaults: they must be the small sizes
        assert defaults["quick"] is True, f"{path.name}: quick must default to True"


def test_parameter_defaults_are_literals(path):
    """papermill replaces them by value; a default that is an expression could not round-trip."""
    for name, p in find_notebooks(path.parent, [path.stem])[0].parameters.items():
        try:
            ast.literal_eval(p["default"])
        except ValueError:
            pytest.fail(f"{path.name}: parameter {name} = {p['default']} is not a literal")


OUTPUT_CALLS = {"save_figure": 2, "save_table": 2, "record_results": 2}  # out_dir's position


def test_outputs_go_through_out_dir(path):
    """Every hallnb.face.outputs call (and slider_or_static with save_as) passes out_dir on."""
    nb = nbformat.read(path, as_version=4)
    bad = []
    for i, cell in enumerate(nb.cells):
        if cell.cell_type != "code":
            continue
        source = "\n".join(  # IPython magics and shell lines are not Python
            "" if ln.lstrip().startswith(("%", "!")) else ln for ln in cell.source.splitlines()
        )
        for node in ast.walk(ast.parse(source)):
            if not isinstance(node, ast.Call):
                continue
            name = getattr(node.func, "id", getattr(node.func, "attr", None))
            keywords = {k.arg for k in node.keywords}
            if name in OUTPUT_CALLS:
                ok = "out_dir" in keywords or len(node.args) > OUTPUT_CALLS[name]
            elif name == "slider_or_static" and "save_as" in keywords:
                ok = "out_dir" in keywords
            else:
                continue
            if not ok:
                bad.append(f"cell {i + 1}, line {node.lineno}: {name}(...)")
    assert not bad, f"{path.name}: pass out_dir to {bad}"


def test_every_figure_the_notebooks_save_has_a_caption_in_the_report():
    import re

    from hallnb.face.headlines import figure_caption

    names = set()
    # the notebooks' code cells and their steps in the package (hallnb/face/steps_NN.py)
    steps = sorted((NOTEBOOKS_DIR.parent / "hallnb" / "face").glob("steps_*.py"))
    sources = [p.read_text() for p in steps]
    for path in NOTEBOOKS:
        cells = nbformat.read(path, as_version=4).cells
        sources += [c.source for c in cells if c.cell_type == "code"]
    for source in sources:
        names |= set(re.findall(r'save_figure\(\s*\w+,\s*f?"([^"]+)"', source))
        names |= set(re.findall(r'save_as="([^"]+)"', source))
        names |= set(re.findall(r'f?"(\d\d_[^"/]+)\.gif"', source))
    assert len(names) > 15, names
    # f-string fields become a sample value, as in 04_timeseries_3seg_cs-y
    missing = [n for n in sorted(names) if figure_caption(re.sub(r"\{[^}]*\}", "3", n)) is None]
    assert not missing, (
        f"figures without a caption in hallnb.face.headlines.FIGURE_CAPTIONS: {missing}"
    )


def test_no_cell_branches_on_where_the_takes_come_from(path):
    """One road: the same cells for a lab's data folder and the simulated one; only the
    library resolves ``data_dir=None`` to the simulated folder (hallnb.face.pipeline)."""
    import re

    nb = nbformat.read(path, as_version=4)
    switch = re.compile(r"\b(data_dir\s+is\s+(not\s+)?None|if\s+.*\b(simulated|own_takes)\b)")
    bad = [
        i + 1
        for i, c in enumerate(nb.cells)
        if c.cell_type == "code"
        and "parameters" not in c.metadata.get("tags", [])
        and switch.search(c.source)
    ]
    assert not bad, f"{path.name}: cells {bad} branch on where the takes come from"
