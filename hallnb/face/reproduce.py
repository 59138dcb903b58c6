"""Rerun every notebook with papermill: the engine behind ``hallnb reproduce``.

The notebooks ``notebooks/NN_name.ipynb`` run in the order of their numbers. Each one
declares what it accepts in its cell tagged ``parameters`` (docs/reproduce.md):

- ``out_dir: str | None = None`` the results root (``figures/``, ``tables/``, ``data/``);
- ``data_dir: str | None = None`` a folder of the user's takes (docs/data.md); ``None``
  means the built-in simulated manipulator. A notebook that declares it is
  *data-dependent*: ``--seeds`` reruns it once per seed;
- ``seed: int = 0`` the root of every random generator in the notebook;
- ``quick: bool = True`` small sizes (seconds); ``reproduce`` passes ``quick=False``
  (the paper's sizes) unless ``--quick``;
- notebook-specific sizes, ``None`` meaning "decided by ``quick``", which the user may
  set with ``--param NAME=VALUE``.

A notebook receives only the parameters it declares (:func:`select_parameters`), so a
new notebook never breaks the pipeline by not knowing a name.

Layout of one run (``OUT`` defaults to ``out/`` in the checkout)::

    OUT/executed/NN_name.ipynb            executed copies (with outputs and tracebacks)
    OUT/executed/seed-K/NN_name.ipynb     the same, per seed, for a --seeds run
    OUT/seeds/seed-K/{figures,tables,data}  results of seed K (--seeds run)
    OUT/run.json                          what ran: parameters, seeds, wall times, status
    OUT/seeds_summary.{json,md}           mean and spread of every headline number
    OUT/report.md, OUT/report.html        the results report (:mod:`hallnb.face.report`)

A single-seed run writes ``figures/``, ``tables/`` and ``data/`` into the checkout (the
folder above ``notebooks/``), the files that the README shows, unless ``out`` is given,
in which case they go under ``OUT`` too.

The kernels see ``HALLNB_OUT`` (the results root), ``HALLNB_INTERACTIVE=0`` (widget
cells draw static figures, :mod:`hallnb.face.interactive`) and a ``PYTHONPATH`` that starts
with the checkout running this code, so they import the same ``hallnb``.
"""

from __future__ import annotations

import ast
import contextlib
import io
import json
import logging
import multiprocessing
import os
import platform
import re
import shutil
import tempfile
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from concurrent.futures import Executor, ProcessPoolExecutor, as_completed
from dataclasses import asdict, dataclass, field, replace
from datetime import datetime, timezone
from importlib import metadata
from pathlib import Path
from typing import Any

import nbformat

import hallnb
from hallnb.errors import InputError

__all__ = [
    "DEFAULT_CELL_TIMEOUT_S",
    "ENV_INTERACTIVE",
    "ENV_OUT",
    "NOTEBOOK_NAME",
    "STANDARD_PARAMETERS",
    "CellFailure",
    "Notebook",
    "NotebookRun",
    "ReproduceResult",
    "default_notebooks_dir",
    "find_notebooks",
    "notebook_parameters",
    "package_versions",
    "parameters_cell",
    "parse_param",
    "parse_parameters",
    "refresh_readme_figures",
    "reproduce",
    "run_notebook",
    "select_parameters",
]

#: File names of pipeline notebooks: two digits, an underscore, a lower-case name.
NOTEBOOK_NAME = re.compile(r"^(?P<number>\d{2})_(?P<name>[a-z0-9][a-z0-9_]*)\.ipynb$")

#: Parameters with one meaning in every notebook (docs/reproduce.md).
STANDARD_PARAMETERS = ("out_dir", "data_dir", "seed", "quick")

#: Seconds one cell may run under ``hallnb reproduce`` before the run fails with that cell
#: named (``--timeout``; 0 waits as long as it takes). The longest cell at the paper's
#: sizes takes about 4 minutes on a 2-core machine, so this only catches a stalled kernel
#: or client.
DEFAULT_CELL_TIMEOUT_S = 1800.0

#: Environment variables set for the kernels.
ENV_OUT = "HALLNB_OUT"
ENV_INTERACTIVE = "HALLNB_INTERACTIVE"

#: Packages whose versions the run records.
VERSIONED_PACKAGES = (
    "hallnb",
    "numpy",
    "scipy",
    "pandas",
    "pyarrow",
    "magpylib",
    "torch",
    "matplotlib",
    "pyserial",
    "papermill",
    "nbclient",
    "nbformat",
    "ipykernel",
    "ipywidgets",
)

Log = Callable[[str], None]


def _print(msg: str) -> None:
    print(msg, flush=True)


# --------------------------------------------------------------------- notebooks


@dataclass(frozen=True)
class Notebook:
    """A pipeline notebook and what its ``parameters`` cell declares.

    Attributes
    ----------
    path : Path
        The source notebook.
    number : str
        Its two-digit number, ``"01"``.
    stem : str
        Its file name without ``.ipynb``, ``"01_layout_design"``; also its stage name in
        :func:`hallnb.face.outputs.record_results`.
    parameters : dict
        ``name -> {"name", "inferred_type_name", "default", "help"}`` as papermill
        infers them (defaults are source text).
    seeded : bool
        Whether ``--seeds`` reruns it per seed: notebook metadata ``hallnb.seeded`` if
        set, else whether it declares ``data_dir``.
    """

    path: Path
    number: str
    stem: str
    parameters: dict[str, dict[str, Any]]
    seeded: bool


def parameters_cell(nb: Any) -> int | None:
    """Index of the first cell tagged ``parameters``, or ``None``."""
    for i, cell in enumerate(nb.cells):
        if "parameters" in cell.get("metadata", {}).get("tags", []):
            return i
    return None


def parse_parameters(source: str, where: str = "parameters cell") -> dict[str, dict[str, Any]]:
    """Parameters assigned at the top level of a ``parameters`` cell's source.

    ``name: annotation = default  # help`` and ``name = default  # help`` (any Python
    annotation, defaults over several lines, ``=`` in comments) give
    ``name -> {"name", "inferred_type_name", "default", "help"}`` like papermill's
    inspection, whose parser misses annotations such as ``str | None``.
    """
    try:
        tree = ast.parse(source)
    except SyntaxError as exc:
        raise InputError(f"{where}: not valid Python (line {exc.lineno}: {exc.msg})") from exc
    lines = source.splitlines()
    out: dict[str, dict[str, Any]] = {}
    for node in tree.body:
        if isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name) and node.value:
            name, annotation, value = node.target.id, ast.unparse(node.annotation), node.value
        elif (
            isinstance(node, ast.Assign)
            and len(node.targets) == 1
            and isinstance(node.targets[0], ast.Name)
        ):
            name, annotation, value = node.targets[0].id, "None", node.value
        else:
            continue
        last = lines[node.end_lineno - 1]
        comment = last[node.end_col_offset :].strip()
        out[name] = {
            "name": name,
            "inferred_type_name": annotation,
            "default": ast.get_source_segment(source, value),
            "help": comment[1:].strip() if comment.startswith("#") else "",
        }
    return out


