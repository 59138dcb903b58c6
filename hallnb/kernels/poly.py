"""Polynomial features shared by the ground truth's field model and the calibration."""

from __future__ import annotations

import numpy as np


def poly_features(X: np.ndarray, degree: int) -> np.ndarray:
    """All monomials of the columns of ``X (n, k)`` up to ``degree``, the constant first.

    Parameters
    ----------
    X : (n, k) array
        Features (standardised by the caller).
    degree : int
        Largest total degree (0: the constant alone).

    Returns
    -------
    (n, C(k + degree, degree)) array
        The constant, then the monomials of degree 1, 2, ... in the order of
        ``itertools.combinations_with_replacement(range(k), d)``; each monomial is the
        product of its factors taken left to right.
    """
    cols = [np.ones(len(X))]
    prev = [(np.ones(len(X)), 0)]
    for _ in range(degree):
        nxt = []
        for base, start in prev:
            for j in range(start, X.shape[1]):
                nxt.append((base * X[:, j], j))
        cols.extend(c for c, _ in nxt)
        prev = nxt
    return np.column_stack(cols)
