"""The time-ordered split of a recording, and what the training rule leaves out of it.

The first 70% of the frames train, the next 15% validate, the last 15% test, so no test
frame sits between training frames (Sec. III-A: 70% training, 30% validation and test).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from hallnb.errors import InputError


def frame_rows(rows: object, n: int, name: str) -> np.ndarray:
    """``rows`` as ``(n,)`` booleans, one per frame.

    Parameters
    ----------
    rows : array_like
        The mask.
    n : int
        Frames.
    name : str
        The argument, named in errors.

    Returns
    -------
    (n,) bool array

    Raises
    ------
    InputError
        Any other shape or dtype.
    """
    r = np.asarray(rows)
    if r.shape != (n,) or r.dtype != bool:
        raise InputError(
            f"{name}: expected ({n},) booleans like the frames, got {r.dtype} of shape {r.shape}"
        )
    return r


@dataclass(frozen=True)
class TimeSplit:
    """Index ranges of a time-ordered split: ``train`` < ``val`` < ``test`` in time.

    Parameters
    ----------
    train, val, test : slice
        Frames of each block, along the frame axis.
    n : int
        Number of frames split.
    """

    train: slice
    val: slice
    test: slice
    n: int

    def sizes(self) -> tuple[int, int, int]:
        """Number of frames of train, validation and test.

        Returns
        -------
        tuple of 3 ints
        """
        a, b, c = (len(range(*s.indices(self.n))) for s in (self.train, self.val, self.test))
        return a, b, c


def time_ordered_split(
    n: int, fractions: Sequence[float] = (0.7, 0.15, 0.15), gap: int = 0
) -> TimeSplit:
    """Split ``n`` time-ordered frames into consecutive train / validation / test blocks.

    Parameters
    ----------
    n : int
        Number of frames, in time order.
    fractions : three floats
        Shares of train, validation and test (normalised to sum 1). Default 70/15/15,
        the paper's 70% training and 30% validation and test (Sec. III-A).
    gap : int
        Frames dropped between blocks so that neighbours in time (strongly correlated at
        90 Hz) do not straddle a boundary. Default 0.

    Returns
    -------
    TimeSplit
        Slices into the frame axis; never shuffled, so every test frame comes after
        every training frame.
    """
    fr = np.asarray(fractions, dtype=float)
    if fr.shape != (3,) or np.any(fr < 0) or not np.isfinite(fr).all() or fr.sum() <= 0:
        raise InputError(f"fractions: expected three shares >= 0, got {list(fractions)}")
    if fr[0] <= 0 or fr[1] <= 0:
        raise InputError(f"fractions: training and validation shares must be > 0, got {fr}")
    gap = int(gap)
    if gap < 0:
        raise InputError(f"gap: expected >= 0 frames, got {gap}")
    fr = fr / fr.sum()
    usable = int(n) - 2 * gap
    n_train = round(fr[0] * usable)
    n_val = round(fr[1] * usable)
    n_test = usable - n_train - n_val
    if n_train < 2 or n_val < 1 or n_test < (1 if fr[2] > 0 else 0):
        raise InputError(f"time_ordered_split: {n} frames are too few for fractions {fr}")
    a = n_train
    b = a + gap + n_val
    return TimeSplit(slice(0, a), slice(a + gap, b), slice(b + gap, int(n)), int(n))


def training_row_counts(train_rows: Any, split: Any) -> dict[str, int]:
    """What the training rule leaves out of a time-ordered split.

    Parameters
    ----------
    train_rows : (n,) bool
        The rows whose label may train (``label_ok``), in the split's order.
    split : hallnb.learn._split.TimeSplit
        The split of all ``n`` rows.

    Returns
    -------
    dict
        ``valid`` (n), ``trained`` (rows of the training and validation blocks that
        train), ``left_out_flagged``, ``test_block`` and ``test_block_flagged``.
    """
    rows = np.asarray(train_rows, dtype=bool)
    fit = np.r_[rows[split.train], rows[split.val]]
    test = rows[split.test]
    return {
        "valid": int(split.n),
        "trained": int(fit.sum()),
        "left_out_flagged": int((~fit).sum()),
        "test_block": int(test.size),
        "test_block_flagged": int((~test).sum()),
    }


def training_rows_text(counts: dict[str, int]) -> str:
    """One line saying how many rows :func:`training_row_counts` left out, and why.

    Parameters
    ----------
    counts : dict
        :func:`training_row_counts`.

    Returns
    -------
    str
    """
    fit = counts["trained"] + counts["left_out_flagged"]
    return (
        f"{counts['trained']} of {fit} training/validation rows train; "
        f"{counts['left_out_flagged']} of {counts['valid']} valid rows left out "
        f"(flagged labels); the test block keeps its {counts['test_block']} rows "
        f"({counts['test_block_flagged']} flagged)"
    )
