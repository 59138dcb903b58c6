"""hallnb reproduce on throwaway notebooks: parameters, layout, failures, seeds, report.

The notebooks here are tiny but real: papermill runs them in real kernels (seconds each:
those tests are marked slow).
"""

from __future__ import annotations

import json
import statistics
from pathlib import Path

import nbformat
import pytest
from nbformat.v4 import new_code_cell, new_markdown_cell, new_notebook

from hallnb.data.folder import find_rigs
from hallnb.errors import InputError
from hallnb.face.cli import main
from hallnb.face.headlines import HEADLINES
from hallnb.face.report import (
    aggregate_seeds,
    flatten_results,
    markdown_to_html,
    read_results,
    write_report,
)
from hallnb.face.reproduce import reproduce
from hallnb.face.reproduce.notebooks import (
    find_notebooks,
    parse_param,
    parse_parameters,
    select_parameters,
)
from tests.rigs import make_rig

NOTEBOOKS = Path(__file__).resolve().parents[2] / "notebooks"
STANDARD = "out_dir: str | None = None  # results root\nseed: int = 0  # root of the generators\n"


def write_notebook(path: Path, parameters: str, *cells: str, markdown_first: bool = False) -> Path:
    body = [new_code_cell(parameters, metadata={"tags": ["parameters"]})]
    body += [new_code_cell(c) for c in cells]
    if markdown_first:
        body.insert(0, new_markdown_cell("# a notebook"))
    nb = new_notebook(
        cells=body,
        metadata={"kernelspec": {"name": "python3", "language": "python", "display_name": "P"}},
    )
    path.parent.mkdir(parents=True, exist_ok=True)
    nbformat.write(nb, path)
    return path


@pytest.fixture
def notebooks(tmp_path) -> Path:
    return make_notebooks(tmp_path / "notebooks")


def make_notebooks(d: Path) -> Path:
    """The throwaway notebooks 01 to 04 (02 declares data_dir: the per-seed one) in ``d``."""
    write_notebook(
        d / "01_alpha.ipynb",
        STANDARD + "quick: bool = True  # small sizes; reproduce passes quick=False\n"
        "n: int | None = None  # None: 2 if quick else 5\n",
        "import os\n"
        "from hallnb.face.interactive import is_interactive\n"
        "from hallnb.face.outputs import record_results\n"
        "n = (2 if quick else 5) if n is None else n",
        'record_results("01_alpha", {\n'
        '    "quick": quick, "n": n, "interactive": is_interactive(),\n'
        '    "env_out": os.environ["HALLNB_OUT"],\n'
        '    "table2": {"omega": {"ours": [1.5 + seed] * 10, "unit": "1e-3 mT/(rad/m)"}},\n'
        '    "one_segment": {"tip_error_max": {"ours": 2.25, "paper": 3.1, "unit": "mm"}},\n'
        "}, out_dir)",
    )
    write_notebook(
        d / "02_beta.ipynb",
        STANDARD + "data_dir: str | None = None  # the user's takes\n"
        'port: str | None = "hallsim://"  # a board; None: none\n',
        'assert "quick" not in dir(), "quick was passed although 02 does not declare it"\n'
        "import os\n"
        "from hallnb.face.outputs import record_results\n"
        'record_results("02_beta", {"data_dir": data_dir, "samples": 100 + seed, "port": port,'
        ' "env_out": os.environ["HALLNB_OUT"],'
        ' "nested": {"errors": [seed, 2 * seed]}}, out_dir)',
    )
    write_notebook(
        d / "03_gamma.ipynb",
        STANDARD,
        "x = 1",
        'raise ValueError(f"boom at seed {seed}")',
        markdown_first=True,
    )
    write_notebook(d / "04_delta.ipynb", STANDARD, "y = 2")
    (d / "notes.ipynb").write_text("not a pipeline notebook, ignored")
    return d


def stage_results(root: Path, stage: str) -> dict:
    return json.loads((root / "tables" / f"results_{stage}.json").read_text())


# --------------------------------------------------------------------- parameters


def figure_groups(md: str) -> tuple[str, dict[str, list[str]]]:
    """The report's *Figures* section, and its headings (``rig one``, ...) -> the names of
    the figures under each."""
    figs = md[md.index("## Figures") : md.index("## Tables")]
    groups: dict[str, list[str]] = {}
    head = None
    for ln in figs.splitlines():
        if ln.startswith("### "):
            head = ln[4:]
        elif ln.startswith("#### "):
            groups.setdefault(head, []).append(ln[5:])
    return figs, groups


