"""The pipeline notebooks of a folder and what their ``parameters`` cells declare.

A notebook receives only the parameters it declares (:func:`select_parameters`), so a new
notebook never breaks the pipeline by not knowing a name (docs/reproduce.md).
"""

from __future__ import annotations

import ast
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import nbformat

import hallnb
from hallnb.errors import InputError

#: File names of pipeline notebooks: two digits, an underscore, a lower-case name.
NOTEBOOK_NAME = re.compile(r"^(?P<number>\d{2})_(?P<name>[a-z0-9][a-z0-9_]*)\.ipynb$")


@dataclass(frozen=True)
class Notebook:
    """A pipeline notebook and what its ``parameters`` cell declares.

    Attributes
    ----------
    path : Path
        The source notebook.
    number : str
        Its two-digit number, ``"01"``.
    stem : str
        Its file name without ``.ipynb``, ``"01_layout_design"``; also its stage name in
        :func:`hallnb.face.outputs.record_results`.
    parameters : dict
        ``name -> {"name", "inferred_type_name", "default", "help"}`` as papermill
        infers them (defaults are source text).
    seeded : bool
        Whether ``--seeds`` reruns it per seed: notebook metadata ``hallnb.seeded`` if
        set, else whether it declares ``data_dir``.
    own_data : bool
        Whether it runs with ``--data`` (notebook metadata ``hallnb.own_data``, default
        true); one that runs on the simulator only is left out of such a run.
    """

    path: Path
    number: str
    stem: str
    parameters: dict[str, dict[str, Any]]
    seeded: bool
    own_data: bool = True


def parameters_cell(nb: Any) -> int | None:
    """Index of the first cell tagged ``parameters``, or ``None``."""
    for i, cell in enumerate(nb.cells):
        if "parameters" in cell.get("metadata", {}).get("tags", []):
            return i
    return None


def parse_parameters(source: str, where: str = "parameters cell") -> dict[str, dict[str, Any]]:
    """Parameters assigned at the top level of a ``parameters`` cell's source.

    ``name: annotation = default  # help`` and ``name = default  # help`` (any Python
    annotation, defaults over several lines, ``=`` in comments) give
    ``name -> {"name", "inferred_type_name", "default", "help"}`` like papermill's
    inspection, whose parser misses annotations such as ``str | None``.
    """
    try:
        tree = ast.parse(source)
    except SyntaxError as exc:
        raise InputError(f"{where}: not valid Python (line {exc.lineno}: {exc.msg})") from exc
    lines = source.splitlines()
    out: dict[str, dict[str, Any]] = {}
    for node in tree.body:
        if isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name) and node.value:
            name, annotation, value = node.target.id, ast.unparse(node.annotation), node.value
        elif (
            isinstance(node, ast.Assign)
            and len(node.targets) == 1
            and isinstance(node.targets[0], ast.Name)
        ):
            name, annotation, value = node.targets[0].id, "None", node.value
        else:
            continue
        last = lines[node.end_lineno - 1]
        comment = last[node.end_col_offset :].strip()
        out[name] = {
            "name": name,
            "inferred_type_name": annotation,
            "default": ast.get_source_segment(source, value),
            "help": comment[1:].strip() if comment.startswith("#") else "",
        }
    return out


def _read(path: str | Path) -> Any:
    try:
        return nbformat.read(str(path), as_version=4)
    except Exception as exc:  # nbformat / json errors: say which file
        raise InputError(f"{path}: not a readable notebook ({type(exc).__name__}: {exc})") from exc


def find_notebooks(notebooks_dir: str | Path, only: Sequence[str] | None = None) -> list[Notebook]:
    """The pipeline notebooks of a folder, in the order of their numbers.

    Parameters
    ----------
    notebooks_dir : folder holding ``NN_name.ipynb`` files; other files are ignored.
    only : numbers (``"01"``) or stems (``"01_layout_design"``) to keep; ``None`` keeps all.
    """
    folder = Path(notebooks_dir)
    if not folder.is_dir():
        raise InputError(f"notebooks folder {folder}: expected a directory, it does not exist")
    paths = sorted(p for p in folder.glob("*.ipynb") if NOTEBOOK_NAME.match(p.name))
    numbers = [p.name[:2] for p in paths]
    dup = sorted({n for n in numbers if numbers.count(n) > 1})
    if dup:
        raise InputError(f"notebooks folder {folder}: two notebooks share the number(s) {dup}")
    if only:
        wanted = {str(w).removesuffix(".ipynb") for w in only}
        kept = [p for p in paths if p.name[:2] in wanted or p.stem in wanted]
        unknown = wanted - {p.name[:2] for p in kept} - {p.stem for p in kept}
        if unknown:
            raise InputError(
                f"--only {sorted(unknown)}: no such notebook in {folder}; "
                f"there are {[p.stem for p in paths]}"
            )
        paths = kept
    out = []
    for p in paths:
        nb = _read(p)
        i = parameters_cell(nb)
        params: dict[str, dict[str, Any]] = {}
        if i is not None:
            params = parse_parameters(nb.cells[i].source, f"{p}, cell {i + 1} (parameters)")
        meta = nb.metadata.get("hallnb", {})
        seeded = bool(meta.get("seeded", "data_dir" in params))
        out.append(
            Notebook(p, p.name[:2], p.stem, params, seeded, bool(meta.get("own_data", True)))
        )
    return out


def select_parameters(declared: Mapping[str, Any], offered: Mapping[str, Any]) -> dict[str, Any]:
    """The offered parameters that a notebook declares, in the offered order.

    >>> select_parameters({"seed": {}, "out_dir": {}}, {"out_dir": "o", "quick": True, "seed": 1})
    {'out_dir': 'o', 'seed': 1}
    """
    return {k: v for k, v in offered.items() if k in declared}


def parse_param(text: str) -> tuple[str, Any]:
    """Parse ``NAME=VALUE`` from the command line; VALUE is a Python literal or a string."""
    name, sep, value = text.partition("=")
    name = name.strip()
    if not sep or not name.isidentifier():
        raise InputError(f"--param {text!r}: expected NAME=VALUE, e.g. segments=3")
    try:
        return name, ast.literal_eval(value.strip())
    except (ValueError, SyntaxError):
        return name, value.strip()


def default_notebooks_dir() -> Path:
    """``notebooks/`` of the checkout holding this package, else of the current directory's."""
    candidates = [Path(hallnb.__file__).resolve().parents[1]]
    here = Path.cwd().resolve()
    candidates += [here, *here.parents]
    for root in candidates:
        if (root / "notebooks").is_dir():
            return root / "notebooks"
    raise InputError(
        "no notebooks/ folder found beside the hallnb package or above the current "
        f"directory ({here}); pass --notebooks DIR"
    )
