"""Tests of hallnb.kernels.poly: the polynomial features of the field model and the calibration."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from hallnb.kernels.poly import poly_features


@pytest.mark.parametrize(("k", "degree"), [(1, 0), (1, 3), (3, 3), (6, 2), (9, 2), (12, 1)])
def test_poly_features_are_every_monomial_in_order(rng, k, degree):
    X = rng.normal(size=(7, k))
    Phi = poly_features(X, degree)
    # independent construction: each monomial as a power product x^alpha, term by term
    expected = []
    for d in range(degree + 1):
        for idx in itertools.combinations_with_replacement(range(k), d):
            alpha = np.bincount(np.array(idx, dtype=int), minlength=k)
            expected.append(np.prod(X**alpha, axis=1))
    assert Phi.shape == (7, math.comb(k + degree, degree))
    np.testing.assert_allclose(Phi, np.column_stack(expected), rtol=1e-13, atol=0)
    np.testing.assert_array_equal(Phi[:, 0], 1.0)


def test_poly_features_of_known_values():
    X = np.array([[2.0, 3.0]])
    # 1, x, y, x^2, xy, y^2, x^3, x^2 y, x y^2, y^3
    assert poly_features(X, 3).tolist() == [[1, 2, 3, 4, 6, 9, 8, 12, 18, 27]]