def test_parse_parameters_reads_annotations_comments_and_multiline_defaults():
    src = (
        "# a comment line\n"
        "out_dir: str | None = None  # where; e.g. out_dir=/tmp\n"
        "seed = 3\n"
        "sizes: dict[str, int] = {\n    'a': 1,\n    'b': 2,\n}  # per stage\n"
        "import math\n"
        "x, y = 1, 2\n"
    )
    p = parse_parameters(src)
    assert list(p) == ["out_dir", "seed", "sizes"]
    assert p["out_dir"] == {
        "name": "out_dir",
        "inferred_type_name": "str | None",
        "default": "None",
        "help": "where; e.g. out_dir=/tmp",
    }
    assert p["seed"]["default"] == "3" and p["seed"]["help"] == ""
    assert p["sizes"]["default"].startswith("{") and p["sizes"]["help"] == "per stage"
    with pytest.raises(InputError, match="line 1"):
        parse_parameters("seed = = 1")


def test_select_parameters_passes_only_what_a_notebook_declares(notebooks):
    found = {nb.stem: nb for nb in find_notebooks(notebooks)}
    offered = {"out_dir": "o", "seed": 1, "quick": False, "data_dir": "d", "n": 3}
    assert select_parameters(found["01_alpha"].parameters, offered) == {
        "out_dir": "o",
        "seed": 1,
        "quick": False,
        "n": 3,
    }
    assert select_parameters(found["02_beta"].parameters, {**offered, "port": None}) == {
        "out_dir": "o",
        "seed": 1,
        "data_dir": "d",
        "port": None,
    }
    # data-dependent (declares data_dir) notebooks are the ones rerun per seed
    assert [s for s, nb in found.items() if nb.seeded] == ["02_beta"]


def test_find_notebooks_order_only_and_errors(notebooks):
    assert [nb.stem for nb in find_notebooks(notebooks)] == [
        "01_alpha",
        "02_beta",
        "03_gamma",
        "04_delta",
    ]
    assert [nb.stem for nb in find_notebooks(notebooks, ["03", "01_alpha"])] == [
        "01_alpha",
        "03_gamma",
    ]
    with pytest.raises(InputError, match=r"--only \['07'\]: no such notebook"):
        find_notebooks(notebooks, ["07"])
    write_notebook(notebooks / "01_again.ipynb", STANDARD)
    with pytest.raises(InputError, match="share the number"):
        find_notebooks(notebooks)


def test_parse_param():
    assert parse_param("segments=3") == ("segments", 3)
    assert parse_param("sizes=[1, 2]") == ("sizes", [1, 2])
    assert parse_param("name=three-seg") == ("name", "three-seg")
    with pytest.raises(InputError, match="NAME=VALUE"):
        parse_param("3=x")


# --------------------------------------------------------------------- runs


@pytest.mark.slow
def test_quick_run_writes_results_executed_copies_and_report(notebooks, tmp_path, capsys):
    takes = tmp_path / "takes"  # a rig of one short take, checked before anything runs
    make_rig(takes, "one_segment", 1, {"t": ("train", "train", 5.0, 0)})
    out = tmp_path / "out"
    argv = ["reproduce", "--quick", "--notebooks", str(notebooks), "--out", str(out)]
    rc = main([*argv, "--only", "01", "02", "--data", str(takes), "--no-progress"])
    printed = capsys.readouterr().out
    assert rc == 0, printed
    assert "[1/2] 01_alpha ..." in printed and "[2/2] 02_beta ok in" in printed
    assert "rig one_segment: 1 training and 0 test take(s)" in printed
    a = stage_results(out, "01_alpha")
    assert a["quick"] is True and a["n"] == 2  # the notebook's own small size
    assert a["interactive"] is False and a["env_out"] == str(out)
    b = stage_results(out, "02_beta")
    assert b["data_dir"] == str(takes.resolve())
    assert b["port"] is None  # with --data nothing is simulated: no simulated board either
    # executed copies under OUT/executed, nothing written beside the sources
    assert sorted(p.name for p in (out / "executed").iterdir()) == [
        "01_alpha.ipynb",
        "02_beta.ipynb",
    ]
    assert sorted(p.name for p in notebooks.iterdir()) == [
        "01_alpha.ipynb",
        "02_beta.ipynb",
        "03_gamma.ipynb",
        "04_delta.ipynb",
        "notes.ipynb",
    ]
    run = json.loads((out / "run.json").read_text())
    assert [r["notebook"] for r in run["runs"]] == ["01_alpha", "02_beta"]
    assert all(r["ok"] and r["wall_s"] > 0 for r in run["runs"])
    assert run["runs"][1]["parameters"] == {
        "out_dir": str(out),
        "seed": 0,
        "data_dir": str(takes.resolve()),
        "port": None,
    }
    assert run["rigs"] == [{"name": "one_segment", "segments": 1, "simulated": False}]
    report = (out / "report.md").read_text()
    magnetic = "the magnetic model (Magpylib), no takes"
    assert f"| one segment: max tip error |  | 3.1 | 2.25 | mm | 01_alpha | {magnetic} |" in report
    assert "| 1.5 | mm" not in report
    assert f"| 20.6 | 1.5 | 1e-3 mT/(rad/m) | 01_alpha | {magnetic} |" in report
    assert "notebook 05 (shape reconstruction" in report and "was not run" in report
    assert f"- data: {takes.resolve()} (one_segment: 1 segment(s), recorded)" in report
    # a one-segment rig only: the three-segment rows are left out, in one line
    assert "No three-segment rig in this run's data: its rows of the paper are left out." in report
    rows = [ln for ln in report.splitlines() if ln.startswith("| ")]
    assert not [r for r in rows if r.startswith(("| three segments", "| Table III"))]
    assert "`three_segments." not in report and "`table3." not in report  # not "missing"
    assert (out / "report.html").read_text().count("<table>") >= 3
    # the report can be rewritten from run.json without running anything
    (out / "report.md").unlink()
    assert main(["reproduce", "--out", str(out), "--report-only"]) == 0
    assert (out / "report.md").read_text() == report
    assert main(["reproduce", "--out", str(tmp_path / "nothing"), "--report-only"]) == 1
    assert "run.json: no such file" in capsys.readouterr().err


