"""Column cross and dot products against NumPy's row-wise ones."""

from __future__ import annotations

import numpy as np

from reefmap.geometry.columns import cross_columns, dot_columns


def test_column_products_are_numpys_row_products():
    rng = np.random.default_rng(0)
    a, b = rng.normal(size=(50, 3)), rng.normal(size=(50, 3))
    np.testing.assert_allclose(cross_columns(a.T, b.T).T, np.cross(a, b), atol=1e-15)
    np.testing.assert_allclose(dot_columns(a.T, b.T), np.einsum("ij,ij->i", a, b), atol=1e-14)


def test_a_single_column_broadcasts_over_the_others():
    rng = np.random.default_rng(1)
    a, b = rng.normal(size=3), rng.normal(size=(20, 3))
    np.testing.assert_allclose(cross_columns(a.reshape(3, 1), b.T).T, np.cross(a, b), atol=1e-15)
    np.testing.assert_allclose(dot_columns(a.reshape(3, 1), b.T), b @ a, atol=1e-14)
