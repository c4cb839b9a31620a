"""Allocation-free small dense linear algebra for the compiled hot loop."""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True, inline="always")
def cholesky(A, L, n):
    """Lower Cholesky factor ``L`` of the SPD leading ``n x n`` block of ``A``.

    Returns ``False`` if a pivot is not positive (A not positive definite).
    """
    for j in range(n):
        s = A[j, j]
        for k in range(j):
            s -= L[j, k] * L[j, k]
        if not (s > 0.0):
            return False
        d = np.sqrt(s)
        L[j, j] = d
        for i in range(j + 1, n):
            t = A[i, j]
            for k in range(j):
                t -= L[i, k] * L[j, k]
            L[i, j] = t / d
        for i in range(j):
            L[i, j] = 0.0
    return True


@njit(cache=True, inline="always")
def cholesky_solve(L, b, x, n):
    """Solve ``L L^T x = b`` in place of ``x`` (``x`` may alias ``b``)."""
    for i in range(n):
        s = b[i]
        for k in range(i):
            s -= L[i, k] * x[k]
        x[i] = s / L[i, i]
    for i in range(n - 1, -1, -1):
        s = x[i]
        for k in range(i + 1, n):
            s -= L[k, i] * x[k]
        x[i] = s / L[i, i]