@pytest.mark.slow
def test_full_sizes_by_default_and_extra_parameters(notebooks, tmp_path, capsys):
    out = tmp_path / "out"
    base = ["reproduce", "--notebooks", str(notebooks), "--out", str(out), "--only", "01"]
    assert main([*base, "-p", "n=7", "--no-progress"]) == 0
    a = stage_results(out, "01_alpha")
    assert a["quick"] is False and a["n"] == 7
    capsys.readouterr()
    assert main([*base, "-p", "segments=3"]) == 1  # nobody declares it: say so, run nothing
    err = capsys.readouterr().err
    assert "--param segments: no selected notebook declares it" in err and "'n'" in err


@pytest.mark.slow
def test_a_failing_notebook_names_notebook_cell_and_executed_copy(notebooks, tmp_path, capsys):
    out = tmp_path / "out"
    argv = ["reproduce", "--quick", "--notebooks", str(notebooks), "--out", str(out)]
    rc = main([*argv, "--only", "03", "04", "--no-progress"])
    captured = capsys.readouterr()
    assert rc == 1
    executed = out / "executed" / "03_gamma.ipynb"
    # markdown (1), parameters (2), x = 1 (3), raise (4): the injected cell counts as In [2]
    # of the executed copy, not as a cell of the source
    assert "03_gamma (seed 0) failed in cell 4 (In [4])" in captured.err
    assert "ValueError: boom at seed 0" in captured.err and str(executed) in captured.err
    assert "skipping the notebooks after it: 04_delta" in captured.out
    nb = nbformat.read(executed, as_version=4)
    errors = [o for c in nb.cells if c.cell_type == "code" for o in c.outputs if "ename" in o]
    assert errors and errors[0]["evalue"] == "boom at seed 0" and errors[0]["traceback"]
    report = (out / "report.md").read_text()
    assert "| 03_gamma | 0 | FAILED in cell 4: ValueError: boom at seed 0 |" in report
    assert not (out / "executed" / "04_delta.ipynb").exists()


@pytest.mark.slow
def test_a_cell_timeout_and_a_dead_kernel_are_reported_with_their_cell(tmp_path):
    d = tmp_path / "nb"
    write_notebook(d / "01_slow.ipynb", STANDARD, "import time", "time.sleep(60)")
    write_notebook(d / "02_dies.ipynb", STANDARD, "import os", "os._exit(3)")
    quiet = {"progress_bar": False, "log": lambda _: None, "write_report": False}
    slow = reproduce(d, out=tmp_path / "a", only=["01"], cell_timeout=1, **quiet).runs[0]
    assert slow.wall_s < 30 and slow.failure is not None
    assert slow.failure.describe() == (
        "cell 3 (In [4]): `time.sleep(60)`: Timeout: the cell ran longer than 1 s"
    )
    dead = reproduce(d, out=tmp_path / "b", only=["02"], **quiet).runs[0]
    assert dead.failure is not None and dead.failure.cell == 3
    assert dead.failure.ename == "DeadKernelError"


