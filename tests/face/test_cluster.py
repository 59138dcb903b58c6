"""The seed chains and the grid search on a real dask.distributed LocalCluster.

Each run on the cluster is compared with the same run on the process pool: the table of
the grid search, and the seeds summary, results and failures of a two-seed reproduce of
the throwaway notebooks of tests/face/test_reproduce.py.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import nbformat
import pytest

from hallnb.errors import InputError
from hallnb.face.cli import main
from hallnb.face.cluster import connect
from hallnb.face.reproduce import reproduce
from tests.face.test_reproduce import STANDARD, make_notebooks, stage_results, write_notebook

SEEDS = [0, 3]


@pytest.mark.slow
def test_grid_search_on_a_local_cluster_gives_the_process_pools_table(tmp_path, capsys):
    box = ["design", "--h-count", "2", "--d-mm", "4", "6", "--theta-count", "3"]
    box += ["--n-per-axis", "5", "--workers", "2", "--quiet"]
    pool, cluster = tmp_path / "pool.csv", tmp_path / "cluster.csv"
    assert main([*box, "-o", str(pool)]) == 0
    assert main([*box, "--scheduler", "local", "-o", str(cluster)]) == 0
    said = capsys.readouterr().out
    assert said.count("12 designs") == 2 and said.count("best feasible design") == 2
    assert cluster.read_text() == pool.read_text()


def _with_a_failing_seed(d: Path) -> Path:
    """The test notebooks plus a per-seed one that writes a figure, then fails at seed 3."""
    make_notebooks(d)
    write_notebook(
        d / "05_eps.ipynb",
        STANDARD + "data_dir: str | None = None  # the user's takes\n",
        "from pathlib import Path\n"
        'fig = Path(out_dir, "figures", "eps.txt")\n'
        "fig.parent.mkdir(parents=True, exist_ok=True)\n"
        'fig.write_text(f"seed {seed} in {out_dir}")',
        'if seed == 3:\n    raise RuntimeError(f"no luck at seed {seed}")',
    )
    return d


def _outcome(out: Path) -> list[tuple]:
    runs = json.loads((out / "run.json").read_text())["runs"]
    return [
        (
            r["notebook"],
            r["seed"],
            r["ok"],
            r["failure"] and r["failure"]["cell"],
            Path(r["executed"]).relative_to(out).as_posix(),
            Path(r["out_dir"]).relative_to(out).as_posix(),
        )
        for r in runs
    ]


@pytest.mark.slow
def test_two_seed_reproduce_on_a_local_cluster_matches_the_process_pool(tmp_path, capsys):
    nbs = _with_a_failing_seed(tmp_path / "notebooks")
    pool, cluster = tmp_path / "pool", tmp_path / "cluster"
    only = ["01", "02", "05"]
    r = reproduce(nbs, out=pool, quick=True, seeds=SEEDS, only=only, jobs=2, progress_bar=False)
    assert [(f.notebook, f.seed) for f in r.failures] == [("05_eps", 3)]
    capsys.readouterr()
    argv = ["reproduce", "--notebooks", str(nbs), "--out", str(cluster), "--quick"]
    argv += ["--seeds", *map(str, SEEDS), "--only", *only, "--no-progress"]
    assert main([*argv, "--scheduler", "local", "--jobs", "2"]) == 1
    said = capsys.readouterr()

    summary = json.loads((cluster / "seeds_summary.json").read_text())
    assert summary == json.loads((pool / "seeds_summary.json").read_text())
    assert summary["02_beta:samples"]["n"] == 2
    assert _outcome(cluster) == _outcome(pool)
    # the workers' files came back under the driver's OUT, with the driver's paths in them
    for s in SEEDS:
        root = cluster / "seeds" / f"seed-{s}"
        on_pool = stage_results(pool / "seeds" / f"seed-{s}", "02_beta")
        # without --data each seed's chain simulates the paper's rigs into its own root
        assert on_pool["data_dir"] == str(pool / "seeds" / f"seed-{s}" / "data" / "simulated")
        assert stage_results(root, "02_beta") == {
            **on_pool,
            "env_out": str(root),
            "data_dir": str(root / "data" / "simulated"),
        }
        assert (root / "data" / "simulated" / "one-segment" / "manipulator.json").is_file()
        assert (root / "figures" / "eps.txt").read_text() == f"seed {s} in {root}"
        executed = nbformat.read(cluster / "executed" / f"seed-{s}" / "05_eps.ipynb", 4)
        injected = next(c for c in executed.cells if "injected-parameters" in c.metadata.tags)
        assert f'out_dir = "{root}"' in injected.source
    failed = nbformat.read(cluster / "executed" / "seed-3" / "05_eps.ipynb", 4)
    assert any(o.get("ename") == "RuntimeError" for c in failed.cells for o in c.get("outputs", []))
    # progress: which seed and notebook each worker is on, and the failing cell
    assert "--scheduler local: tcp://" in said.out and "2 worker(s)" in said.out
    lines = said.out.splitlines()
    for s in SEEDS:
        on = [ln for ln in lines if ln.startswith(f"[seed {s} @ tcp://127.0.0.1:")]
        assert [ln.split("] ", 1)[1] for ln in on if ln.endswith(" ...")] == [
            "[1/2] 02_beta ...",
            "[2/2] 05_eps ...",
        ], said.out
    failing = "05_eps FAILED in {} s in cell 3 (In [4]): `if seed == 3:`: RuntimeError"
    assert any(failing.split("{}")[0] in ln and failing.split("{}")[1] in ln for ln in lines)
    assert "05_eps (seed 3) failed in cell 3 (In [4])" in said.err
    assert str(cluster / "executed" / "seed-3" / "05_eps.ipynb") in said.err
    assert (cluster / "report.md").is_file()


@pytest.mark.slow
def test_without_dask_distributed_the_commands_say_how_to_install_it(tmp_path, capsys, monkeypatch):
    monkeypatch.setitem(sys.modules, "distributed", None)  # as if not installed
    design = ["design", "--h-count", "1", "--d-count", "1", "--theta-count", "1"]
    assert main([*design, "--scheduler", "local", "-o", str(tmp_path / "g.csv")]) == 1
    err = capsys.readouterr().err
    assert "--scheduler: expected dask.distributed to be installed" in err
    assert 'pip install -e ".[cluster]"' in err
    nbs = make_notebooks(tmp_path / "notebooks")
    argv = ["reproduce", "--notebooks", str(nbs), "--seeds", "0", "1", "--scheduler", "local"]
    assert main(argv) == 1
    assert 'pip install -e ".[cluster]"' in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


def test_a_scheduler_address_that_does_not_answer_is_named():
    with pytest.raises(InputError, match=r"tcp://127\.0\.0\.1:9: expected a running dask sch"):
        with connect("tcp://127.0.0.1:9", timeout=1.0):
            pass
    with pytest.raises(InputError, match="only size a --scheduler local cluster"):
        with connect("tcp://127.0.0.1:9", workers=2):
            pass
    with pytest.raises(InputError, match="expected at least 1 worker, got 0"):
        with connect("local", workers=0):
            pass
