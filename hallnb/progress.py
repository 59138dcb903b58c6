"""Is a person watching? Progress bars and widgets in a live notebook, text everywhere else.

When is a session interactive? :func:`is_interactive` applies these rules in order:

1. ``HALLNB_INTERACTIVE`` set to ``1/true/yes/on`` or ``0/false/no/off`` decides
   (``hallnb reproduce`` and the test suite set it to ``0``);
2. ``PAPERMILL_EXECUTION`` set (to anything but ``0`` or empty): not interactive;
3. not inside an IPython *kernel* (a plain script, a terminal IPython): not interactive;
4. the kernel was started by a batch executor (its parent process runs papermill,
   pytest/nbmake, ``jupyter nbconvert`` or ``jupyter execute``; checked on Linux
   through ``/proc``; or ``PYTEST_XDIST_WORKER`` is set: a pytest-xdist worker, whose
   command line names none of them): not interactive;
5. otherwise (JupyterLab, Notebook, VS Code, Voila): interactive.

Progress bars follow the same switch (:func:`progress`): a widget bar in a live
notebook, a text bar everywhere else. ``tqdm.auto`` would build a widget in any kernel,
papermill's and nbmake's included, so nothing else in the package imports it.
"""

from __future__ import annotations

import itertools
import os
import sys
from pathlib import Path
from typing import Any

__all__ = ["is_interactive", "progress"]

_TRUE = {"1", "true", "yes", "on"}
_FALSE = {"0", "false", "no", "off"}
_BATCH = {
    "papermill",
    "pytest",
    "py.test",
    "nbmake",
    "nbconvert",
    "nbclient",
    "jupyter-nbconvert",
    "jupyter-execute",
}


def _parent_argv() -> list[str]:
    try:
        raw = Path(f"/proc/{os.getppid()}/cmdline").read_bytes()
    except OSError:
        return []
    return [a for a in raw.decode(errors="replace").split("\0") if a]


def _is_batch_argv(argv: list[str]) -> bool:
    names = [os.path.basename(a).removesuffix(".py").removesuffix("-script") for a in argv]
    if any(n in _BATCH for n in names):
        return True
    return any(a == "jupyter" and b == "execute" for a, b in itertools.pairwise(names))


def is_interactive() -> bool:
    """Whether widgets would reach a person: a live kernel with a frontend.

    Returns
    -------
    bool
        The rules of the module docstring, in order.
    """
    forced = os.environ.get("HALLNB_INTERACTIVE", "").strip().lower()
    if forced in _TRUE:
        return True
    if forced in _FALSE:
        return False
    if os.environ.get("PAPERMILL_EXECUTION", "0").strip() not in ("", "0"):
        return False
    ipython = sys.modules.get("IPython")
    shell = ipython.get_ipython() if ipython is not None else None
    if shell is None or getattr(shell, "kernel", None) is None:
        return False
    if os.environ.get("PYTEST_XDIST_WORKER"):
        return False
    return not _is_batch_argv(_parent_argv())


def progress(iterable: Any = None, **kwargs: Any) -> Any:
    """A tqdm progress bar: the notebook widget when :func:`is_interactive`, else text.

    Under papermill and nbmake the text bar goes to the cell's stderr, no widget is built.

    Parameters
    ----------
    iterable : iterable, optional
        What to iterate over (none: a bar updated by hand).
    **kwargs
        tqdm's arguments (``desc``, ``total``, ``unit``, ``leave``, ``disable`` ...).

    Returns
    -------
    tqdm.tqdm
        The bar, an iterable over ``iterable``.
    """
    if is_interactive():
        try:
            from tqdm.notebook import tqdm
        except ImportError:  # pragma: no cover - ipywidgets is a dependency
            from tqdm import tqdm
    else:
        from tqdm import tqdm
    return tqdm(iterable, **kwargs)