@pytest.mark.slow
def test_seeds_run_in_parallel_and_report_mean_and_spread(notebooks, tmp_path):
    out = tmp_path / "out"
    seeds = [0, 3]
    result = reproduce(
        notebooks,
        out=out,
        quick=True,
        seeds=seeds,
        only=["01", "02"],
        jobs=2,
        progress_bar=False,
        log=lambda _: None,
    )
    assert result.ok, [r.describe_failure() for r in result.failures]
    # 01 (no data_dir) once, in OUT; 02 once per seed, each in its own folder
    assert [(r.notebook, r.seed) for r in result.runs] == [
        ("01_alpha", 0),
        ("02_beta", 0),
        ("02_beta", 3),
    ]
    for s in seeds:
        b = stage_results(out / "seeds" / f"seed-{s}", "02_beta")
        assert b["samples"] == 100 + s and b["env_out"] == str(out / "seeds" / f"seed-{s}")
        # 02 reads a data folder: without --data its chain simulated the paper's rigs there
        sim = out / "seeds" / f"seed-{s}" / "data" / "simulated"
        assert b["data_dir"] == str(sim) and b["port"] == "hallsim://"  # its own default
        rigs = find_rigs(sim)
        assert [r.name for r in rigs] == ["one-segment", "three-segment"]
        assert json.loads((rigs[0].train[0].path / "take.json").read_text())["seed"] == 1000 * s
        assert (out / "executed" / f"seed-{s}" / "02_beta.ipynb").is_file()
    samples = result.seeds_summary["02_beta:samples"]
    values = [100 + s for s in seeds]
    assert samples["mean"] == pytest.approx(statistics.mean(values))
    assert samples["std"] == pytest.approx(statistics.stdev(values))
    assert (samples["min"], samples["max"], samples["n"]) == (100, 103, 2)
    on_disk = json.loads((out / "seeds_summary.json").read_text())
    assert on_disk["02_beta:nested.errors[1]"]["mean"] == pytest.approx(2 * statistics.mean(seeds))
    report = (out / "report.md").read_text()
    assert "| nested.errors[1] |  | 3 ± 4.24 (n=2) |" in report
    assert "| one segment: max tip error |  | 3.1 | 2.25 | mm | 01_alpha |" in report


# --------------------------------------------------------------------- results and report


def test_flatten_results_nested_lists_and_leaves():
    flat = flatten_results(
        {
            "a": 1,
            "b": {
                "c": {
                    "ours": [1.0, 2.0],
                    "paper": [3, 4],
                    "unit": "mm",
                    "labels": ["x", "y"],
                    "source": "rig: recorded takes t",
                }
            },
            "d": [5, {"e": 6}],
            "f": {"ours": 7.5, "paper": "< 8", "note": "n"},
            "g": "text",
        }
    )
    assert list(flat) == ["a", "b.c[0]", "b.c[1]", "d[0]", "d[1].e", "f", "g"]
    assert flat["b.c[1]"].ours == 2.0 and flat["b.c[1]"].paper == 4
    assert flat["b.c[1]"].label == "y" and flat["b.c[1]"].unit == "mm"
    assert flat["b.c[0]"].source == flat["b.c[1]"].source == "rig: recorded takes t"
    assert flat["f"].source is None
    assert flat["f"].paper == "< 8" and flat["f"].note == "n" and flat["g"].ours == "text"


def test_aggregate_seeds_against_statistics():
    per_seed = {
        0: {"04_x": {"err": {"ours": [0.5, 0.7], "paper": [0.89, 0.82]}, "ok": True, "n": 10}},
        1: {"04_x": {"err": {"ours": [0.9, 0.6], "paper": [0.89, 0.82]}, "ok": False, "n": 10}},
        2: {"04_x": {"err": {"ours": [0.4, 0.8], "paper": [0.89, 0.82]}, "ok": True}},
    }
    s = aggregate_seeds(per_seed)
    assert set(s) == {"04_x:err[0]", "04_x:err[1]", "04_x:n"}  # booleans are not numbers
    e0 = s["04_x:err[0]"]
    assert e0["mean"] == pytest.approx(statistics.mean([0.5, 0.9, 0.4]))
    assert e0["std"] == pytest.approx(statistics.stdev([0.5, 0.9, 0.4]))
    assert (e0["min"], e0["max"], e0["seeds"], e0["paper"]) == (0.4, 0.9, [0, 1, 2], 0.89)
    assert s["04_x:n"]["n"] == 2 and s["04_x:n"]["std"] == 0.0  # seed 2 lacks it
    one = aggregate_seeds({5: {"s": {"v": 2.0}}})["s:v"]
    assert one["std"] is None and one["mean"] == 2.0


