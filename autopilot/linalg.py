"""Small dense linear algebra for the compiled inner loops (numba)."""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True)
def solve_small(K, rhs, rel_pivot_tol):
    """Solve K x = rhs by Gaussian elimination with partial pivoting.

    Returns (x, True), or (partial x, False) when a pivot falls below ``rel_pivot_tol`` times
    the largest entry of K: the system is singular to that tolerance and x means nothing.
    Cheaper than LAPACK for the 4-16 unknowns of a control law or an allocator.
    """
    n = rhs.shape[0]
    M = K.copy()
    x = rhs.copy()
    big = 0.0
    for i in range(n):
        for j in range(n):
            big = max(big, abs(M[i, j]))
    if big == 0.0:
        return x, False
    for col in range(n):
        piv = col
        for r in range(col + 1, n):
            if abs(M[r, col]) > abs(M[piv, col]):
                piv = r
        if abs(M[piv, col]) < rel_pivot_tol * big:
            return x, False
        if piv != col:
            for j in range(n):
                M[col, j], M[piv, j] = M[piv, j], M[col, j]
            x[col], x[piv] = x[piv], x[col]
        for r in range(col + 1, n):
            factor = M[r, col] / M[col, col]
            if factor != 0.0:
                for j in range(col, n):
                    M[r, j] -= factor * M[col, j]
                x[r] -= factor * x[col]
    for col in range(n - 1, -1, -1):
        acc = x[col]
        for j in range(col + 1, n):
            acc -= M[col, j] * x[j]
        x[col] = acc / M[col, col]
    return x, True


@njit(cache=True)
def all_finite(a):
    """No NaN and no infinity in ``a`` (any shape): a check for every control period, where
    numpy's ``isfinite(a).all()`` or a sum cost several µs each."""
    for v in a.ravel():
        if not np.isfinite(v):
            return False
    return True
