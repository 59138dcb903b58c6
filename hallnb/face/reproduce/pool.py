"""The per-seed chains in parallel: a process pool, a ``concurrent.futures`` executor or a
dask cluster, whose workers may be on other machines (each chain then runs detached in a
temporary folder of its worker and sends its files back; docs/reproduce.md, *On a
cluster*)."""

from __future__ import annotations

import contextlib
import functools
import multiprocessing
import os
import platform
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from hallnb.errors import InputError
from hallnb.face.reproduce.chain import Log, _Chain, _print, _run_chain
from hallnb.face.reproduce.execute import NotebookRun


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

    return functools.partial(get_worker().log_event, topic)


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
            for f in sorted(folder.rglob("*")):  # none where the chain wrote nothing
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