def test_report_puts_the_paper_beside_ours_and_names_what_is_missing(tmp_path):
    root = tmp_path / "res"
    (root / "tables").mkdir(parents=True)
    (root / "figures").mkdir()
    (root / "figures" / "05_shape.png").write_bytes(b"\x89PNG")
    (root / "tables" / "results_05_shape.json").write_text(
        json.dumps(
            {
                "one_segment": {
                    "tip_error_mean": {"ours": 0.84, "unit": "mm"},
                    "tip_error_max": {"ours": 2.5, "paper": 3.0, "unit": "mm"},
                },
                "table3": {"c_s_bending_y": {"ours": [4.0, 4.1, 3.9, 4.2, 5.0], "unit": "mm"}},
                "extra": {"ours": 1.25, "paper": 2, "unit": "s"},
            }
        )
    )
    manifest = {
        "seeds": [0],
        "quick": True,
        "results_root": str(root),
        "results_dirs": {"0": str(root)},
        "notebooks": [{"stem": "04_net", "seeded": False}, {"stem": "05_shape", "seeded": False}],
        "runs": [
            {
                "notebook": "04_net",
                "seed": 0,
                "ok": False,
                "wall_s": 1.0,
                "executed": str(tmp_path / "out" / "executed" / "04_net.ipynb"),
                "parameters": {"seed": 0, "quick": True},
                "failure": {"cell": 3, "ename": "KeyError", "evalue": "'x' | y"},
            },
        ],
        "versions": {"numpy": "9.9"},
    }
    path = write_report(tmp_path / "out", manifest)
    md = path.read_text()
    unknown = "(the notebook did not record it)"  # where its takes came from
    assert f"| one segment: mean tip error |  | < 1 | 0.84 | mm | 05_shape | {unknown} |" in md
    assert "| Table III: C & S bending (y) [2] | m1 | 4.3 | 4 | mm | 05_shape |" in md
    assert "[2] Table III: the paper's m1..m5 sit 160-240 mm along the rod" in md
    assert "mean Euclidean error per marker" in md and "header says MSE" in md
    assert "| what | | paper | ours | unit | from | source |" in md
    assert "this run's data: the paper's two rigs, simulated)" in md
    assert "|  | m5 | 5.5 | 5 | mm | 05_shape |" in md
    assert "| extra |  | 1.25 | 2 | s |" in md
    assert '<details markdown="1"><summary>05_shape (1 numbers)</summary>' in md
    assert "*Reconstructed rod" not in md and "*(no caption)*" in md  # 05_shape.png
    assert "### Not of one rig" in md  # no rig in its name
    assert "| 3.1 | 2.5 (its paper value 3 differs) | mm | 05_shape |" in md
    assert "`table2.omega`, all): notebook 01 (layout design (Table II)) was not run" in md
    assert "`one_segment.strain_error_max`, all): 04_net failed" in md
    assert "FAILED in cell 3: KeyError: 'x' / y" in md  # a | would break the table
    assert "![05_shape](../res/figures/05_shape.png)" in md
    assert "[04_net.ipynb](executed/04_net.ipynb)" in md and "| numpy | 9.9 |" in md
    page = (tmp_path / "out" / "report.html").read_text()
    assert 'src="../res/figures/05_shape.png"' in page
    assert "<details>" in page and "<td>1.25</td>" in page  # the fold's table, rendered
    assert "## Warnings" not in md  # no notebook printed one
    n_numbers = sum(len(h.paper) if isinstance(h.paper, list) else 1 for h in HEADLINES)
    assert md.count(" | 05_shape |") == 2 + 5  # every found number once, the rest "missing"
    assert md.count("| missing |") == n_numbers - 7


def test_read_results_names_a_broken_file(tmp_path):
    (tmp_path / "tables").mkdir()
    (tmp_path / "tables" / "results_02_x.json").write_text("{bad")
    with pytest.raises(InputError, match=r"results_02_x\.json: not valid JSON \(line 1"):
        read_results(tmp_path)


def test_markdown_to_html_tables_folds_links_and_images():
    text = (
        "# T\n\n- a `b`\n\n| x | y |\n|---|---|\n| [l](p.md) | ![i](f.png) |\n\npara\ngraph\n\n"
        '<details markdown="1"><summary>s &amp; t</summary>\n\n| k | v |\n|---|---|\n'
        "| 1 | 2 |\n\n</details>\n"
    )
    page = markdown_to_html(text, title="a <b>")
    assert page.startswith("<!DOCTYPE html>") and "<title>a &lt;b&gt;</title>" in page
    assert "<h1>T</h1>" in page and "<li>a <code>b</code></li>" in page
    assert "<th>x</th>" in page and '<td><a href="p.md">l</a></td>' in page
    assert 'src="f.png"' in page and "<p>para\ngraph</p>" in page
    # the Markdown inside a fold is rendered too (md_in_html), not left as text
    fold = page[page.index("<details>") : page.index("</details>")]
    assert "<summary>s &amp; t</summary>" in fold and "<td>2</td>" in fold and "|" not in fold


def _running(executed: Path, source: str) -> bool:
    """Whether papermill has marked the cell ``source`` of an executed copy as running."""
    try:
        nb = nbformat.read(executed, as_version=4)
    except (OSError, ValueError, KeyError):  # not there yet, or being written
        return False
    return any(
        c.source == source and c.metadata.get("papermill", {}).get("status") == "running"
        for c in nb.cells
    )