def notebook_parameters(path: str | Path) -> dict[str, dict[str, Any]]:
    """Parameters declared in the notebook's cell tagged ``parameters`` ({} if none).

    Raises :class:`InputError` if the file is not a readable notebook or the cell is not
    valid Python.
    """
    try:
        nb = nbformat.read(str(path), as_version=4)
    except Exception as exc:  # nbformat / json errors: say which file
        raise InputError(f"{path}: not a readable notebook ({type(exc).__name__}: {exc})") from exc
    i = parameters_cell(nb)
    if i is None:
        return {}
    return parse_parameters(nb.cells[i].source, f"{path}, cell {i + 1} (parameters)")


def _own_data(path: Path) -> bool:
    """Whether a notebook runs with ``--data`` (notebook metadata ``hallnb.own_data``,
    default true); one that runs on the simulator only is left out of such a run."""
    meta = nbformat.read(str(path), as_version=4).metadata.get("hallnb", {})
    return bool(meta.get("own_data", True))


def _seeded(path: Path, parameters: Mapping[str, Any]) -> bool:
    meta = nbformat.read(str(path), as_version=4).metadata.get("hallnb", {})
    if "seeded" in meta:
        return bool(meta["seeded"])
    return "data_dir" in parameters


def find_notebooks(notebooks_dir: str | Path, only: Sequence[str] | None = None) -> list[Notebook]:
    """The pipeline notebooks of a folder, in the order of their numbers.

    Parameters
    ----------
    notebooks_dir : folder holding ``NN_name.ipynb`` files; other files are ignored.
    only : numbers (``"01"``) or stems (``"01_layout_design"``) to keep; ``None`` keeps all.
    """
    folder = Path(notebooks_dir)
    if not folder.is_dir():
        raise InputError(f"notebooks folder {folder}: expected a directory, it does not exist")
    paths = sorted(p for p in folder.glob("*.ipynb") if NOTEBOOK_NAME.match(p.name))
    numbers = [p.name[:2] for p in paths]
    dup = sorted({n for n in numbers if numbers.count(n) > 1})
    if dup:
        raise InputError(f"notebooks folder {folder}: two notebooks share the number(s) {dup}")
    if only:
        wanted = {str(w).removesuffix(".ipynb") for w in only}
        kept = [p for p in paths if p.name[:2] in wanted or p.stem in wanted]
        unknown = wanted - {p.name[:2] for p in kept} - {p.stem for p in kept}
        if unknown:
            raise InputError(
                f"--only {sorted(unknown)}: no such notebook in {folder}; "
                f"there are {[p.stem for p in paths]}"
            )
        paths = kept
    out = []
    for p in paths:
        params = notebook_parameters(p)
        out.append(Notebook(p, p.name[:2], p.stem, params, _seeded(p, params)))
    return out


def select_parameters(declared: Mapping[str, Any], offered: Mapping[str, Any]) -> dict[str, Any]:
    """The offered parameters that a notebook declares, in the offered order.

    >>> select_parameters({"seed": {}, "out_dir": {}}, {"out_dir": "o", "quick": True, "seed": 1})
    {'out_dir': 'o', 'seed': 1}
    """
    return {k: v for k, v in offered.items() if k in declared}


def parse_param(text: str) -> tuple[str, Any]:
    """Parse ``NAME=VALUE`` from the command line; VALUE is a Python literal or a string."""
    name, sep, value = text.partition("=")
    name = name.strip()
    if not sep or not name.isidentifier():
        raise InputError(f"--param {text!r}: expected NAME=VALUE, e.g. segments=3")
    try:
        return name, ast.literal_eval(value.strip())
    except (ValueError, SyntaxError):
        return name, value.strip()


def default_notebooks_dir() -> Path:
    """``notebooks/`` of the checkout holding this package, else of the current directory's."""
    candidates = [Path(hallnb.__file__).resolve().parents[1]]
    here = Path.cwd().resolve()
    candidates += [here, *here.parents]
    for root in candidates:
        if (root / "notebooks").is_dir():
            return root / "notebooks"
    raise InputError(
        "no notebooks/ folder found beside the hallnb package or above the current "
        f"directory ({here}); pass --notebooks DIR"
    )


# --------------------------------------------------------------------- one notebook


@dataclass(frozen=True)
class CellFailure:
    """Where a notebook stopped.

    ``cell`` counts every cell of the *source* notebook from 1, as JupyterLab shows them;
    ``execution_count`` is the ``In [n]`` of the executed copy.
    """

    cell: int
    execution_count: int | None
    source: str
    ename: str
    evalue: str

    def describe(self) -> str:
        first = next((ln for ln in self.source.splitlines() if ln.strip()), "").strip()
        at = f"cell {self.cell}" + (
            f" (In [{self.execution_count}])" if self.execution_count is not None else ""
        )
        return f"{at}: `{first[:80]}`: {self.ename}: {self.evalue}"


@dataclass
class NotebookRun:
    """The outcome of one notebook at one seed."""

    notebook: str
    seed: int
    executed: str
    out_dir: str
    parameters: dict[str, Any]
    wall_s: float
    ok: bool
    failure: CellFailure | None = None
    #: The warnings the notebook's cells printed (``HallnbWarning: ...``), in order, once each.
    warnings: list[str] = field(default_factory=list)

    def describe_failure(self) -> str:
        where = self.failure.describe() if self.failure else "before its first cell"
        return (
            f"{self.notebook} (seed {self.seed}) failed in {where}\n"
            f"  the executed copy with the traceback: {self.executed}"
        )


def _source_cell(nb: Any, exec_index: int) -> int:
    """1-based index in the source notebook of cell ``exec_index`` of the executed copy."""
    injected = next(
        (i for i, c in enumerate(nb.cells) if "injected-parameters" in c.metadata.get("tags", [])),
        None,
    )
    shift = 1 if injected is not None and exec_index > injected else 0
    return exec_index - shift + 1


