"""pytest settings for the whole checkout: the unit tests and the notebooks (nbmake).

``python -m pytest`` also executes every ``notebooks/NN_*.ipynb`` at its quick defaults
(``--nbmake`` in pyproject's addopts). For each notebook the kernel gets

- ``PYTHONPATH`` starting with this checkout, so ``import hallnb`` works even where the
  package is not installed;
- ``HALLNB_OUT``: one folder per test session under pytest's temporary directory, shared
  by the notebooks (a later notebook finds an earlier one's outputs) and never the
  checkout's own ``figures/`` and ``tables/``;
- ``HALLNB_INTERACTIVE=0``: widget cells draw static figures (hallnb.face.interactive).

Notebook items carry the ``notebooks`` marker: ``python -m pytest -m "not notebooks"``
runs the unit tests alone.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent

# One BLAS thread per process (this one and the notebooks' kernels), as hallnb reproduce
# runs its kernels (hallnb.face.reproduce.ONE_THREAD): hallnb's matrices are small, and on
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


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    for item in items:
        if item.path.suffix == ".ipynb":
            item.add_marker(pytest.mark.notebooks)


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
