"""One notebook through papermill: its kernel's environment, where it failed, what it warned.

The kernels see ``HALLNB_OUT`` (the results root), ``HALLNB_INTERACTIVE=0`` (widget cells
draw static figures, :mod:`hallnb.face.interactive`), one BLAS thread where the user set
none, and a ``PYTHONPATH`` that starts with the checkout running this code, so they import
the same ``hallnb``.
"""

from __future__ import annotations

import contextlib
import logging
import os
import re
import shutil
import tempfile
import time
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import nbformat

import hallnb
from hallnb.face.reproduce.notebooks import Notebook

#: Seconds one cell may run under ``hallnb reproduce`` before the run fails with that cell
#: named (``--timeout``; 0 waits as long as it takes). The longest cell at the paper's
#: sizes takes about 4 minutes on a 2-core machine, so this only catches a stalled kernel
#: or client.
DEFAULT_CELL_TIMEOUT_S = 1800.0

#: Environment variables set for the kernels.
ENV_OUT = "HALLNB_OUT"
ENV_INTERACTIVE = "HALLNB_INTERACTIVE"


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


def _read_copy(path: Path) -> Any:
    """An executed copy, ``None`` where there is none or it cannot be read."""
    try:
        return nbformat.read(str(path), as_version=4)
    except (OSError, ValueError):
        return None


def _failure_from_copy(path: Path, exc: BaseException) -> CellFailure | None:
    """Locate the failing cell in a (partially) executed copy after a kernel-level error.

    The cell with an error output, else the last cell papermill started (a dead kernel
    leaves no error output, and papermill marks that cell completed).
    """
    nb = _read_copy(path)
    if nb is None:
        return None
    started = [
        i for i, c in enumerate(nb.cells) if c.metadata.get("papermill", {}).get("start_time")
    ]
    errors_of = [[o for o in c.get("outputs", []) if o.output_type == "error"] for c in nb.cells]
    found = [i for i, errors in enumerate(errors_of) if errors] or started
    if not found:
        return None
    i = found[-1]
    cell, errors = nb.cells[i], errors_of[i]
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
    nb = _read_copy(path)
    found: list[str] = []
    for cell in nb.cells if nb is not None else []:
        for out in cell.get("outputs", []):
            if out.get("output_type") == "stream" and out.get("name") == "stderr":
                for m in _WARNING.finditer(out.get("text", "")):
                    text = f"{m.group(1)}: {m.group(2).strip()}"
                    if text not in found:
                        found.append(text)
    return found


def _known_parameters(record: logging.LogRecord) -> bool:
    """Drop papermill's complaints about parameters: :func:`parse_parameters` reads them."""
    return not record.getMessage().startswith(("Passed unknown parameter", "Unable to parse line"))


@contextlib.contextmanager
def _quiet_papermill() -> Iterator[None]:
    loggers = [logging.getLogger(n) for n in ("papermill", "papermill.translators")]
    for logger in loggers:
        logger.addFilter(_known_parameters)
    try:
        yield
    finally:
        for logger in loggers:
            logger.removeFilter(_known_parameters)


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
            cell = _source_cell(nbformat.read(str(executed), as_version=4), exc.cell_index)
            failure = CellFailure(cell, exc.exec_count, exc.source, exc.ename, str(exc.evalue))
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