def _failure_from_copy(path: Path, exc: BaseException) -> CellFailure | None:
    """Locate the failing cell in a (partially) executed copy after a kernel-level error.

    The cell with an error output, else the last cell papermill started (a dead kernel
    leaves no error output, and papermill marks that cell completed).
    """
    try:
        nb = nbformat.read(str(path), as_version=4)
    except (OSError, ValueError):
        return None
    started = [
        i for i, c in enumerate(nb.cells) if c.metadata.get("papermill", {}).get("start_time")
    ]
    with_error = [
        i
        for i, c in enumerate(nb.cells)
        if any(o.get("output_type") == "error" for o in c.get("outputs", []))
    ]
    if not (with_error or started):
        return None
    i = (with_error or started)[-1]
    cell = nb.cells[i]
    errors = [o for o in cell.get("outputs", []) if o.get("output_type") == "error"]
    lines = str(exc).strip().splitlines()
    return CellFailure(
        cell=_source_cell(nb, i),
        execution_count=cell.get("execution_count"),
        source=cell.source,
        ename=errors[0]["ename"] if errors else type(exc).__name__,
        evalue=errors[0]["evalue"] if errors else (lines[0] if lines else ""),
    )


_WARNING = re.compile(r"\b(\w*Warning): (.+)")


def _warnings_of(path: Path) -> list[str]:
    """The warnings an executed notebook's cells wrote to stderr (``Kind: message``), once each."""
    try:
        nb = nbformat.read(str(path), as_version=4)
    except (OSError, ValueError):
        return []
    found: list[str] = []
    for cell in nb.cells:
        for out in cell.get("outputs", []):
            if out.get("output_type") == "stream" and out.get("name") == "stderr":
                for m in _WARNING.finditer(out.get("text", "")):
                    text = f"{m.group(1)}: {m.group(2).strip()}"
                    if text not in found:
                        found.append(text)
    return found


class _KnownParameters(logging.Filter):
    """Drop papermill's complaints about parameters: :func:`parse_parameters` reads them."""

    def filter(self, record: logging.LogRecord) -> bool:
        msg = record.getMessage()
        return not msg.startswith(("Passed unknown parameter", "Unable to parse line"))


@contextlib.contextmanager
def _quiet_papermill() -> Iterator[None]:
    loggers = [logging.getLogger(n) for n in ("papermill", "papermill.translators")]
    f = _KnownParameters()
    for logger in loggers:
        logger.addFilter(f)
    try:
        yield
    finally:
        for logger in loggers:
            logger.removeFilter(f)


def _kernel_manager_class(env: Mapping[str, str]) -> type:
    """A kernel manager that starts its kernel with ``env`` added to the environment.

    The variables reach the kernel only; ``os.environ`` of this process stays as it was.
    """
    from jupyter_client.manager import AsyncKernelManager

    extra = dict(env)
    local_ipc = os.name == "posix"

    class HallnbKernelManager(AsyncKernelManager):
        def __init__(self, **kw: Any) -> None:
            super().__init__(**kw)
            if local_ipc:
                # the kernel is local: Unix sockets instead of TCP on the loopback (nothing
                # to eavesdrop on, and no "running over TCP without encryption" warning)
                self._ipc_dir = tempfile.mkdtemp(prefix="hallnb-kernel-")
                self.transport = "ipc"
                self.ip = str(Path(self._ipc_dir) / "kernel")

        async def _async_cleanup_resources(self, restart: bool = False) -> None:
            await super()._async_cleanup_resources(restart=restart)
            if local_ipc and not restart:
                shutil.rmtree(self._ipc_dir, ignore_errors=True)

        async def start_kernel(self, **kw: Any) -> None:
            base = dict(kw.pop("env", None) or os.environ)
            await super().start_kernel(env={**base, **extra}, **kw)

    return HallnbKernelManager


#: BLAS threads of the kernels where the user set none: hallnb's matrices are small (a
#: few hundred columns at most), and on a 2-core machine with anything else running a
#: threaded BLAS spent 2-6x as long in the ground truth's clock fit as one thread
#: (docs/reproduce.md, *What the kernels see*); one thread is never slower there.
ONE_THREAD = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")


def _kernel_environment(out_dir: Path) -> dict[str, str]:
    env = {ENV_OUT: str(out_dir), ENV_INTERACTIVE: "0"}
    env.update({k: os.environ.get(k, "1") for k in ONE_THREAD})
    checkout = Path(hallnb.__file__).resolve().parents[1]
    if (checkout / "pyproject.toml").is_file():  # running from a source checkout
        paths = [str(checkout), *filter(None, os.environ.get("PYTHONPATH", "").split(os.pathsep))]
        env["PYTHONPATH"] = os.pathsep.join(dict.fromkeys(paths))
    return env


def run_notebook(
    notebook: Notebook,
    executed: str | Path,
    parameters: Mapping[str, Any],
    out_dir: str | Path,
    *,
    seed: int = 0,
    progress_bar: bool = True,
    cell_timeout: float | None = None,
    kernel_name: str | None = None,
) -> NotebookRun:
    """Execute one notebook with papermill and say how it went; never raises for a cell error.

    Parameters
    ----------
    notebook : the notebook (from :func:`find_notebooks`).
    executed : where to write the executed copy (saved after every cell).
    parameters : passed as they are; filter them first with :func:`select_parameters`.
    out_dir : the results root the kernel sees as ``HALLNB_OUT``.
    seed : recorded in the result (pass it in ``parameters`` too).
    cell_timeout : seconds per cell; ``None`` waits as long as it takes.
    """
    import papermill
    from papermill.exceptions import PapermillExecutionError

    executed = Path(executed)
    executed.parent.mkdir(parents=True, exist_ok=True)
    Path(out_dir).mkdir(parents=True, exist_ok=True)
    failure = None
    t0 = time.perf_counter()
    manager = _kernel_manager_class(_kernel_environment(Path(out_dir)))
    with _quiet_papermill():
        try:
            papermill.execute_notebook(
                str(notebook.path),
                str(executed),
                parameters=dict(parameters),
                cwd=str(notebook.path.parent),
                progress_bar=progress_bar,
                kernel_name=kernel_name,
                execution_timeout=cell_timeout,
                kernel_manager_class=manager,
            )
        except PapermillExecutionError as exc:
            nb = nbformat.read(str(executed), as_version=4)
            failure = CellFailure(
                cell=_source_cell(nb, exc.cell_index),
                execution_count=exc.exec_count,
                source=exc.source,
                ename=exc.ename,
                evalue=str(exc.evalue),
            )
        except Exception as exc:  # kernel died, cell timeout, kernel not found
            failure = _failure_from_copy(executed, exc) or CellFailure(
                0, None, "", type(exc).__name__, str(exc).strip()
            )
            if cell_timeout and isinstance(exc, TimeoutError):  # nbclient's CellTimeoutError
                failure = replace(
                    failure, ename="Timeout", evalue=f"the cell ran longer than {cell_timeout:g} s"
                )
    return NotebookRun(
        notebook=notebook.stem,
        seed=seed,
        executed=str(executed),
        out_dir=str(out_dir),
        parameters=dict(parameters),
        wall_s=time.perf_counter() - t0,
        ok=failure is None,
        failure=failure,
        warnings=_warnings_of(executed),
    )


