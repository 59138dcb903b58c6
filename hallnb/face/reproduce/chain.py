"""A chain of notebooks: run in order at one seed into one results root, stopped by a
failure or by Ctrl-C (which names the cell it was in)."""

from __future__ import annotations

import contextlib
import io
import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from hallnb.face.reproduce.execute import (
    CellFailure,
    NotebookRun,
    _failure_from_copy,
    run_notebook,
)
from hallnb.face.reproduce.notebooks import Notebook, select_parameters

Log = Callable[[str], None]


def _print(msg: str) -> None:
    print(msg, flush=True)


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


class _Interrupted(KeyboardInterrupt):
    """Ctrl-C during a chain, carrying the runs so far (the last one interrupted)."""

    def __init__(self, runs: list[NotebookRun]) -> None:
        super().__init__()
        self.runs = runs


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
        On Ctrl-C, with the runs so far (the last one interrupted, naming the cell it was
        in if known).
    """
    runs: list[NotebookRun] = []
    if chain.simulate is not None and any("data_dir" in nb.parameters for nb in chain.notebooks):
        chain = replace(chain, offered={**chain.offered, "data_dir": str(_simulate(chain, log))})
    n = len(chain.notebooks)
    for i, nb in enumerate(chain.notebooks, 1):
        offered = {"out_dir": str(chain.out_dir), "seed": chain.seed, **chain.offered}
        params = select_parameters(nb.parameters, offered)
        at = f"{chain.label}[{i}/{n}] {nb.stem}"
        log(f"{at} ...")
        # results of an earlier run of this notebook must not outlive a failure now
        (chain.out_dir / "tables" / f"results_{nb.stem}.json").unlink(missing_ok=True)
        executed = chain.executed_dir / f"{nb.stem}.ipynb"
        t0 = time.perf_counter()
        try:
            run = run_notebook(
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
            failure = replace(
                _failure_from_copy(executed, exc) or CellFailure(0, None, "", "", ""),
                ename="KeyboardInterrupt",
                evalue="interrupted (Ctrl-C or a signal)",
            )
            wall = time.perf_counter() - t0
            run = NotebookRun(
                nb.stem, chain.seed, str(executed), str(chain.out_dir), params, wall, False, failure
            )
            log(f"{at} INTERRUPTED in {failure.describe()}")
            raise _Interrupted([*runs, run]) from exc
        runs.append(run)
        where = f" in {run.failure.describe()}" if run.failure else ""
        log(f"{at} {'ok' if run.ok else 'FAILED'} in {run.wall_s:.1f} s{where}")
        if not run.ok:
            skipped = [x.stem for x in chain.notebooks[i:]]
            if skipped:
                log(f"{chain.label}skipping the notebooks after it: {', '.join(skipped)}")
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
