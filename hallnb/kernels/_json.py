"""The field checks of ``manipulator.json`` (docs/data.md): each value in its JSON type and
range, messages that show what the file says; and the limits the file's values must keep.
"""

from __future__ import annotations

import difflib
import json
from typing import Any

import numpy as np

from hallnb.errors import InputError

#: Segment lengths ``manipulator.json`` accepts (m): a millimetre to ten metres.
LENGTH_RANGE_M = (1e-3, 10.0)
#: Largest offset ``manipulator.json`` accepts (m): a marker's distance from its
#: cross-section's centre, a rigid body's pivot from its rod frame, a magnet's size or
#: distance from its sensor.
MAX_OFFSET_M = 1.0
#: Largest ``max_strain_rad_per_m`` accepted (rad/m): a bending radius of 1 mm.
MAX_STRAIN_LIMIT = 1000.0
#: Largest magnet polarization accepted (T); no permanent magnet reaches 1.6 T.
MAX_POLARIZATION_T = 3.0


def _show(value: object) -> str:
    """A JSON value as the file spells it (``true``, ``"0.08"``, ``[1]``), shortened."""
    try:
        text = json.dumps(value)
    except (TypeError, ValueError):
        text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


def _json_number(
    value: object, where: str, what: str, minimum: float | None = None, strict: bool = False
) -> float:
    """A finite JSON number (``true`` and ``false`` are not numbers), at least ``minimum``
    (above it with ``strict``); ``what`` says what was expected."""
    ok = isinstance(value, (int, float)) and not isinstance(value, bool)
    v = float("nan")
    if ok and isinstance(value, (int, float)):
        try:
            v = float(value)
        except OverflowError:  # an integer with hundreds of digits
            v = float("inf")
    if ok and np.isfinite(v) and minimum is not None:
        ok = v > minimum if strict else v >= minimum
    if not ok or not np.isfinite(v):
        raise InputError(f"{where}: expected {what}, got {_show(value)}")
    return v


def _json_triples(rows: list, field: str, row_what: str, item_what: str) -> list[tuple]:
    """Rows of 3 numbers from JSON, each row and number checked and named in the error."""
    out = []
    for i, row in enumerate(rows):
        if not isinstance(row, list) or len(row) != 3:
            raise InputError(f"{field}[{i}]: expected {row_what}, got {_show(row)}")
        out.append(
            tuple(_json_number(v, f"{field}[{i}][{j}]", item_what) for j, v in enumerate(row))
        )
    return out


def _json_list(value: object, where: str, what: str) -> list:
    """A JSON list; ``what`` names its elements (plural)."""
    if not isinstance(value, list):
        raise InputError(f"{where}: expected a list of {what}, got {_show(value)}")
    return value


def _json_numbers(
    value: object, where: str, each: str, plural: str, minimum: float, strict: bool = False
) -> tuple[float, ...]:
    """A non-empty JSON list of numbers (see :func:`_json_number`); ``each`` describes one
    element, ``plural`` the list's elements."""
    items = _json_list(value, where, plural)
    if not items:
        raise InputError(f"{where}: expected a non-empty list of {plural}, got []")
    return tuple(
        _json_number(v, f"{where}[{i}]", each, minimum, strict) for i, v in enumerate(items)
    )


def _refuse_unknown_keys(d: dict, known: tuple[str, ...] | list[str], where: str) -> None:
    """An :class:`InputError` for every key of ``d`` not in ``known``, with the nearest
    known key where one is close (a typo such as ``max_strain_rad_per_meter``)."""
    extra = sorted(str(k) for k in set(d) - set(known))
    if not extra:
        return
    hints = []
    for k in extra:
        near = difflib.get_close_matches(k, list(known), n=1, cutoff=0.6)
        if near:
            hints.append(f"did you mean {near[0]!r} for {k!r}?")
    hint = f" ({' '.join(hints)})" if hints else ""
    raise InputError(f"{where}unknown key(s) {extra}{hint}; expected {', '.join(known)}")


def _json_object(d: object, where: str, what: str, keys: tuple[str, ...], required: int) -> dict:
    """A JSON object (``what`` says what was expected) with the first ``required`` of
    ``keys`` and no key outside them."""
    if not isinstance(d, dict):
        raise InputError(f"{where}: expected {what}, got {_show(d)}")
    for key in keys[:required]:
        if key not in d:
            raise InputError(f"{where}: missing key {key!r}")
    _refuse_unknown_keys(d, keys, f"{where}: ")
    return d


def _within(value: float, where: str, what: str, lo: float, hi: float) -> float:
    """``value`` if in ``[lo, hi]``, else an :class:`InputError` naming ``where``."""
    if not lo <= value <= hi:
        raise InputError(f"{where}: expected {what}, got {value:g}")
    return value


def _offset_norm(p: tuple[float, ...], where: str, what: str) -> None:
    """An :class:`InputError` when the vector ``p`` (m) is longer than
    :data:`MAX_OFFSET_M`."""
    n = float(np.max(np.abs(p)))  # no overflow on 1e300
    n = n if n > MAX_OFFSET_M else float(np.linalg.norm(p))
    if n > MAX_OFFSET_M:
        raise InputError(
            f"{where}: expected {what} within {MAX_OFFSET_M:g} m, got {_show(list(p))} "
            f"({n:.3g} m away)"
        )


def _json_str(d: dict, key: str, where: str, default: str | None, nullable: bool = False) -> Any:
    """``d[key]`` (``default`` when absent), a JSON string, or with ``nullable`` also null."""
    value = d.get(key, default)
    if isinstance(value, str) or (nullable and value is None):
        return value
    what = "a string or null" if nullable else "a string"
    raise InputError(f"{where}{key}: expected {what}, got {_show(value)}")