# --------------------------------------------------------------------- a chain of notebooks


@dataclass(frozen=True)
class _Chain:
    """Notebooks run in order at one seed, into one results root; stops at a failure."""

    notebooks: tuple[Notebook, ...]
    seed: int
    out_dir: Path
    executed_dir: Path
    offered: dict[str, Any]
    label: str
    progress_bar: bool
    cell_timeout: float | None
    kernel_name: str | None
    #: The notebooks' files, sent along when the chain runs on a worker that may not see
    #: this machine's disk (:func:`_run_chain_detached`); empty: run in place.
    sources: tuple[bytes, ...] = ()
    #: dask.distributed event topic for the progress lines; ``None``: print them.
    topic: str | None = None
    #: Without ``--data``: the sizes of the paper's rigs to simulate into the chain's results
    #: root before its first notebook that reads a data folder (``{"quick": ...}``).
    simulate: dict[str, Any] | None = None


def _run_chain(chain: _Chain, log: Log = _print) -> list[NotebookRun]:
    """Run a chain's notebooks in order at its seed; stop after the first that fails.

    Parameters
    ----------
    chain : _Chain
        The notebooks, seed, folders and options.
    log : callable
        Receives one progress line per notebook started and finished.

    Returns
    -------
    list of NotebookRun
        One per notebook that ran, in order; the last one failed if the chain stopped.

    Raises
    ------
    _Interrupted
        On Ctrl-C, with the runs so far (the last one interrupted).
    """
    runs: list[NotebookRun] = []
    if chain.simulate is not None and any("data_dir" in nb.parameters for nb in chain.notebooks):
        chain = replace(chain, offered={**chain.offered, "data_dir": str(_simulate(chain, log))})
    for i, nb in enumerate(chain.notebooks, 1):
        run = _run_chain_step(chain, i, nb, runs, log)
        runs.append(run)
        _log_chain_step(chain, i, run, log)
        if not run.ok:
            _log_chain_skipped(chain, i, log)
            break
    return runs


def _simulate(chain: _Chain, log: Log) -> Path:
    """The paper's two rigs simulated into the chain's results root (its data folder)."""
    from hallnb.face.pipeline import simulated_folder
    from hallnb.rig.sim.folder import write_data_folder

    folder = simulated_folder(chain.out_dir)
    log(f"{chain.label}simulating the paper's rigs into the data folder {folder}")
    with contextlib.redirect_stdout(io.StringIO()):
        write_data_folder(folder, seed=chain.seed, progress=False, **chain.simulate)
    return folder


def _run_chain_step(
    chain: _Chain, i: int, nb: Notebook, runs: list[NotebookRun], log: Log
) -> NotebookRun:
    """Run the chain's ``i``-th notebook (from 1); Ctrl-C raises :class:`_Interrupted`."""
    n = len(chain.notebooks)
    offered = {"out_dir": str(chain.out_dir), "seed": chain.seed, **chain.offered}
    params = select_parameters(nb.parameters, offered)
    log(f"{chain.label}[{i}/{n}] {nb.stem} ...")
    # results of an earlier run of this notebook must not outlive a failure now
    (chain.out_dir / "tables" / f"results_{nb.stem}.json").unlink(missing_ok=True)
    executed = chain.executed_dir / f"{nb.stem}.ipynb"
    t0 = time.perf_counter()
    try:
        return run_notebook(
            nb,
            executed,
            params,
            chain.out_dir,
            seed=chain.seed,
            progress_bar=chain.progress_bar,
            cell_timeout=chain.cell_timeout,
            kernel_name=chain.kernel_name,
        )
    except KeyboardInterrupt as exc:
        run = _interrupted_run(chain, nb, executed, params, t0, exc)
        log(f"{chain.label}[{i}/{n}] {nb.stem} INTERRUPTED in {run.failure.describe()}")
        raise _Interrupted([*runs, run]) from exc


def _interrupted_run(
    chain: _Chain,
    nb: Notebook,
    executed: Path,
    params: dict[str, Any],
    t0: float,
    exc: KeyboardInterrupt,
) -> NotebookRun:
    """The run of a notebook stopped by Ctrl-C, naming the cell it was in if known."""
    where = _failure_from_copy(executed, exc)
    failure = replace(
        where or CellFailure(0, None, "", "", ""),
        ename="KeyboardInterrupt",
        evalue="interrupted (Ctrl-C or a signal)",
    )
    return NotebookRun(
        nb.stem,
        chain.seed,
        str(executed),
        str(chain.out_dir),
        dict(params),
        time.perf_counter() - t0,
        False,
        failure,
    )


def _log_chain_step(chain: _Chain, i: int, run: NotebookRun, log: Log) -> None:
    """Log how the chain's ``i``-th notebook ended: ok or failed (where), and its time."""
    status = "ok" if run.ok else "FAILED"
    where = f" in {run.failure.describe()}" if run.failure else ""
    n = len(chain.notebooks)
    log(f"{chain.label}[{i}/{n}] {run.notebook} {status} in {run.wall_s:.1f} s{where}")


def _log_chain_skipped(chain: _Chain, i: int, log: Log) -> None:
    """Log the notebooks after the ``i``-th that a failure leaves unrun, if any."""
    skipped = [x.stem for x in chain.notebooks[i:]]
    if skipped:
        log(f"{chain.label}skipping the notebooks after it: {', '.join(skipped)}")


