"""What a run is to do: the notebooks, the seeds, the folders, the parameters, each checked
before anything runs (a data folder's takes, an output folder outside it)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from hallnb.errors import InputError
from hallnb.face.reproduce.chain import Log
from hallnb.face.reproduce.notebooks import Notebook, default_notebooks_dir, find_notebooks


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
    elsewhere is part of the data folder, and nothing may be written inside it; nor may
    ``out`` hold a take or a take's file that a symbolic link brings in.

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
    rigs = find_rigs(data)
    for rig in rigs:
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
    linked = [p for rig in rigs for t in rig.takes for p in (t.path, *t.path.iterdir())]
    for f in linked:
        if o in f.resolve().parents:
            raise InputError(
                f"--out {out}: expected a folder outside the data folder {data} (it is never "
                f"written to), but its {f} is a link into it"
            )
    return o


def _plan_data(
    data: Path, out: str | Path | None, notebooks: list[Notebook], log: Log
) -> tuple[Path, list[Notebook], list[str]]:
    """The run folder, the notebooks to run and those left out for the takes in ``data``."""
    from hallnb.data.folder import check_rigs, find_rigs

    rigs = find_rigs(data)
    problems = check_rigs(rigs)
    if problems:  # any problem with the takes stops the run here
        raise InputError(
            f"--data {data}: {len(problems)} problem(s), nothing was run:\n  "
            + "\n  ".join(problems)
        )
    if out is None:
        out = Path.cwd() / "out"
        log(f"--data without --out: the results go to {out}")
    run_dir = check_out_dir(data, out)
    for rig in rigs:
        log(
            f"--data {data}: rig {rig.name}: {len(rig.train)} training and "
            f"{len(rig.test)} test take(s)"
        )
    skipped = [nb.stem for nb in notebooks if not nb.own_data]
    for stem in skipped:
        log(f"{stem}: reads no data folder (the simulator or a board); not run with --data")
    notebooks = [nb for nb in notebooks if nb.stem not in skipped]
    if not any("data_dir" in nb.parameters for nb in notebooks):
        log("note: no selected notebook declares data_dir; --data is not used")
    return run_dir, notebooks, skipped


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
