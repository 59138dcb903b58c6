"""The whole run of ``hallnb reproduce``: the plan's chains, ``run.json``, the seeds summary,
the report and the README's figures.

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
"""

from __future__ import annotations

import json
import platform
import re
import shutil
import time
from collections.abc import Mapping, Sequence
from concurrent.futures import Executor
from dataclasses import asdict, dataclass, field, replace
from datetime import datetime, timezone
from importlib import metadata
from pathlib import Path
from typing import Any

from hallnb import __version__
from hallnb.errors import InputError
from hallnb.face.reproduce.chain import Log, _Chain, _Interrupted, _print, _run_chain
from hallnb.face.reproduce.execute import NotebookRun
from hallnb.face.reproduce.plan import _log_plan, _Plan, _plan_run
from hallnb.face.reproduce.pool import _run_chains

#: Packages whose versions the run records.
VERSIONED_PACKAGES = (
    "hallnb", "numpy", "scipy", "pandas", "pyarrow", "magpylib", "torch", "matplotlib",
    "pyserial", "papermill", "nbclient", "nbformat", "ipykernel", "ipywidgets",
)  # fmt: skip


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
            out[name] = f"{__version__} (source checkout)" if name == "hallnb" else "not installed"
    return out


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
    run_dir = plan.run_dir
    base = _Chain(
        (),
        plan.seeds[0],
        plan.results_root,
        run_dir / "executed",
        plan.offered,
        "",
        progress_bar,
        cell_timeout,
        kernel_name,
        simulate=plan.simulate,
    )
    runs, results_dirs, interrupted = _run_plan(plan, jobs, executor, base, log)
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


def _run_plan(
    plan: _Plan, jobs: int | None, executor: Executor | Any | None, base: _Chain, log: Log
) -> tuple[list[NotebookRun], dict[int, Path], bool]:
    """Run the once-only notebooks, then the per-seed ones: (runs, results folders, Ctrl-C).

    ``base`` is the chain of the once-only notebooks' seed and folders, with no notebooks.
    """
    runs: list[NotebookRun] = []
    results_dirs: dict[int, Path] = {}
    interrupted = False
    multi = plan.multi
    if multi and not any(nb.seeded for nb in plan.notebooks):
        log("note: no selected notebook is data-dependent; --seeds has nothing to repeat")
    shared = tuple(nb for nb in plan.notebooks if not (multi and nb.seeded))
    seeded = tuple(nb for nb in plan.notebooks if multi and nb.seeded)
    if shared:
        try:
            runs += _run_chain(replace(base, notebooks=shared), log)
        except _Interrupted as exc:
            runs += exc.runs
            interrupted = True
        if not multi:
            results_dirs[plan.seeds[0]] = plan.results_root
    if seeded and all(r.ok for r in runs) and not interrupted:
        # one chain of the data-dependent notebooks per seed, each in its own folders
        chains = [
            replace(
                base,
                notebooks=seeded,
                seed=s,
                out_dir=plan.run_dir / "seeds" / f"seed-{s}",
                executed_dir=base.executed_dir / f"seed-{s}",
                label=f"[seed {s}] ",
                progress_bar=base.progress_bar and jobs == 1,
            )
            for s in plan.seeds
        ]
        results_dirs = {c.seed: c.out_dir for c in chains}
        runs += _run_chains(chains, jobs, executor, log)
    elif seeded:
        log("the notebooks before the per-seed ones failed; not running the seeds")
    return runs, results_dirs, interrupted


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
        "versions": package_versions(),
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