class _Interrupted(KeyboardInterrupt):
    """Ctrl-C during a chain, carrying the runs so far (the last one interrupted)."""

    def __init__(self, runs: list[NotebookRun]) -> None:
        super().__init__()
        self.runs = runs


@dataclass
class _Shipped:
    """What a detached chain sends back: its runs and its files' bytes.

    ``files`` maps ``"results/<path>"`` (under the chain's results root) and
    ``"executed/<path>"`` (under its executed-copies folder) to the file's content.
    """

    runs: list[NotebookRun]
    files: dict[str, bytes]
    worker: str


#: Suffixes of the text files in which a detached chain's folders are renamed to the
#: driver's (executed notebooks, results JSON, tables, logs).
_TEXT_SUFFIXES = (".ipynb", ".json", ".md", ".csv", ".txt", ".html", ".log")


def _worker_name() -> str:
    """The dask worker running this (its address), else host and process id."""
    try:
        from distributed import get_worker

        return str(get_worker().address)
    except (ImportError, ValueError):
        return f"{platform.node()}:{os.getpid()}"


def _worker_log(topic: str | None) -> Log:
    """Progress lines: dask events under ``topic`` (the driver prints them), else stdout."""
    if topic is None:
        return _print
    from distributed import get_worker

    worker = get_worker()

    def log(msg: str) -> None:
        worker.log_event(topic, msg)

    return log


def _run_chain_detached(chain: _Chain, log: Log) -> _Shipped:
    """Run a chain in a temporary folder of this process's machine and return its files.

    The notebooks come as bytes (``chain.sources``); the results root, the executed
    copies and the notebooks folder are made under a temporary folder, removed at the
    end. In the text files sent back, and in the runs, those folders' paths are replaced
    by the driver's (``chain.out_dir``, ``chain.executed_dir``, the notebooks' folder), so
    what the driver writes reads as if the chain had run there.
    """
    data_dir = chain.offered.get("data_dir")
    if data_dir is not None and not Path(data_dir).is_dir():
        raise InputError(
            f"--data {data_dir}: expected the takes at the same path on worker "
            f"{_worker_name()}, it is not a folder there (on a cluster the takes must be on a "
            "filesystem every worker sees; docs/reproduce.md)"
        )
    with tempfile.TemporaryDirectory(prefix=f"hallnb-seed-{chain.seed}-") as tmp:
        root = Path(tmp).resolve()
        nb_dir = root / "notebooks"
        nb_dir.mkdir()
        notebooks = []
        for nb, source in zip(chain.notebooks, chain.sources, strict=True):
            path = nb_dir / nb.path.name
            path.write_bytes(source)
            notebooks.append(replace(nb, path=path))
        local = replace(
            chain,
            notebooks=tuple(notebooks),
            out_dir=root / "results",
            executed_dir=root / "executed",
            sources=(),
        )
        runs = _run_chain(local, log)
        renames = [
            (str(local.out_dir), str(chain.out_dir)),
            (str(local.executed_dir), str(chain.executed_dir)),
            (str(nb_dir), str(chain.notebooks[0].path.parent)),
        ]

        def rename(text: str) -> str:
            for a, b in renames:
                text = text.replace(a, b)
            return text

        files: dict[str, bytes] = {}
        for kind, folder in (("results", local.out_dir), ("executed", local.executed_dir)):
            for f in sorted(folder.rglob("*")) if folder.is_dir() else []:
                if not f.is_file():
                    continue
                data = f.read_bytes()
                if f.suffix in _TEXT_SUFFIXES:
                    with contextlib.suppress(UnicodeDecodeError):
                        data = rename(data.decode("utf-8")).encode("utf-8")
                files[f"{kind}/{f.relative_to(folder).as_posix()}"] = data
    for r in runs:
        r.executed = rename(r.executed)
        r.out_dir = rename(r.out_dir)
        r.parameters = {k: rename(v) if isinstance(v, str) else v for k, v in r.parameters.items()}
    return _Shipped(runs, files, _worker_name())


def _run_chain_in_worker(chain: _Chain) -> list[NotebookRun] | _Shipped:
    """A worker's task: the chain in place, or detached when its notebooks came along."""
    if chain.sources:
        label = f"{chain.label.removesuffix('] ')} @ {_worker_name()}] " if chain.label else ""
        return _run_chain_detached(replace(chain, label=label), _worker_log(chain.topic))
    return _run_chain(chain, _worker_log(chain.topic))


def _unpack(shipped: _Shipped, chain: _Chain) -> list[NotebookRun]:
    """Write a detached chain's files under the driver's folders; return its runs."""
    roots = {"results": chain.out_dir, "executed": chain.executed_dir}
    for name, data in shipped.files.items():
        kind, _, rel = name.partition("/")
        dst = (roots[kind] / rel).resolve()
        if not dst.is_relative_to(roots[kind].resolve()):
            raise InputError(f"worker {shipped.worker}: sent a file outside its folders: {name}")
        dst.parent.mkdir(parents=True, exist_ok=True)
        dst.write_bytes(data)
    return shipped.runs


# --------------------------------------------------------------------- the whole run


@dataclass
class ReproduceResult:
    """What :func:`reproduce` did."""

    out: Path
    results_dirs: dict[int, Path]
    runs: list[NotebookRun]
    wall_s: float
    report: Path | None = None
    seeds_summary: dict[str, Any] = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        return all(r.ok for r in self.runs)

    @property
    def failures(self) -> list[NotebookRun]:
        return [r for r in self.runs if not r.ok]


def package_versions(names: Sequence[str] = VERSIONED_PACKAGES) -> dict[str, str]:
    """Installed versions (``"not installed"`` when absent), plus Python and the platform."""
    out = {"python": platform.python_version(), "platform": platform.platform()}
    for name in names:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            if name == "hallnb":
                from hallnb import __version__

                out[name] = f"{__version__} (source checkout)"
            else:
                out[name] = "not installed"
    return out


@dataclass(frozen=True)
class _Plan:
    """What a run is to do: which notebooks, from where, into which folders, how."""

    nb_dir: Path
    notebooks: list[Notebook]
    run_dir: Path
    results_root: Path
    seeds: list[int]
    #: Parameters offered to every notebook (each takes those it declares).
    offered: dict[str, Any]
    #: Notebooks left out because they run on the simulator only (``--data``).
    skipped: list[str]
    #: Without ``--data``: the paper's rigs to simulate (:attr:`_Chain.simulate`).
    simulate: dict[str, Any] | None = None

    @property
    def multi(self) -> bool:
        """Whether the data-dependent notebooks run once per seed."""
        return len(self.seeds) > 1