@pytest.mark.slow
def test_interrupting_reproduce_names_the_cell_and_keeps_a_manifest(tmp_path):
    import os
    import signal
    import subprocess
    import sys
    import time

    d = tmp_path / "nb"
    write_notebook(d / "01_fast.ipynb", STANDARD, "x = 1")
    write_notebook(d / "02_slow.ipynb", STANDARD, "import time", "time.sleep(120)")
    out = tmp_path / "out"
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "hallnb",
            "reproduce",
            "--quick",
            "--no-progress",
            "--notebooks",
            str(d),
            "--out",
            str(out),
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )
    deadline = time.monotonic() + 90
    started = False
    lines = []
    while time.monotonic() < deadline:
        line = proc.stdout.readline()
        lines.append(line)
        if "[2/2] 02_slow ..." in line:
            started = True
            break
    assert started, "".join(lines)
    executed = out / "executed" / "02_slow.ipynb"
    while time.monotonic() < deadline and not _running(executed, "time.sleep(120)"):
        time.sleep(0.2)  # until papermill has started the sleeping cell
    assert _running(executed, "time.sleep(120)")
    time.sleep(1.0)  # papermill marks the cell before it sends it to the kernel
    proc.send_signal(signal.SIGINT)
    try:
        _, err = proc.communicate(timeout=60)
    except subprocess.TimeoutExpired:
        proc.kill()
        _, err = proc.communicate()
        pytest.fail(f"hallnb reproduce did not end 60 s after SIGINT; its stderr:\n{err[-4000:]}")
    assert proc.returncode == 130, err
    assert "interrupted in 02_slow (seed 0) failed in cell 3" in err, err
    manifest = json.loads((out / "run.json").read_text())
    assert manifest["interrupted"] is True
    assert [r["ok"] for r in manifest["runs"]] == [True, False]
    assert manifest["runs"][1]["failure"]["ename"] == "KeyboardInterrupt"
    assert (out / "report.md").is_file()


def test_reproduce_has_a_default_cell_timeout():
    from hallnb.face.cli import build_parser
    from hallnb.face.cli.reproduce import _cell_timeout
    from hallnb.face.reproduce import DEFAULT_CELL_TIMEOUT_S

    args = build_parser().parse_args(["reproduce"])
    assert _cell_timeout(args.timeout, DEFAULT_CELL_TIMEOUT_S) == DEFAULT_CELL_TIMEOUT_S > 0
    assert _cell_timeout(0.0, DEFAULT_CELL_TIMEOUT_S) is None
    with pytest.raises(InputError, match="--timeout -1"):
        _cell_timeout(-1.0, DEFAULT_CELL_TIMEOUT_S)


def _rigs(tmp_path, spec):
    """Rig folders ``{name: (segments, [test takes])}`` (empty take folders, a rig's
    manipulator.json), as find_rigs reads them."""
    from hallnb.data.folder import find_rigs
    from hallnb.kernels.manipulator import Manipulator

    for name, (segments, tests) in spec.items():
        for role, take in [("train", "a"), *(("test", t) for t in tests)]:
            (tmp_path / "data" / name / role / take).mkdir(parents=True)
        man = Manipulator.one_segment() if segments == 1 else Manipulator.three_segment()
        man.save(tmp_path / "data" / name / "manipulator.json")
    return find_rigs(tmp_path / "data")


def _manifest(root, stems, rigs=None, runs=(), data_dir="/data/my rig"):
    m = {
        "seeds": [0],
        "results_root": str(root),
        "results_dirs": {"0": str(root)},
        "data_dir": data_dir,
        "notebooks": [{"stem": s} for s in stems],
        "runs": list(runs),
    }
    if rigs is not None:
        m["rigs"] = rigs
    return m


