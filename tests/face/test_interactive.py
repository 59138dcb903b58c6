"""Widgets in a live kernel, static figures everywhere else."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import matplotlib.pyplot as plt
import pytest
from matplotlib.figure import Figure
from nbclient import NotebookClient
from nbformat.v4 import new_code_cell, new_notebook

from hallnb.errors import InputError
from hallnb.face.interactive import _spec, slider_or_static
from hallnb.progress import _is_batch_argv, is_interactive

ROOT = Path(__file__).resolve().parents[2]


def line_plot(a=1.0, b=0, kind="line"):
    fig, ax = plt.subplots()
    ax.plot([0, 1], [b, a], "-" if kind == "line" else "o")
    ax.set_title(f"a={a} b={b} {kind}")
    return fig


def default_values(**ranges):
    return {k: _spec(k, v)[1] for k, v in ranges.items()}


def test_default_values_follow_ipywidgets_conventions():
    d = default_values(a=(-30.0, 30.0, 0.5), b=(0, 10), c=(0.0, 1.0, 0.1, 0.25), k=["x", "y"], f=7)
    assert d == {"a": 0.0, "b": 5, "c": 0.25, "k": "x", "f": 7}
    assert isinstance(d["b"], int)
    with pytest.raises(InputError, match=r"range a=\(1, 1\): expected min < max"):
        default_values(a=(1, 1))
    with pytest.raises(InputError, match="default 5 outside"):
        default_values(a=(0.0, 1.0, 0.1, 5))
    with pytest.raises(InputError, match="expected \\(min, max\\)"):
        default_values(a=(0, "1"))


def test_static_fallback_draws_once_at_the_defaults_and_saves(tmp_path, monkeypatch):
    monkeypatch.delenv("HALLNB_INTERACTIVE", raising=False)
    monkeypatch.delenv("PAPERMILL_EXECUTION", raising=False)
    assert not is_interactive()  # a plain process, not a kernel
    calls = []

    def plot(**kw):
        calls.append(kw)
        return line_plot(**kw)

    fig = slider_or_static(
        plot,
        a=(0.0, 4.0, 0.5, 3.0),
        b=(0, 10),
        kind=["dots", "line"],
        save_as="t",
        out_dir=tmp_path,
    )
    assert isinstance(fig, Figure) and fig.axes[0].get_title() == "a=3.0 b=5 dots"
    assert calls == [{"a": 3.0, "b": 5, "kind": "dots"}]
    png = tmp_path / "figures" / "t.png"
    assert png.read_bytes()[:4] == b"\x89PNG"
    plt.close(fig)


def test_environment_rules(monkeypatch):
    monkeypatch.setenv("HALLNB_INTERACTIVE", "1")
    assert is_interactive()  # forced, even outside a kernel
    monkeypatch.setenv("HALLNB_INTERACTIVE", "off")
    assert not is_interactive()
    monkeypatch.delenv("HALLNB_INTERACTIVE")
    monkeypatch.setenv("PAPERMILL_EXECUTION", "1")
    assert not is_interactive()


@pytest.mark.parametrize(
    ("argv", "batch"),
    [
        (["/venv/bin/python", "-m", "pytest", "--nbmake"], True),
        (["/venv/bin/python", "/venv/bin/papermill", "a.ipynb", "b.ipynb"], True),
        (["/venv/bin/python", "/venv/bin/jupyter", "nbconvert", "--execute"], True),
        (["/venv/bin/python", "/venv/bin/jupyter-execute", "a.ipynb"], True),
        (["/venv/bin/python", "/venv/bin/jupyter", "execute", "a.ipynb"], True),
        (["/venv/bin/python", "/venv/bin/jupyter-lab"], False),
        (["/venv/bin/python", "/venv/bin/jupyter", "lab", "--port", "8888"], False),
        (["/usr/bin/python3", "/home/u/pytest_notes/run.py"], False),
        ([], False),
    ],
)
def test_batch_executors_are_recognised_by_their_command_line(argv, batch):
    assert _is_batch_argv(argv) is batch


def _run_in_live_kernel(tmp_path, code: str, **env_vars: str) -> str:
    """Run ``code`` in a kernel driven by a client that is not a batch executor, as
    JupyterLab drives it (in the environment of a terminal: no pytest-xdist worker's,
    plus ``env_vars``); returns its printed text, then one ``MIME <types>`` line per
    display message."""
    client = tmp_path / "frontend.py"
    client.write_text(
        textwrap.dedent(
            """
            import sys
            from jupyter_client.manager import start_new_kernel

            code = open(sys.argv[1]).read()
            km, kc = start_new_kernel(kernel_name="python3", startup_timeout=120)
            lines = []
            def hook(msg):
                if msg["msg_type"] == "stream":
                    lines.append(msg["content"]["text"])
                if msg["msg_type"] in ("display_data", "execute_result"):
                    lines.append("MIME " + " ".join(sorted(msg["content"]["data"])) + "\\n")
                if msg["msg_type"] == "error":
                    lines.append("\\n".join(msg["content"]["traceback"]))
            try:
                kc.execute_interactive(code, output_hook=hook, timeout=120)
            finally:
                kc.stop_channels()
                km.shutdown_kernel(now=True)
            print("".join(lines))
            """
        )
    )
    source = tmp_path / "code.py"
    source.write_text(textwrap.dedent(code))
    dropped = ("HALLNB_INTERACTIVE", "PYTEST_XDIST_WORKER")
    env = {k: v for k, v in os.environ.items() if k not in dropped} | env_vars
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), env.get("PYTHONPATH", "")])
    out = subprocess.run(
        [sys.executable, str(client), str(source)],
        capture_output=True,
        text=True,
        env=env,
        timeout=180,
    )
    return out.stdout + out.stderr


def test_a_live_kernel_with_a_frontend_gets_sliders(tmp_path):
    """A kernel driven by a client that is not a batch executor, as JupyterLab drives it."""
    out = _run_in_live_kernel(
        tmp_path,
        """
        import matplotlib.pyplot as plt
        from hallnb.face.interactive import is_interactive, slider_or_static
        def plot(a=1.0):
            fig, ax = plt.subplots()
            ax.plot([0, a])
            return fig
        view = slider_or_static(plot, a=(0.0, 2.0, 0.1))
        print("RESULT", is_interactive(), type(view).__name__, view.children[0].value)
        """,
    )
    assert "RESULT True interactive 1.0" in out, out


def test_a_kernel_of_a_pytest_xdist_worker_is_not_interactive(tmp_path):
    """A worker's command line (``python -c ...``) names no executor; its environment does."""
    code = "from hallnb.progress import is_interactive\nprint('RESULT', is_interactive())"
    assert "RESULT True" in _run_in_live_kernel(tmp_path, code), "the frontend itself"
    out = _run_in_live_kernel(tmp_path, code, PYTEST_XDIST_WORKER="gw0")
    assert "RESULT False" in out, out