def reproduce(
    notebooks_dir: str | Path | None = None,
    *,
    out: str | Path | None = None,
    quick: bool = False,
    seeds: Sequence[int] | None = None,
    data_dir: str | Path | None = None,
    only: Sequence[str] | None = None,
    params: Mapping[str, Any] | None = None,
    jobs: int | None = None,
    executor: Executor | Any | None = None,
    cell_timeout: float | None = None,
    kernel_name: str | None = None,
    progress_bar: bool = True,
    write_report: bool = True,
    command: str | None = None,
    log: Log = _print,
) -> ReproduceResult:
    """Run the notebooks in order, write ``run.json``, the seeds summary and the report.

    Parameters
    ----------
    notebooks_dir : folder of ``NN_name.ipynb``; default :func:`default_notebooks_dir`.
    out : run folder; default ``out/`` beside the notebooks folder. When given, the
        results (``figures/``, ``tables/``, ``data/``) go there too; when not, they go
        into the checkout (the notebooks folder's parent).
    quick : pass ``quick=True`` (each notebook's small sizes) instead of the paper's.
    seeds : one seed: a normal run at that seed; several: the data-dependent notebooks
        run once per seed, each seed in ``OUT/seeds/seed-K/``, the seeds in parallel.
    data_dir : the user's takes, passed as ``data_dir`` (docs/data.md).
    only : notebook numbers or stems to run.
    params : extra ``NAME: value`` pairs, each passed to the notebooks that declare it.
    jobs : parallel seed runs (default: as many as seeds, at most the CPU count); 1 runs
        them one after the other in this process.
    executor : a ``concurrent.futures`` executor for the per-seed chains instead, or a
        :class:`distributed.Client` (neither is shut down here). Its workers may be on
        other machines: each chain is sent with its notebooks, runs in a temporary
        folder on its worker and sends back its files (executed copies, figures, tables,
        data, results), written here under ``OUT`` as the process pool would have;
        with a ``Client`` the workers' progress lines are printed here too. The workers
        should be processes of one thread each: nbclient's kernel clients leak event
        loops and sockets when several run in threads of one process. The notebooks
        that run once run in this process (docs/reproduce.md, *On a cluster*).
    cell_timeout : seconds per cell (default: no limit).
    kernel_name : the Jupyter kernel to run the notebooks in (default: each notebook's).
    progress_bar : show papermill's progress bars (those of the per-seed chains only
        with ``jobs=1``).
    write_report : write ``report.md`` and ``report.html`` into the run folder.
    command : the command line, recorded in ``run.json`` and the report.
    log : receives the progress lines (default: print them).

    Returns
    -------
    ReproduceResult
        Failed notebooks are in ``result.failures`` (``describe_failure()`` says which
        cell and where the executed copy is); nothing is raised for them.
    """
    from hallnb.face import report as report_mod

    t0 = time.perf_counter()
    plan = _plan_run(notebooks_dir, out, quick, seeds, data_dir, only, params, log)
    _log_plan(plan, quick, log)
    common = {"cell_timeout": cell_timeout, "kernel_name": kernel_name}
    runs, results_dirs, interrupted = _run_plan(plan, jobs, executor, progress_bar, common, log)
    run_dir = plan.run_dir
    result = ReproduceResult(run_dir, results_dirs, runs, time.perf_counter() - t0)
    manifest = _manifest(plan, quick, command, results_dirs, runs, interrupted, result.wall_s)
    run_dir.mkdir(parents=True, exist_ok=True)
    (run_dir / "run.json").write_text(json.dumps(manifest, indent=2, default=str) + "\n")
    if plan.multi:
        _summarise_seeds(result, manifest, log)
    at_checkout = out is None and data_dir is None and not plan.multi and not only
    if at_checkout and all(r.ok for r in runs) and not interrupted:
        refresh_readme_figures(plan.results_root, log)
    if write_report:
        result.report = report_mod.write_report(run_dir, manifest)
        log(f"report: {result.report}")
    warned = [(r.notebook, w) for r in runs for w in r.warnings]
    if warned:
        log(f"{len(warned)} warning(s) from the notebooks (also in the report):")
        for stem, w in warned:
            log(f"  {stem}: {w}")
    log(
        f"hallnb reproduce: {sum(r.ok for r in runs)}/{len(runs)} notebook run(s) ok "
        f"in {result.wall_s:.1f} s"
    )
    if interrupted:
        raise KeyboardInterrupt(
            f"interrupted in {runs[-1].describe_failure()}; run.json and the report "
            f"of what finished are in {run_dir}"
        )
    return result


def _plan_run(
    notebooks_dir: str | Path | None,
    out: str | Path | None,
    quick: bool,
    seeds: Sequence[int] | None,
    data_dir: str | Path | None,
    only: Sequence[str] | None,
    params: Mapping[str, Any] | None,
    log: Log,
) -> _Plan:
    """Find the notebooks and the run's folders; check the seeds, the takes, the parameters."""
    nb_dir = Path(notebooks_dir) if notebooks_dir is not None else default_notebooks_dir()
    nb_dir = nb_dir.resolve()
    notebooks = find_notebooks(nb_dir, only)
    if not notebooks:
        raise InputError(f"notebooks folder {nb_dir}: no NN_name.ipynb notebooks in it")
    run_dir = Path(out).resolve() if out is not None else nb_dir.parent / "out"
    results_root = run_dir if out is not None else nb_dir.parent
    seeds = [int(s) for s in (seeds if seeds else [0])]
    if len(set(seeds)) != len(seeds):
        raise InputError(f"--seeds {seeds}: each seed once, please")
    offered: dict[str, Any] = {"quick": bool(quick)}
    skipped: list[str] = []
    simulate: dict[str, Any] | None = {"quick": bool(quick)}
    if data_dir is not None:
        data = Path(data_dir).absolute()
        run_dir, notebooks, skipped = _plan_data(data, out, notebooks, log)
        results_root = run_dir
        # nothing is simulated with your takes: not the simulated board either
        offered.update(data_dir=str(data), port=None)
        simulate = None
    elif out is not None:
        _check_out_folder(Path(out))
    offered.update(_checked_params(params, notebooks))
    return _Plan(nb_dir, notebooks, run_dir, results_root, seeds, offered, skipped, simulate)


