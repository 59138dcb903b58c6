"""Input checks used once, at the public boundary of each module.

Messages follow one pattern: ``expected <what>, got <what came>``.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from hallnb.errors import InputError


def as_batch(
    x: object,
    trailing: Sequence[int | None],
    name: str,
    *,
    finite: bool = True,
    dtype: type = np.float64,
) -> np.ndarray:
    """Convert ``x`` to a float array whose trailing axes are ``trailing``.

    Parameters
    ----------
    x : array_like
        The argument.
    trailing : sequence of int or None
        Sizes of the last axes; ``None`` accepts any size on that axis.
    name : str
        What ``x`` is, named in error messages (``"twist"``).
    finite : bool
        Refuse NaN and infinite values.
    dtype : type
        The array's dtype.

    Returns
    -------
    (..., *trailing) array
        ``x`` as an array (no copy where it already is one of ``dtype``).

    Raises
    ------
    InputError
        Naming ``name`` when the shape is wrong, the values are not numbers, or (with
        ``finite``) any value is NaN or infinite.
    """
    try:
        arr: np.ndarray = np.asarray(x, dtype=dtype)
    except (TypeError, ValueError) as exc:
        raise InputError(f"{name}: expected an array of numbers, got {type(x).__name__}") from exc
    k = len(trailing)
    ok = arr.ndim >= k and all(
        want is None or got == want for got, want in zip(arr.shape[arr.ndim - k :], trailing)
    )
    if not ok:
        want = ", ".join(["..."] + ["?" if s is None else str(s) for s in trailing])
        raise InputError(f"{name}: expected shape ({want}), got {tuple(arr.shape)}")
    if finite and not np.all(np.isfinite(arr)):
        bad = int(np.size(arr) - np.count_nonzero(np.isfinite(arr)))
        raise InputError(f"{name}: expected finite values, got {bad} NaN or infinite entries")
    return arr


def positive_lengths(lengths: object, name: str = "lengths") -> tuple[float, ...]:
    """Validate a sequence of strictly positive, finite segment lengths.

    Parameters
    ----------
    lengths : float or sequence of float
        Segment lengths (m).
    name : str
        What they are, named in error messages.

    Returns
    -------
    tuple of float
        The lengths (m).

    Raises
    ------
    InputError
        For an empty or multi-dimensional sequence, or a length that is not positive
        and finite.
    """
    arr = np.atleast_1d(np.asarray(lengths, dtype=float))
    if arr.ndim != 1 or arr.size == 0:
        raise InputError(f"{name}: expected a non-empty 1-D sequence, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)) or np.any(arr <= 0):
        raise InputError(f"{name}: expected positive finite lengths in metres, got {arr.tolist()}")
    return tuple(float(v) for v in arr)


def point_offsets(p_local: object, n: int) -> np.ndarray:
    """Validate the offsets ``p_i,l`` (eq. (7)) of ``n`` points in their cross-sections.

    Parameters
    ----------
    p_local : (n, 3) array_like
        Position of each point in its cross-section's frame (m).
    n : int
        Number of points (their arc lengths).

    Returns
    -------
    (n, 3) array

    Raises
    ------
    InputError
        For another shape or non-finite values.
    """
    p = as_batch(p_local, (3,), "p_local (m)")
    if p.shape != (n, 3):
        raise InputError(f"p_local (m): expected shape ({n}, 3), got {p.shape}")
    return p