def test_an_update_function_moves_one_live_canvas_in_place(tmp_path):
    """With ``update`` the figure is drawn once on an ipympl canvas; a slider move calls
    ``update`` on that figure (no new figure, no PNG) and the slider follows the drag."""
    out = _run_in_live_kernel(
        tmp_path,
        """
        import matplotlib.pyplot as plt
        from hallnb.face.interactive import slider_or_static
        calls = []
        def plot(a=1.0):
            calls.append(("plot", a))
            fig, ax = plt.subplots()
            ax.plot([0, 1], [0, a], gid="line")
            return fig
        def move(fig, a):
            calls.append(("update", a))
            fig.findobj(lambda x: x.get_gid() == "line")[0].set_ydata([0, a])
        view = slider_or_static(plot, update=move, a=(0.0, 2.0, 0.1))
        slider, canvas = view.children[0], view.children[-1]
        slider.value = 1.5
        line = canvas.figure.findobj(lambda x: x.get_gid() == "line")[0]
        print("RESULT", type(canvas).__module__, type(canvas).__name__,
              slider.continuous_update, calls, [float(y) for y in line.get_ydata()])
        """,
    )
    want = "RESULT ipympl.backend_nbagg Canvas True [('plot', 1.0), ('update', 1.5)] [0.0, 1.5]"
    assert want in out, out
    mimes = [ln for ln in out.splitlines() if ln.startswith("MIME")]
    assert mimes and all("image/png" not in m for m in mimes), out
    assert any("application/vnd.jupyter.widget-view+json" in m for m in mimes), out