def _check_out_folder(out: Path) -> None:
    """``--out`` must be a folder (or not exist yet), not a file or below one."""
    for p in (out, *out.parents):
        if p.exists() and not p.is_dir():
            raise InputError(f"--out {out}: expected a folder, but {p} is a file")


def check_out_dir(data_dir: str | Path, out: str | Path) -> Path:
    """``out``, resolved, refused where it lies inside the data folder or holds it.

    Every path is compared as given and with its symbolic links resolved, and against
    every rig and take folder of the data folder resolved too: a take linked in from
    elsewhere is part of the data folder, and nothing may be written inside it.

    Parameters
    ----------
    data_dir : str or Path
        The data folder (``--data``).
    out : str or Path
        The run folder (``--out``).

    Returns
    -------
    Path
        ``out`` resolved.
    """
    from hallnb.data.folder import find_rigs

    _check_out_folder(Path(out))
    o_abs, o = Path(out).absolute(), Path(out).resolve()
    data = Path(data_dir)
    inside = {data.absolute(), data.resolve()}
    for rig in find_rigs(data):
        for folder in (rig.path, *(t.path for t in rig.takes)):
            inside |= {folder.absolute(), folder.resolve()}
    for d in sorted(inside):
        if any(x == d or d in x.parents for x in (o_abs, o)):
            raise InputError(
                f"--out {out}: expected a folder outside the data folder {data} (it is never "
                f"written to), got one inside {d}"
            )
    if any(x in data.resolve().parents or x in data.absolute().parents for x in (o, o_abs)):
        raise InputError(
            f"--out {out}: expected a folder that does not hold the data folder {data}, "
            "got one of its parents; pick a results folder of its own"
        )
    return o


def _plan_data(
    data: Path, out: str | Path | None, notebooks: list[Notebook], log: Log
) -> tuple[Path, list[Notebook], list[str]]:
    """The run folder, the notebooks to run and those left out for the takes in ``data``."""
    rigs = _checked_rigs(data)
    if out is None:
        out = Path.cwd() / "out"
        log(f"--data without --out: the results go to {out}")
    run_dir = check_out_dir(data, out)
    for rig in rigs:
        log(
            f"--data {data}: rig {rig.name}: {len(rig.train)} training and "
            f"{len(rig.test)} test take(s)"
        )
    skipped = [nb.stem for nb in notebooks if not _own_data(nb.path)]
    for stem in skipped:
        log(f"{stem}: reads no data folder (the simulator or a board); not run with --data")
    notebooks = [nb for nb in notebooks if nb.stem not in skipped]
    if not any("data_dir" in nb.parameters for nb in notebooks):
        log("note: no selected notebook declares data_dir; --data is not used")
    return run_dir, notebooks, skipped


def _checked_rigs(data: Path) -> list:
    """The rigs of the takes in ``data``; any problem with them stops the run here."""
    from hallnb.data.folder import check_rigs, find_rigs

    rigs = find_rigs(data)
    problems = check_rigs(rigs)
    if problems:
        raise InputError(
            f"--data {data}: {len(problems)} problem(s), nothing was run:\n  "
            + "\n  ".join(problems)
        )
    return rigs


def _checked_params(params: Mapping[str, Any] | None, notebooks: list[Notebook]) -> dict[str, Any]:
    """The ``--param`` pairs, each checked to be declared by a selected notebook."""
    checked: dict[str, Any] = {}
    for name, value in (params or {}).items():
        if name in ("out_dir", "seed"):
            raise InputError(f"--param {name}: set it with --out / --seeds instead")
        takers = [nb.stem for nb in notebooks if name in nb.parameters]
        if not takers:
            declared = sorted({p for nb in notebooks for p in nb.parameters})
            raise InputError(
                f"--param {name}: no selected notebook declares it; they declare {declared}"
            )
        checked[name] = value
    return checked


def _log_plan(plan: _Plan, quick: bool, log: Log) -> None:
    """Log what the run will do: how many notebooks, sizes, seeds, where the results go."""
    sizes = "quick sizes" if quick else "full sizes"
    results = plan.results_root if not plan.multi else plan.run_dir / "seeds"
    log(
        f"hallnb reproduce: {len(plan.notebooks)} notebook(s) from {plan.nb_dir}, {sizes}, "
        f"seed(s) {plan.seeds}; results in {results}, "
        f"executed copies in {plan.run_dir / 'executed'}"
    )


def _run_plan(
    plan: _Plan,
    jobs: int | None,
    executor: Executor | Any | None,
    progress_bar: bool,
    common: dict[str, Any],
    log: Log,
) -> tuple[list[NotebookRun], dict[int, Path], bool]:
    """Run the once-only notebooks, then the per-seed ones: (runs, results folders, Ctrl-C)."""
    runs: list[NotebookRun] = []
    results_dirs: dict[int, Path] = {}
    interrupted = False
    multi = plan.multi
    if multi and not any(nb.seeded for nb in plan.notebooks):
        log("note: no selected notebook is data-dependent; --seeds has nothing to repeat")
    shared = [nb for nb in plan.notebooks if not (multi and nb.seeded)]
    seeded = [nb for nb in plan.notebooks if multi and nb.seeded]
    if shared:
        chain = _Chain(
            tuple(shared),
            plan.seeds[0],
            plan.results_root,
            plan.run_dir / "executed",
            plan.offered,
            "",
            progress_bar,
            **common,
            simulate=plan.simulate,
        )
        try:
            runs += _run_chain(chain, log)
        except _Interrupted as exc:
            runs += exc.runs
            interrupted = True
        if not multi:
            results_dirs[plan.seeds[0]] = plan.results_root
    if seeded and all(r.ok for r in runs) and not interrupted:
        chains = _seed_chains(plan, seeded, progress_bar and jobs == 1, common)
        results_dirs = {c.seed: c.out_dir for c in chains}
        runs += _run_chains(chains, jobs, executor, log)
    elif seeded:
        log("the notebooks before the per-seed ones failed; not running the seeds")
    return runs, results_dirs, interrupted


def _seed_chains(
    plan: _Plan, seeded: list[Notebook], progress_bar: bool, common: dict[str, Any]
) -> list[_Chain]:
    """One chain of the data-dependent notebooks per seed, each in its own folders."""
    return [
        _Chain(
            tuple(seeded),
            s,
            plan.run_dir / "seeds" / f"seed-{s}",
            plan.run_dir / "executed" / f"seed-{s}",
            plan.offered,
            f"[seed {s}] ",
            progress_bar,
            **common,
            simulate=plan.simulate,
        )
        for s in plan.seeds
    ]


