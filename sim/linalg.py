"""Allocation-free small dense linear algebra for the compiled hot loop."""

from __future__ import annotations

import numpy as np
from sim.jit import inlined


@inlined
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


@inlined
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


@inlined
def lu_factor(A, LU, piv, n):
    """LU factorisation with partial pivoting of the leading ``n x n`` block of ``A``.

    Writes the factors into ``LU`` and the row permutation into ``piv`` (int64, (n,)).
    Returns the smallest absolute pivot (0 for a singular matrix).
    """
    for i in range(n):
        piv[i] = i
        for j in range(n):
            LU[i, j] = A[i, j]
    smallest = np.inf
    for k in range(n):
        p = k
        big = abs(LU[k, k])
        for i in range(k + 1, n):
            if abs(LU[i, k]) > big:
                big = abs(LU[i, k])
                p = i
        if big < smallest:
            smallest = big
        if big == 0.0:
            return 0.0
        if p != k:
            for j in range(n):
                t = LU[k, j]
                LU[k, j] = LU[p, j]
                LU[p, j] = t
            t2 = piv[k]
            piv[k] = piv[p]
            piv[p] = t2
        for i in range(k + 1, n):
            LU[i, k] /= LU[k, k]
            f = LU[i, k]
            for j in range(k + 1, n):
                LU[i, j] -= f * LU[k, j]
    return smallest


@inlined
def lu_solve(LU, piv, b, x, n):
    """Solve ``A x = b`` from :func:`lu_factor`'s output (``x`` must not alias ``b``)."""
    for i in range(n):
        s = b[piv[i]]
        for k in range(i):
            s -= LU[i, k] * x[k]
        x[i] = s
    for i in range(n - 1, -1, -1):
        s = x[i]
        for k in range(i + 1, n):
            s -= LU[i, k] * x[k]
        x[i] = s / LU[i, i]

