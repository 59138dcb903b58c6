"""pytest settings for the whole checkout: the unit tests and the notebooks (nbmake).

``python -m pytest`` also executes every ``notebooks/NN_*.ipynb`` at its quick defaults
(``--nbmake`` in pyproject's addopts). For each notebook the kernel gets

- ``PYTHONPATH`` starting with this checkout, so ``import hallnb`` works even where the
  package is not installed;
- ``HALLNB_OUT``: one folder per test session under pytest's temporary directory, shared
  by the notebooks (a later notebook finds an earlier one's outputs) and never the
  checkout's own ``figures/`` and ``tables/``;
- ``HALLNB_INTERACTIVE=0``: widget cells draw static figures (hallnb.face.interactive).

Notebook items carry the ``notebooks`` and ``slow`` markers: ``python -m pytest -m "not
notebooks"`` runs the unit tests alone, ``-m "not slow"`` the development loop (README).

The suite runs on pytest-xdist's workers (``-n auto --dist loadgroup`` in pyproject's
addopts; ``-n 0`` runs it in this process). A worker runs whole groups: the notebooks and
the browser tests, in this order, form one (later notebooks read earlier ones' outputs,
and the browser's notebooks start from them: :func:`notebook_out`); tests/conftest.py
groups the rest by module, or with the shared simulated rigs. The notebooks' group is
handed out first: it is the longest.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent

# One BLAS thread per process (this one and the notebooks' kernels), as hallnb reproduce
# runs its kernels (hallnb.face.reproduce.execute.ONE_THREAD): hallnb's matrices are small, and on
# a 2-core machine with anything else running, threaded BLAS spent 2-6x as long in the
# ground truth's clock fit (docs/reproduce.md). numpy is not imported yet here.
for _name in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_name, "1")
_saved: dict[str, str | None] = {}


def _notebook_out(config: pytest.Config) -> Path:
    factory = getattr(config, "_tmp_path_factory", None)
    base = factory.getbasetemp() if factory is not None else Path(tempfile.gettempdir())
    out = base / "notebook-outputs"
    out.mkdir(parents=True, exist_ok=True)
    return out


#: The xdist group of the notebooks and of the browser tests that follow them.
NOTEBOOK_GROUP = "notebooks"


def _is_notebook(item: pytest.Item) -> bool:
    return item.path.suffix == ".ipynb"


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    for item in items:
        if _is_notebook(item):
            item.add_marker(pytest.mark.notebooks)
            item.add_marker(pytest.mark.slow)
            item.add_marker(pytest.mark.xdist_group(NOTEBOOK_GROUP))

    # the notebooks in their order, then the tests of their group, then the rest
    def rank(item: pytest.Item) -> int:
        if _is_notebook(item):
            return 0
        groups = [m.args[0] for m in item.iter_markers("xdist_group") if m.args]
        return 1 if NOTEBOOK_GROUP in groups else 2

    items.sort(key=rank)  # a stable sort: each part keeps its collection order


@pytest.fixture(scope="session")
def notebook_out(request: pytest.FixtureRequest) -> Path:
    """The results root the notebooks of this session (this worker) write to."""
    return _notebook_out(request.config)


def pytest_runtest_setup(item: pytest.Item) -> None:
    if item.path.suffix != ".ipynb":
        return
    paths = [str(ROOT), *filter(None, os.environ.get("PYTHONPATH", "").split(os.pathsep))]
    env = {
        "PYTHONPATH": os.pathsep.join(dict.fromkeys(paths)),
        "HALLNB_OUT": str(_notebook_out(item.config)),
        "HALLNB_INTERACTIVE": "0",
    }
    for k, v in env.items():
        _saved.setdefault(k, os.environ.get(k))
        os.environ[k] = v


def pytest_runtest_teardown(item: pytest.Item) -> None:
    if item.path.suffix != ".ipynb":
        return
    for k, v in _saved.items():
        if v is None:
            os.environ.pop(k, None)
        else:
            os.environ[k] = v
    _saved.clear()