def test_a_kernel_run_by_a_batch_executor_is_not_interactive(monkeypatch):
    """nbclient in this (pytest) process, no environment variable: rule 4 decides."""
    monkeypatch.delenv("HALLNB_INTERACTIVE", raising=False)
    monkeypatch.delenv("PAPERMILL_EXECUTION", raising=False)
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]))
    nb = new_notebook(
        cells=[
            new_code_cell(
                "from hallnb.face.interactive import is_interactive, slider_or_static\n"
                "view = slider_or_static(lambda a=0: None, a=(0, 4))\n"
                "print(is_interactive(), view)"
            )
        ],
        metadata={"kernelspec": {"name": "python3", "language": "python", "display_name": "P"}},
    )
    NotebookClient(nb, timeout=120).execute()
    assert nb.cells[0].outputs[0]["text"].strip() == "False None"


# ------------------------------------------------------------- one switch for every widget


def _imports(tree):
    import ast

    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            yield from (a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module:
            yield node.module


def test_only_hallnb_interactive_builds_widgets():
    """Every widget goes through slider_or_static: no other module or notebook touches
    ipywidgets or ipympl (``%matplotlib widget`` would put a widget canvas under papermill
    and nbmake too), so HALLNB_INTERACTIVE=0 can never be bypassed."""
    import ast
    import re

    import nbformat

    offenders = []
    for path in sorted((ROOT / "hallnb").rglob("*.py")):
        if path.name in ("interactive.py", "progress.py"):
            continue
        mods = set(_imports(ast.parse(path.read_text())))
        if any(
            m.split(".")[0] in ("ipywidgets", "ipympl") or m in ("tqdm.auto", "tqdm.notebook")
            for m in mods
        ):
            offenders.append(str(path.relative_to(ROOT)))
    for path in sorted((ROOT / "notebooks").glob("*.ipynb")):
        nb = nbformat.read(path, as_version=4)
        for i, cell in enumerate(nb.cells, 1):
            if cell.cell_type == "code" and (
                any(w in cell.source for w in ("ipywidgets", "interact(", "ipympl"))
                or re.search(r"%matplotlib\s+(widget|ipympl)", cell.source)
            ):
                offenders.append(f"{path.name} cell {i}")
    assert not offenders, f"build widgets only through hallnb.face.interactive: {offenders}"


@pytest.mark.slow
@pytest.mark.notebooks
def test_notebook_01_never_builds_a_widget_under_papermill(tmp_path):
    """Regression: notebook 01 stalled in its explorer cell under papermill and nbmake when a
    widget was built there. Run its whole sequence several times under a per-cell time
    limit; no widget may reach the executed copy and the static figure must be saved."""
    import nbformat

    from hallnb.face.reproduce.execute import run_notebook
    from hallnb.face.reproduce.notebooks import find_notebooks

    nb = find_notebooks(ROOT / "notebooks", ["01"])[0]
    for attempt in range(3):
        out = tmp_path / f"run{attempt}"
        run = run_notebook(
            nb,
            out / "01.ipynb",
            {"out_dir": str(out), "quick": True, "seed": attempt},
            out,
            progress_bar=False,
            cell_timeout=120,
        )
        assert run.ok, run.describe_failure()
        executed = nbformat.read(out / "01.ipynb", as_version=4)
        assert "widgets" not in executed.metadata, f"run {attempt}: widget state was saved"
        kinds = {
            k
            for c in executed.cells
            if c.cell_type == "code"
            for o in c.outputs
            for k in o.get("data", {})
        }
        assert "application/vnd.jupyter.widget-view+json" not in kinds, f"run {attempt}"
        assert (out / "figures" / "01_strain_state.png").is_file()