def _manifest(
    plan: _Plan,
    quick: bool,
    command: str | None,
    results_dirs: dict[int, Path],
    runs: list[NotebookRun],
    interrupted: bool,
    wall_s: float,
) -> dict[str, Any]:
    """What ``run.json`` holds: the run's options, folders, notebooks, runs, versions."""
    versions = package_versions()
    offered = plan.offered
    return {
        "format": "hallnb-run 1",
        "finished": datetime.now(timezone.utc).isoformat(timespec="seconds"),
        "command": command,
        "notebooks_dir": str(plan.nb_dir),
        "quick": bool(quick),
        "seeds": plan.seeds,
        "data_dir": offered.get("data_dir"),
        "skipped_with_data": plan.skipped,
        "params": {k: v for k, v in offered.items() if k not in ("quick", "data_dir")},
        "results_root": str(plan.results_root),
        "results_dirs": {str(k): str(v) for k, v in results_dirs.items()},
        "notebooks": [
            {"stem": nb.stem, "seeded": plan.multi and nb.seeded, "declares": sorted(nb.parameters)}
            for nb in plan.notebooks
        ],
        "rigs": _rigs_of_run(plan, results_dirs),
        "interrupted": interrupted,
        "runs": [asdict(r) for r in runs],
        "wall_s": wall_s,
        "versions": versions,
    }


def _rigs_of_run(plan: _Plan, results_dirs: dict[int, Path]) -> list[dict[str, Any]]:
    """The rigs the run's data folder held: name, segments, simulated or recorded."""
    from hallnb.data.folder import find_rigs
    from hallnb.face.pipeline import simulated_folder

    root = results_dirs.get(plan.seeds[0], plan.results_root)
    folder = plan.offered.get("data_dir") or simulated_folder(root)
    try:
        rigs = find_rigs(folder)
        return [
            {"name": r.name, "segments": r.manipulator.n_segments, "simulated": r.simulated}
            for r in rigs
        ]
    except InputError:
        return []


def _summarise_seeds(result: ReproduceResult, manifest: Mapping[str, Any], log: Log) -> None:
    """Aggregate a several-seed run into ``result.seeds_summary``, write and log it."""
    from hallnb.face import report as report_mod

    gathered = report_mod.gather(manifest)
    for problem in gathered.problems:
        log(f"problem: {problem}")
    result.seeds_summary = gathered.summary
    report_mod.write_seeds_summary(result.seeds_summary, result.out)
    log(report_mod.seeds_summary_markdown(result.seeds_summary))


_README_FIGURE = re.compile(r"\]\(docs/figures/([A-Za-z0-9_.-]+\.(?:png|gif))\)")


def refresh_readme_figures(checkout: str | Path, log: Log = _print) -> list[Path]:
    """Copy the figures the README shows (``docs/figures/NAME``) from the run's ``figures/``.

    Every ``](docs/figures/NAME.png)`` (or ``.gif``) in ``<checkout>/README.md`` whose
    ``<checkout>/figures/NAME`` exists is copied over, so the README's pictures are those
    of the last run at the checkout; the names not produced by the run are listed.
    Returns the copied files.
    """
    root = Path(checkout)
    readme = root / "README.md"
    if not readme.is_file():
        return []
    names = list(dict.fromkeys(_README_FIGURE.findall(readme.read_text(encoding="utf-8"))))
    copied, absent = [], []
    for name in names:
        src = root / "figures" / name
        if not src.is_file():
            absent.append(name)
            continue
        dst = root / "docs" / "figures" / name
        dst.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(src, dst)
        copied.append(dst)
    if copied:
        log(f"README figures refreshed from this run: {len(copied)} in {root / 'docs' / 'figures'}")
    if absent:
        log(f"README figures this run did not make (left as they were): {', '.join(absent)}")
    return copied


def _run_chains(
    chains: list[_Chain], jobs: int | None, executor: Any, log: Log
) -> list[NotebookRun]:
    """Run the per-seed chains: here (``jobs=1``), in a process pool, or on ``executor``.

    A given executor's workers may be on other machines: each chain is sent with its
    notebooks, runs in a temporary folder there and sends its files back
    (:func:`_run_chain_detached`), which are written here under the chain's folders. A
    :class:`distributed.Client` as ``executor`` also relays the workers' progress lines.
    """
    from hallnb.face.cluster import is_client

    if jobs is None:
        jobs = min(len(chains), os.cpu_count() or 1)
    if jobs < 1:
        raise InputError(f"--jobs {jobs}: expected a positive number")
    if executor is None and jobs == 1:
        return [r for c in chains for r in _run_chain(c, log)]
    own = executor is None
    client = executor if is_client(executor) else None
    topic = None
    if own:
        # spawn: safe beside the threads of a running kernel client, and portable
        executor = ProcessPoolExecutor(jobs, mp_context=multiprocessing.get_context("spawn"))
    else:
        sources = tuple(nb.path.read_bytes() for nb in chains[0].notebooks)
        if client is not None:
            topic = f"hallnb-reproduce-{os.getpid()}-{time.time_ns()}"
            client.subscribe_topic(topic, lambda event: log(str(event[1])))
            executor = client.get_executor(pure=False)
        chains = [replace(c, sources=sources, topic=topic) for c in chains]
        for c in chains:  # results of an earlier run must not outlive a failure now
            for nb in c.notebooks:
                (c.out_dir / "tables" / f"results_{nb.stem}.json").unlink(missing_ok=True)
    by_seed: dict[int, list[NotebookRun]] = {}
    try:
        futures = {executor.submit(_run_chain_in_worker, c): c for c in chains}
        for fut in as_completed(futures):
            c = futures[fut]
            got = fut.result()
            by_seed[c.seed] = _unpack(got, c) if isinstance(got, _Shipped) else got
            ok = sum(r.ok for r in by_seed[c.seed])
            where = f" on {got.worker}" if isinstance(got, _Shipped) else ""
            log(f"[seed {c.seed}] finished{where}: {ok}/{len(c.notebooks)} notebook(s) ok")
    finally:
        if own:
            executor.shutdown()
        if topic is not None:
            client.unsubscribe_topic(topic)
    return [r for c in chains for r in by_seed[c.seed]]
