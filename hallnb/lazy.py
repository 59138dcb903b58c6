"""A package's public names imported on first use (PEP 562).

A stage's ``__init__`` lists its names; with :func:`lazy_attributes` importing one module of
the stage (the MLX90393's constants, say) does not import every other one (the design
study's pandas, the network's torch), and ``hallnb`` commands start fast.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable, Mapping
from typing import Any


def lazy_attributes(package: str, home: Mapping[str, str]) -> Callable[[str], Any]:
    """The module ``__getattr__`` of ``package`` that imports each name from its module.

    Parameters
    ----------
    package : str
        The package's ``__name__``.
    home : mapping of str to str
        Each public name and the module it lives in, relative to ``package`` (``".design"``).

    Returns
    -------
    callable
        ``__getattr__(name)``; an unknown name raises :class:`AttributeError` as Python does.
    """

    def __getattr__(name: str) -> Any:
        if name not in home:
            raise AttributeError(f"module {package!r} has no attribute {name!r}")
        return getattr(importlib.import_module(home[name], package), name)

    return __getattr__
