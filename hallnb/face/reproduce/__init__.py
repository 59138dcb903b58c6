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

One module per job:

- :mod:`.notebooks`: finding the notebooks and parsing their ``parameters`` cells;
- :mod:`.execute`: one notebook through papermill, the cell it failed in, its warnings;
- :mod:`.chain`: the notebooks in order at one seed, Ctrl-C included;
- :mod:`.pool`: the per-seed chains on a process pool or a dask cluster;
- :mod:`.plan`: what a run is to do, checked before anything runs;
- :mod:`.run`: :func:`reproduce` itself, ``run.json``, the seeds summary, the report and
  the README's figures.
"""

from hallnb.face.reproduce.execute import DEFAULT_CELL_TIMEOUT_S as DEFAULT_CELL_TIMEOUT_S
from hallnb.face.reproduce.run import ReproduceResult as ReproduceResult
from hallnb.face.reproduce.run import package_versions as package_versions
from hallnb.face.reproduce.run import reproduce as reproduce
