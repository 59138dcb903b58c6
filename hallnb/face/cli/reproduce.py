"""``hallnb reproduce``: rerun every notebook with papermill and write the results report.

See :mod:`hallnb.face.reproduce` and docs/reproduce.md.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import shlex
import sys
from collections.abc import Iterator
from typing import Any

from hallnb.errors import InputError


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``hallnb reproduce`` and its options to the CLI's subcommands.

    Parameters
    ----------
    subparsers : argparse._SubParsersAction
        The subcommands of the ``hallnb`` parser.

    Returns
    -------
    None
    """
    p = subparsers.add_parser(
        "reproduce",
        help="run the notebooks in order (papermill) and write the results report",
        description=(
            "Run notebooks/NN_*.ipynb in order with papermill at the paper's sizes "
            "(or --quick), regenerate figures/ and tables/, keep the executed copies "
            "under OUT/executed/ and write OUT/report.md. Exit status 1 if a notebook fails."
        ),
    )
    # ``--quick``, ``--seeds``, ``--data``, ``--out``, ``--only``: what runs, where to.
    p.add_argument("--quick", action="store_true", help="each notebook's small sizes (minutes)")
    p.add_argument(
        "--seeds",
        type=int,
        nargs="+",
        metavar="SEED",
        help="seeds; several rerun the data-dependent notebooks per seed, in parallel, "
        "and report mean and spread (default: 0)",
    )
    p.add_argument("--data", metavar="DIR", help="a folder of your own takes (docs/data.md)")
    p.add_argument(
        "--out",
        metavar="OUT",
        help="run folder for executed notebooks and the report (default: out/ in the "
        "checkout; figures/ and tables/ then go to the checkout). Given, everything goes here",
    )
    p.add_argument("--only", nargs="+", metavar="NN", help="run only these notebooks (01 03)")
    # ``--jobs`` and ``--scheduler``: where the per-seed chains run.
    p.add_argument(
        "--jobs", type=int, metavar="N", help="seed runs in parallel (default: min(seeds, CPUs))"
    )
    p.add_argument(
        "--scheduler",
        metavar="ADDRESS",
        help="run the per-seed chains on a dask.distributed cluster: its scheduler's address "
        "(tcp://host:8786), or 'local' to start one here with --jobs workers; needs the "
        'cluster extra (pip install -e ".[cluster]"); see docs/reproduce.md',
    )
    # ``--param``, ``--notebooks``, ``--timeout``, ``--no-progress``: how notebooks run.
    from hallnb.face.reproduce import DEFAULT_CELL_TIMEOUT_S

    p.add_argument(
        "-p",
        "--param",
        action="append",
        default=[],
        metavar="NAME=VALUE",
        help="pass a parameter to the notebooks that declare it (repeatable), e.g. -p segments=3",
    )
    p.add_argument("--notebooks", metavar="DIR", help="notebooks folder (default: the checkout's)")
    p.add_argument(
        "--timeout",
        type=float,
        metavar="S",
        default=None,
        help="seconds one cell may run before the run fails naming that notebook and cell "
        f"(default: {DEFAULT_CELL_TIMEOUT_S:g}; 0: no limit)",
    )
    p.add_argument("--no-progress", action="store_true", help="no per-cell progress bar")
    # ``--report-only``.
    p.add_argument(
        "--report-only",
        action="store_true",
        help="run nothing: rewrite OUT/report.md from OUT/run.json and the results files",
    )
    p.set_defaults(func=run)


def _cell_timeout(given: float | None, default: float) -> float | None:
    if given is None:
        return default
    if given < 0 or given != given:
        raise InputError(f"--timeout {given:g}: expected seconds >= 0 (0: no limit)")
    return given or None


def run(args: argparse.Namespace) -> int:
    from hallnb.face.reproduce import DEFAULT_CELL_TIMEOUT_S, reproduce
    from hallnb.face.reproduce.notebooks import default_notebooks_dir, parse_param

    if args.report_only:
        from hallnb.face.report import rewrite_report

        out = args.out or default_notebooks_dir().parent / "out"
        print(f"report: {rewrite_report(out)}")
        return 0

    params = dict(parse_param(t) for t in args.param)
    cluster = (
        _cluster(args.scheduler, args.seeds, args.jobs)
        if args.scheduler is not None
        else contextlib.nullcontext((None, args.jobs))
    )
    with cluster as (executor, jobs):
        result = reproduce(
            args.notebooks,
            out=args.out,
            quick=args.quick,
            seeds=args.seeds,
            data_dir=args.data,
            only=args.only,
            params=params,
            jobs=jobs,
            executor=executor,
            cell_timeout=_cell_timeout(args.timeout, DEFAULT_CELL_TIMEOUT_S),
            progress_bar=not args.no_progress,
            command=shlex.join(["hallnb", *sys.argv[1:]])
            if sys.argv and sys.argv[1:2] == ["reproduce"]
            else None,
        )
    for r in result.failures:
        print(f"hallnb reproduce: error: {r.describe_failure()}", file=sys.stderr)
    return 0 if result.ok else 1


@contextlib.contextmanager
def _cluster(
    scheduler: str, seeds: list[int] | None, jobs: int | None
) -> Iterator[tuple[Any, int | None]]:
    """``(client, jobs)`` for ``--scheduler``; ``(None, jobs)`` when there is one seed."""
    from hallnb.face.cluster import LOCAL, connect, require_distributed

    require_distributed("--scheduler")
    if len(set(seeds or [0])) < 2:
        print("--scheduler: one seed, no per-seed chains to spread; everything runs here")
        yield None, jobs
        return
    workers = jobs
    if scheduler.strip() == LOCAL and workers is None:
        workers = min(len(seeds), os.cpu_count() or 1)
    with connect(scheduler, workers=workers) as client:
        n = len(client.nthreads())
        print(f"--scheduler {scheduler}: {client.scheduler.address}, {n} worker(s)")
        yield client, None