def test_report_derives_the_papers_percentages_and_groups_the_figures_by_rig(tmp_path):
    import pandas as pd

    from hallnb.face import steps_05
    from hallnb.face.headlines import figure_caption
    from hallnb.shape.reconstruct import MODE_LABELS

    rigs = _rigs(tmp_path, {"one": (1, ["twist-circle"]), "one-b": (1, []),
                            "three": (3, ["cs-y"])})  # fmt: skip
    root = tmp_path / "res"
    (root / "tables").mkdir(parents=True)
    (root / "figures").mkdir()
    names = ("05_snapshots_three_cs-y.png", "05_animation_three_cs-y.gif",
             "02_fields_one_a.png", "02_fields_one-b_a.png", "01_layout.png")  # fmt: skip
    for name in names:
        (root / "figures" / name).write_bytes(b"x")
    tips = pd.DataFrame(
        {"mean": [0.5], "max": [1.5], "frames": [100.0]},
        index=pd.MultiIndex.from_tuples([("one", "twist-circle")], names=["rig", "take"]),
    )
    mean = pd.DataFrame(
        {f"m{i} ours": [float(i)] for i in range(1, 6)}, index=[MODE_LABELS["cs-y"]]
    )
    res = steps_05.results(rigs, tips, {"three": {"mean": mean}})
    assert res["one_segment"]["tip_error_mean_percent_of_length"]["ours"] == pytest.approx(1.0)
    assert res["one_segment"]["tip_error_max_percent_of_length"]["ours"] == pytest.approx(3.0)
    pct = res["three_segments"]["marker_error_max_percent_of_length"]["ours"]
    assert pct == pytest.approx(100 * 5 / 240)
    (root / "tables" / "results_05_shape.json").write_text(json.dumps(res))
    (root / "tables" / "results_02_acq.json").write_text(
        json.dumps(
            {"earth_field_measured": {"orientation": {"ours": 40.0}, "deformation": {"ours": 2000}}}
        )
    )
    kinds = [{"name": r.name, "segments": r.manipulator.n_segments, "simulated": False}
             for r in rigs]  # fmt: skip
    md = write_report(tmp_path / "out", _manifest(root, ["02_acq", "05_shape"], kinds)).read_text()
    assert "| one segment: mean tip error, % of the rod length" in md
    assert "| < 2 | 1 | % | 05_shape | one: recorded takes twist-circle |" in md
    assert "| < 5 | 2.08 | % | 05_shape | three: recorded takes cs-y |" in md
    assert "| < 3 | 2 | % | 02_acq |" in md  # 40 / 2000 uT, computed by the report
    assert "this run's data: the takes in /data/my rig" in md
    assert "- data: /data/my rig (one: 1 segment(s), recorded; one-b: 1 segment(s), " in md
    # the figures of each rig under its own heading ("one-b" is not "one"'s)
    figs, groups = figure_groups(md)
    assert groups == {
        "rig one": ["02_fields_one_a"],
        "rig one-b": ["02_fields_one-b_a"],
        "rig three": ["05_animation_three_cs-y", "05_snapshots_three_cs-y"],
        "Not of one rig": ["01_layout"],
    }
    assert "![05_animation_three_cs-y](../res/figures/05_animation_three_cs-y.gif)" in figs
    assert f"*{figure_caption('05_snapshots_three_cs-y')}*" in figs
    assert figure_caption("05_errors_one_twist-circle").startswith("Distance between")
    assert figure_caption("04_timeseries_three_cs-y_truth") != figure_caption(
        "04_timeseries_three_cs-y"
    )
    assert figure_caption("99_unknown") is None


def test_report_leaves_out_the_rows_of_a_rig_kind_not_in_the_run(tmp_path):
    root = tmp_path / "res"
    (root / "tables").mkdir(parents=True)
    (root / "tables" / "results_02_acq.json").write_text(
        json.dumps({"three_segments": {"samples": {"ours": 2700, "source": "lab: recorded"}}})
    )
    rigs = [{"name": "lab", "segments": 3, "simulated": False}]
    md = write_report(tmp_path / "out", _manifest(root, ["02_acq", "04_net"], rigs)).read_text()
    assert md.count("rig in this run's data") == 1
    assert "No one-segment rig in this run's data: its rows of the paper are left out." in md
    rows = [ln for ln in md.splitlines() if ln.startswith("| ")]
    assert not [r for r in rows if r.startswith("| one segment")]
    assert (
        "| three segments: samples in the take |  | 150054 | 2700 |  | 02_acq | lab: recorded |"
        in md
    )
    assert "`one_segment." not in md  # not listed as missing either
    assert "`three_segments.strain_error_max`, all): 04_net was skipped" in md
    # without rigs in run.json (an older run): every row
    md = write_report(tmp_path / "out2", _manifest(root, ["02_acq"])).read_text()
    assert "rig in this run's data" not in md and "| one segment: samples in the take |" in md


def test_readme_figures_are_refreshed_from_the_run(tmp_path):
    from hallnb.face.reproduce.run import refresh_readme_figures

    (tmp_path / "README.md").write_text(
        "![a](docs/figures/01_a.png)\n![b](docs/figures/02_b.gif) ![c](docs/figures/03_c.png)\n"
    )
    (tmp_path / "figures").mkdir()
    (tmp_path / "docs" / "figures").mkdir(parents=True)
    (tmp_path / "figures" / "01_a.png").write_bytes(b"new a")
    (tmp_path / "figures" / "02_b.gif").write_bytes(b"new b")
    (tmp_path / "docs" / "figures" / "01_a.png").write_bytes(b"old a")
    (tmp_path / "docs" / "figures" / "03_c.png").write_bytes(b"old c")
    said = []
    copied = refresh_readme_figures(tmp_path, said.append)
    assert sorted(p.name for p in copied) == ["01_a.png", "02_b.gif"]
    assert (tmp_path / "docs" / "figures" / "01_a.png").read_bytes() == b"new a"
    assert (tmp_path / "docs" / "figures" / "02_b.gif").read_bytes() == b"new b"
    assert (tmp_path / "docs" / "figures" / "03_c.png").read_bytes() == b"old c"
    assert any("did not make" in s and "03_c.png" in s for s in said)


