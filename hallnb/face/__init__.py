"""The face: what a person runs. Stages never import it.

- :mod:`.cli`: the ``hallnb`` command line;
- :mod:`.pipeline`: the one road of every rig, a data folder's rigs through ground truth,
  strain networks and shapes (a user's folder is read, never written; without one, the
  paper's rigs are simulated into one);
- :mod:`.steps_02` .. :mod:`.steps_07`: each notebook's steps on the rigs of a data folder
  (the notebooks call one function per step and draw what it returns);
- :mod:`.reproduce` (papermill), :mod:`.report` and :mod:`.headlines` (the results
  report), :mod:`.outputs`, :mod:`.interactive` (widgets in a live notebook),
  :mod:`.cluster` (dask), :mod:`.plot` (the live plot).

The names below are imported on first use, so that ``hallnb`` commands start fast.
"""

from __future__ import annotations

from hallnb.lazy import lazy_attributes

#: Each public name and the module it lives in.
_HOME = {
    "main": ".cli",
    "connect": ".cluster",
    "is_interactive": ".interactive",
    "live_or_static": ".interactive",
    "slider_or_static": ".interactive",
    "output_root": ".outputs",
    "record_results": ".outputs",
    "save_figure": ".outputs",
    "save_table": ".outputs",
    "ground_truth": ".pipeline",
    "load_model": ".pipeline",
    "open_data": ".pipeline",
    "rig_outputs": ".pipeline",
    "rig_tables": ".pipeline",
    "train_rig": ".pipeline",
    "rewrite_report": ".report",
    "write_report": ".report",
    "package_versions": ".reproduce",
}

__all__ = [
    "connect",
    "ground_truth",
    "is_interactive",
    "live_or_static",
    "load_model",
    "main",
    "open_data",
    "output_root",
    "package_versions",
    "record_results",
    "rewrite_report",
    "rig_outputs",
    "rig_tables",
    "save_figure",
    "save_table",
    "slider_or_static",
    "train_rig",
    "write_report",
]


__getattr__ = lazy_attributes(__name__, _HOME)
