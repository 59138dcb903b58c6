"""Where figures, tables and headline results go, under stable names.

Notebooks call :func:`save_figure`, :func:`save_table` and :func:`record_results`; the
results report of ``hallnb reproduce`` reads what :func:`record_results` wrote. The
output root is, in order: the ``out_dir`` argument, the ``HALLNB_OUT`` environment
variable, the checkout that holds the current directory (the folder with ``hallnb/``
and ``notebooks/``), or the current directory.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import numpy as np


def output_root(out_dir: str | Path | None = None) -> Path:
    """The folder that holds ``figures/``, ``tables/`` and ``data/``."""
    if out_dir is not None:
        return Path(out_dir)
    env = os.environ.get("HALLNB_OUT")
    if env:
        return Path(env)
    here = Path.cwd().resolve()
    for p in (here, *here.parents):
        if (p / "hallnb").is_dir() and (p / "notebooks").is_dir():
            return p
    return here


def _dir(kind: str, out_dir: str | Path | None) -> Path:
    d = output_root(out_dir) / kind
    d.mkdir(parents=True, exist_ok=True)
    return d


def save_figure(fig: Any, name: str, out_dir: str | Path | None = None, dpi: int = 150) -> Path:
    """Save a matplotlib figure as ``figures/<name>.png`` and return the path."""
    path = _dir("figures", out_dir) / f"{name}.png"
    fig.savefig(path, dpi=dpi, bbox_inches="tight")
    return path


def save_table(
    df: Any, name: str, out_dir: str | Path | None = None, floatfmt: str = ".3g"
) -> Path:
    """Save a pandas DataFrame as ``tables/<name>.csv`` and ``tables/<name>.md``."""
    d = _dir("tables", out_dir)
    df.to_csv(d / f"{name}.csv")
    (d / f"{name}.md").write_text(_markdown(df, floatfmt) + "\n")
    return d / f"{name}.csv"


def _markdown(df: Any, floatfmt: str) -> str:
    cols = [str(df.index.name or "")] + [str(c) for c in df.columns]

    def fmt(v: Any) -> str:
        if isinstance(v, (float, np.floating)):
            return "" if np.isnan(v) else format(float(v), floatfmt)
        return str(v)

    rows = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for idx, row in df.iterrows():
        rows.append("| " + " | ".join([fmt(idx)] + [fmt(v) for v in row]) + " |")
    return "\n".join(rows)


def leaf(ours: Any, paper: Any, unit: str, source: str | None = None) -> dict[str, Any]:
    """A results leaf: our number beside the paper's, its unit and the takes it came from
    (:mod:`hallnb.face.report`)."""
    out = {"ours": ours, "paper": paper, "unit": unit}
    return out if source is None else {**out, "source": source}


def results_path(stage: str, out_dir: str | Path | None = None) -> Path:
    return _dir("tables", out_dir) / f"results_{stage}.json"


def record_results(stage: str, results: dict[str, Any], out_dir: str | Path | None = None) -> Path:
    """Write a stage's headline numbers to ``tables/results_<stage>.json``.

    ``results`` maps a name to a value or to ``{"ours": ..., "paper": ..., "unit": ...}``;
    numpy scalars and arrays are converted to plain JSON.
    """

    def plain(v: Any) -> Any:
        if isinstance(v, dict):
            return {str(k): plain(x) for k, x in v.items()}
        if isinstance(v, (list, tuple)):
            return [plain(x) for x in v]
        if isinstance(v, np.ndarray):
            return plain(v.tolist())
        if isinstance(v, (np.floating, np.integer, np.bool_)):
            return v.item()
        return v

    path = results_path(stage, out_dir)
    path.write_text(json.dumps(plain(results), indent=2) + "\n")
    return path