def _warnings_section(md: str) -> str:
    """The report's warnings section, up to the next section (or the missing numbers)."""
    rest = md[md.index("## Warnings") + 3 :]
    ends = [i for i in (rest.find("\n## "), rest.find("\n### Missing")) if i >= 0]
    return rest[: min(ends)] if ends else rest


def test_report_says_per_number_what_it_was_computed_on_and_lists_warnings(tmp_path):
    root = tmp_path / "res"
    (root / "tables").mkdir(parents=True)
    (root / "tables" / "results_05_shape.json").write_text(
        json.dumps(
            {
                "source": "the takes in /data/rigs",
                "one_segment": {
                    "tip_error_mean": {"ours": 0.9, "unit": "mm"},
                    "tip_error_max": {
                        "ours": 2.0,
                        "unit": "mm",
                        "source": "rig-a: recorded takes t",
                    },
                },
            }
        )
    )
    (root / "tables" / "results_02_acq.json").write_text(
        json.dumps(
            {"earth_field_measured": {"orientation": {"ours": 40.0}, "deformation": {"ours": 2e3}}}
        )
    )
    runs = [
        {"notebook": "02_acq", "seed": 0, "ok": True, "wall_s": 1.0, "executed": "e/02.ipynb",
         "parameters": {}, "warnings": []},
        {"notebook": "03_gt", "seed": 0, "ok": True, "wall_s": 1.0, "executed": "e/03.ipynb",
         "parameters": {}, "warnings": ["HallnbWarning: rig-a/t/motive.csv: poorly determined",
                                        "UserWarning: a | b"]},
    ]  # fmt: skip
    manifest = _manifest(root, ["02_acq", "03_gt", "05_shape"], runs=runs, data_dir="/data/rigs")
    md = write_report(tmp_path / "out", manifest).read_text()
    assert "| < 1 | 0.9 | mm | 05_shape | the takes in /data/rigs |" in md  # the notebook's
    assert "| 3.1 | 2 | mm | 05_shape | rig-a: recorded takes t |" in md  # its own source
    assert "| 02_acq | (the notebook did not record it) |" in md
    warned = _warnings_section(md)
    assert "### 03_gt (seed 0)" in warned and "02_acq" not in warned
    assert "- HallnbWarning: rig-a/t/motive.csv: poorly determined" in warned
    assert "- UserWarning: a / b" in warned  # a | would break the Markdown


def test_the_report_lists_a_marker_layout_warning_among_the_warnings(tmp_path):
    """Notebook 03 records the marker-layout check's warnings (they are printed, not
    raised through the warnings module): the report's warnings section shows them."""
    root = tmp_path / "res"
    (root / "tables").mkdir(parents=True)
    (root / "tables" / "results_03_gt.json").write_text(
        json.dumps(
            {"marker_layout_check": {"rig-a": {"warnings": ["segment 3: torsion bound 4.7"]}}}
        )
    )
    md = write_report(tmp_path / "out", _manifest(root, ["03_gt"])).read_text()
    assert "## Warnings" in md, "the layout check's warning is only in the folded numbers"
    warned = _warnings_section(md)
    assert "rig-a" in warned and "segment 3: torsion bound 4.7" in warned


def test_the_two_earth_field_checks_record_distinct_keys_and_the_report_reads_02s():
    import inspect
    import re

    from hallnb.evaluation.acquisition import earth_field_truth
    from hallnb.face.steps_02 import EarthFieldCheck

    # the captures alone (notebook 02's check) and the simulator's Earth part (its truth
    # section): the keys each library call hands the notebook to record
    measured = set(re.findall(r'"(earth_field[a-z_]*)":', inspect.getsource(EarthFieldCheck)))
    truth = set(re.findall(r'"(earth_field[a-z_]*)":', inspect.getsource(earth_field_truth)))
    assert len(measured) == 1 and len(truth) == 1
    assert measured != truth
    nb = nbformat.read(
        Path(__file__).resolve().parents[2] / "notebooks" / "02_acquisition.ipynb", 4
    )
    src = "\n".join(c.source for c in nb.cells)
    assert "results.update(earth.results)" in src and "results.update(earth_truth_results)" in src
    (key,) = measured
    earth = [h for h in HEADLINES if h.key.startswith("earth_field")]
    assert len(earth) == 3
    assert all(h.key.split(".")[0] == key and h.stage == "02" for h in earth)
