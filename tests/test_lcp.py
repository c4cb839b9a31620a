"""Tests of :mod:`sim.lcp`: ``w = A z + b, 0 <= z ⟂ w >= 0`` [MB08, eq. (2)-(3)].

* known answers (textbook and hand-verified) through every solver,
* 10 000 random P-matrix problems per size m = 1, 2, 3, 4, 10 (SPD, SPD with cond(A) up to
  1e8, non-symmetric positive definite, non-symmetric P-matrices that are not positive
  definite; b with zero entries and manufactured doubly-degenerate solutions): residual
  <= 1e-10 and agreement with the brute-force oracle and with the manufactured solution,
* failures (no solution, iteration limit) and bad input.

The random problems are solved in a compiled loop. That loop is deliberately *not*
``cache=True``: numba's cache does not notice edits of a function defined in another file
(here the kernels of ``sim/lcp.py``), so a cached loop could keep testing stale kernels.
"""

from __future__ import annotations

import functools

import numpy as np
import pytest
from numba import njit

from sim.errors import LCPError, NonFiniteError, ShapeError
from sim.lcp import (
    METHODS,
    SMALL_MAX,
    SMALL_SCRATCH,
    STATUS_MAX_ITER,
    STATUS_NO_SOLUTION,
    STATUS_OK,
    LCPSolution,
    _enumerate_best,
    complementarity_residual,
    enumerate_lcp,
    lcp_lemke,
    lcp_murty,
    lcp_residual,
    lcp_small,
    lemke_tableau_shape,
    murty_scratch_size,
    solve_lcp,
)

EPS = np.finfo(np.float64).eps
TOL = 1e-10                       # required relative complementarity residual
N_RANDOM = 10_000                 # random problems per size
N_ORACLE_LARGE = 500              # problems compared with the 2**10-set oracle at m = 10
SIZES = (1, 2, 3, 4, 10)

# ----------------------------------------------------------------------------------------
# Known answers
# ----------------------------------------------------------------------------------------

KNOWN = [
    # Murty (1988), "Linear Complementarity, Linear and Nonlinear Programming", p. 2 (the
    # problem Siconos' numerics tests run through all their solvers). Both constraints
    # active: A z = -b gives z = (4/3, 7/3): 2*4/3 + 7/3 = 5 and 4/3 + 2*7/3 = 6.
    pytest.param([[2.0, 1.0], [1.0, 2.0]], [-5.0, -6.0],
                 [4.0 / 3.0, 7.0 / 3.0], [0.0, 0.0], id="murty88-p2"),
    # Degenerate (z_2 = w_2 = 0): with J = {1}, z_1 = 2/2 = 1 and w_2 = 1*1 - 1 = 0.
    pytest.param([[2.0, 1.0], [1.0, 2.0]], [-2.0, -1.0],
                 [1.0, 0.0], [0.0, 0.0], id="degenerate-2x2"),
    # Mixed active set, SPD tridiagonal: J = {1, 3}: z_1 = 1/2, z_3 = 3/2 (the 2x2 system
    # decouples), w_2 = z_1 + z_3 + 1 = 3 > 0.
    pytest.param([[2.0, 1.0, 0.0], [1.0, 2.0, 1.0], [0.0, 1.0, 2.0]], [-1.0, 1.0, -3.0],
                 [0.5, 0.0, 1.5], [0.0, 3.0, 0.0], id="tridiagonal-3x3"),
    # Non-symmetric P-matrix (principal minors 1, 1, 1, 1, 1, 1, 9), not positive
    # definite: z = 1/3 (1, 1, 1) solves A z = 1 (1/3 + 2/3 = 1 in every row), w = 0.
    pytest.param([[1.0, 2.0, 0.0], [0.0, 1.0, 2.0], [2.0, 0.0, 1.0]], [-1.0, -1.0, -1.0],
                 [1 / 3, 1 / 3, 1 / 3], [0.0, 0.0, 0.0], id="cyclic-P-3x3"),
    # b = 0: z = 0 (every index doubly degenerate).
    pytest.param([[4.0, 1.0, 0.0, 0.0], [1.0, 4.0, 1.0, 0.0], [0.0, 1.0, 4.0, 1.0],
                  [0.0, 0.0, 1.0, 4.0]], [0.0, 0.0, 0.0, 0.0],
                 [0.0] * 4, [0.0] * 4, id="b-zero-4x4"),
    # b >= 0 with zeros: z = 0, w = b.
    pytest.param([[1.0]], [0.0], [0.0], [0.0], id="b-zero-1x1"),
    # A = I decouples: z_i = max(-b_i, 0), w_i = max(b_i, 0).
    pytest.param(np.eye(5), [-1.0, 2.0, -3.0, 0.0, 4.0],
                 [1.0, 0.0, 3.0, 0.0, 0.0], [0.0, 2.0, 0.0, 0.0, 4.0], id="identity-5x5"),
    # One constraint: z = 3 / 2 = 1.5.
    pytest.param([[2.0]], [-3.0], [1.5], [0.0], id="scalar"),
]


def _known_cases():
    for case in KNOWN:
        A, b, z, w = case.values
        for method in METHODS:
            if method == "small" and len(b) > SMALL_MAX:
                continue
            yield pytest.param(A, b, z, w, method, id=f"{case.id}-{method}")


@pytest.mark.parametrize("A, b, z_expected, w_expected, method", list(_known_cases()))
def test_known_answer_every_solver(A, b, z_expected, w_expected, method):
    sol = solve_lcp(A, b, method=method)
    assert isinstance(sol, LCPSolution)
    if method == "auto":
        assert sol.method == ("small" if len(b) <= SMALL_MAX else "lemke")
    else:
        assert sol.method == method
    np.testing.assert_allclose(sol.z, z_expected, rtol=1e-13, atol=1e-14)
    np.testing.assert_allclose(sol.w, w_expected, rtol=1e-13, atol=1e-14)
    assert np.all(sol.z >= 0.0)
    assert sol.residual <= 1e-14
    assert sol.residual == complementarity_residual(A, b, sol.z)


def test_known_answer_oracle():
    for case in KNOWN:
        A, b, z, _ = case.values
        np.testing.assert_allclose(enumerate_lcp(A, b), z, rtol=1e-13, atol=1e-14)


# ----------------------------------------------------------------------------------------
# Random P-matrix problems
# ----------------------------------------------------------------------------------------

KIND_NAMES = ("spd", "spd-ill-conditioned", "nonsymmetric-pd", "permuted-triangular-P")


def _random_orthogonal(rng, n, m):
    Q, R = np.linalg.qr(rng.standard_normal((n, m, m)))
    return Q * np.sign(np.diagonal(R, axis1=1, axis2=2))[:, None, :]


@functools.cache
def random_problems(m: int, n: int = N_RANDOM, seed: int = 20080704):
    """``n`` random P-matrix LCPs of size ``m`` (fixed seed), four kinds of ``A`` in turn.

    Kinds (``kind = k % 4``):
      0. ``B B^T + 1e-3 I`` (SPD),
      1. ``Q diag(logspace(0, -e, m)) Q^T``, ``e ~ U(0, 8)`` and ``e = 8`` for a quarter:
         SPD with ``cond(A)`` up to 1e8,
      2. ``B B^T + 1e-3 I + 2 (C - C^T)``: positive definite, non-symmetric (P-matrix),
      3. ``P L P^T`` with ``L`` lower triangular (positive diagonal, off-diagonal entries
         up to ~3x larger), ``P`` a permutation: a P-matrix (principal minors are products
         of diagonal entries) that is not positive definite in general.
    Every ``A`` is scaled by ``10**U(-3, 3)``. Flavours of ``b`` (``flavour``):
      0. ``N(0, 1) 10**U(-3, 3)``,
      1. the same with ~40 % of the entries set to exactly 0 (degenerate),
      2. manufactured ``b = w* - A z*`` with ``z*, w* >= 0`` complementary and ~30 % of the
         indices doubly degenerate (``z*_i = w*_i = 0``): the solution ``z*`` is known.
    Returns ``A (n, m, m), b (n, m), kind (n,), flavour (n,), z_star (n, m)`` (NaN rows
    where unknown), ``cond (n,)``.
    """
    rng = np.random.default_rng(seed + m)
    kind = np.arange(n) % 4
    B = rng.standard_normal((n, m, m))
    spd = B @ B.transpose(0, 2, 1) + 1e-3 * np.eye(m)
    expo = np.where(rng.random(n) < 0.25, 8.0, rng.uniform(0.0, 8.0, n))
    lam = 10.0 ** (-expo[:, None] * np.linspace(0.0, 1.0, m)[None, :])
    lam = lam[:, rng.permutation(m)]
    Q = _random_orthogonal(rng, n, m)
    ill = (Q * lam[:, None, :]) @ Q.transpose(0, 2, 1)
    ill = 0.5 * (ill + ill.transpose(0, 2, 1))
    C = rng.standard_normal((n, m, m))
    nonsym = spd + 2.0 * (C - C.transpose(0, 2, 1))
    L = np.tril(3.0 * rng.standard_normal((n, m, m)), -1) \
        + np.eye(m) * rng.uniform(0.1, 2.0, (n, 1, m))
    perm = np.argsort(rng.random((n, m)), axis=1)
    tri = np.take_along_axis(np.take_along_axis(L, perm[:, :, None], 1), perm[:, None, :], 2)
    A = np.choose(kind[:, None, None], (spd, ill, nonsym, tri))
    A = A * 10.0 ** rng.uniform(-3.0, 3.0, (n, 1, 1))

    flavour = rng.integers(0, 3, n)
    b = rng.standard_normal((n, m)) * 10.0 ** rng.uniform(-3.0, 3.0, (n, 1))
    b = np.where((flavour == 1)[:, None] & (rng.random((n, m)) < 0.4), 0.0, b)
    active = rng.random((n, m)) < 0.5
    both_zero = rng.random((n, m)) < 0.3
    z_star = np.where(active & ~both_zero, rng.uniform(0.1, 2.0, (n, m)), 0.0)
    w_star = np.where(~active & ~both_zero, rng.uniform(0.1, 2.0, (n, m)), 0.0)
    w_star *= np.abs(A).sum(axis=2).max(axis=1)[:, None]          # same units as A z
    manufactured = (flavour == 2)[:, None]
    b = np.where(manufactured, w_star - np.einsum("kij,kj->ki", A, z_star), b)
    z_star = np.where(manufactured, z_star, np.nan)
    return (np.ascontiguousarray(A), np.ascontiguousarray(b), kind, flavour, z_star,
            np.linalg.cond(A))


@functools.cache
def oracle(m: int):
    """Brute-force solutions of the first problems of :func:`random_problems` ``(m)``."""
    A, b = random_problems(m)[:2]
    n = N_RANDOM if m <= SMALL_MAX else N_ORACLE_LARGE
    return enumerate_lcp(A[:n], b[:n])


SOLVER_IDS = {"small": 0, "murty": 1, "lemke": 2, "small-fallback": 3}


@njit
def _solve_all(solver, A_all, b_all, m, Z, W, status, residual):
    """Solve every problem of the stack with one kernel (work arrays allocated once)."""
    z = np.zeros(m)
    w = np.zeros(m)
    scratch = np.zeros(max(SMALL_SCRATCH, m * m + 4 * m))
    iwork = np.zeros(m, dtype=np.int64)
    tableau = np.zeros((m, 2 * m + 2))
    for k in range(A_all.shape[0]):
        A = A_all[k]
        b = b_all[k]
        if solver == 0:
            st = lcp_small(A, b, m, z, w, scratch)
        elif solver == 1:
            st, _ = lcp_murty(A, b, m, z, w, scratch, iwork, 1 << 20)
        elif solver == 2:
            st, _ = lcp_lemke(A, b, m, z, w, tableau, iwork, 1 << 20)
        else:   # the enumeration fallback of lcp_small, on every problem
            st = _enumerate_best(A, b, m, z, w, scratch, 0, 16, 20)
        status[k] = st
        residual[k] = lcp_residual(A, b, m, z)
        for i in range(m):
            Z[k, i] = z[i]
            W[k, i] = w[i]


def _agreement_tolerance(cond):
    """Forward-error allowance: ``1e3 eps cond(A)`` relative to the size of ``z``.

    A backward-stable solve of the principal system has a forward error ~ ``eps cond``;
    1e3 is a safety factor (the largest ratio observed over several seeds is ~20).
    """
    return 1e3 * EPS * np.maximum(cond, 1.0)


def _z_scale(A, b, z_ref):
    """Natural size of ``z``: ``max(||z_ref||_inf, ||b||_inf / ||A||_inf)``.

    Floored at the smallest normal float: for ``b = 0`` (``z = 0``) any nonzero ``z`` fails.
    """
    return np.maximum.reduce([np.abs(z_ref).max(axis=1),
                              np.abs(b).max(axis=1) / np.abs(A).sum(axis=2).max(axis=1),
                              np.full(len(b), np.finfo(np.float64).tiny)])


def _describe(k, kind, flavour, cond, extra):
    return (f"problem {k}: kind {KIND_NAMES[kind[k]]}, b flavour {flavour[k]}, "
            f"cond {cond[k]:.2e}, {extra}")


RANDOM_CASES = [(m, s) for m in SIZES for s in SOLVER_IDS
                if not (s.startswith("small") and m > SMALL_MAX)]


@pytest.mark.parametrize("m, solver", RANDOM_CASES, ids=[f"m{m}-{s}" for m, s in RANDOM_CASES])
def test_random_p_matrix_problems(m, solver):
    A, b, kind, flavour, z_star, cond = random_problems(m)
    n = A.shape[0]
    assert n == N_RANDOM
    # the suite really contains the hard cases it claims
    assert np.any(b == 0.0)
    assert m == 1 or cond.max() > 0.5e8
    assert np.any(np.nan_to_num(z_star, nan=1.0) == 0.0)
    Z = np.empty((n, m))
    W = np.empty((n, m))
    status = np.empty(n, dtype=np.int64)
    residual = np.empty(n)
    _solve_all(SOLVER_IDS[solver], A, b, m, Z, W, status, residual)

    bad = np.flatnonzero(status != STATUS_OK)
    assert bad.size == 0, f"{bad.size} failures; first: " + _describe(
        bad[0], kind, flavour, cond, f"status {status[bad[0]]}")
    worst = int(np.argmax(residual))
    assert residual[worst] <= TOL, _describe(worst, kind, flavour, cond,
                                             f"residual {residual[worst]:.2e}")
    assert np.all(Z >= 0.0)
    # w is A z + b of the returned z
    Az_b = np.einsum("kij,kj->ki", A, Z) + b
    w_scale = np.maximum(np.abs(b).max(axis=1),
                         np.abs(A).sum(axis=2).max(axis=1) * np.abs(Z).max(axis=1))
    assert np.all(np.abs(W - Az_b).max(axis=1) <= 1e-13 * np.maximum(w_scale, 1e-300))

    # unique solution (P-matrix): agree with the brute-force oracle ...
    z_or = oracle(m)
    n_or = z_or.shape[0]
    d = np.abs(Z[:n_or] - z_or).max(axis=1) / _z_scale(A[:n_or], b[:n_or], z_or)
    ratio = d / _agreement_tolerance(cond[:n_or])
    worst = int(np.argmax(ratio))
    assert ratio[worst] <= 1.0, _describe(worst, kind, flavour, cond,
                                          f"|z - z_oracle| / |z| = {d[worst]:.2e}")
    # ... and with the manufactured solution where it is known
    known = np.flatnonzero(flavour == 2)
    d = np.abs(Z[known] - z_star[known]).max(axis=1) / _z_scale(A[known], b[known],
                                                                 z_star[known])
    ratio = d / _agreement_tolerance(cond[known])
    worst = int(np.argmax(ratio))
    assert ratio[worst] <= 1.0, _describe(known[worst], kind, flavour, cond,
                                          f"|z - z*| / |z*| = {d[worst]:.2e}")


@pytest.mark.parametrize("m", SIZES)
def test_oracle_matches_manufactured_solutions(m):
    A, b, _kind, flavour, z_star, cond = random_problems(m)
    z_or = oracle(m)
    known = np.flatnonzero(flavour[: z_or.shape[0]] == 2)
    d = np.abs(z_or[known] - z_star[known]).max(axis=1) / _z_scale(A[known], b[known],
                                                                   z_star[known])
    assert np.all(d <= _agreement_tolerance(cond[known]))


@pytest.mark.parametrize("m", SIZES)
def test_solve_lcp_random_subset(m):
    """The Python API (auto and each applicable method) on 50 random problems."""
    A, b = random_problems(m)[:2]
    z_or = oracle(m)
    cond = random_problems(m)[5]
    for k in range(50):
        for method in METHODS:
            if method == "small" and m > SMALL_MAX:
                continue
            sol = solve_lcp(A[k], b[k], method=method)
            assert sol.residual <= TOL
            d = np.abs(sol.z - z_or[k]).max() / _z_scale(A[k:k + 1], b[k:k + 1],
                                                         z_or[k:k + 1])[0]
            assert d <= _agreement_tolerance(cond[k])


# ----------------------------------------------------------------------------------------
# Kernel conventions
# ----------------------------------------------------------------------------------------

@pytest.mark.parametrize("m", [1, 2, 3, 4])
def test_kernels_use_only_the_leading_block(m):
    """Work arrays larger than m: only the leading m x m block / m entries are used."""
    A, b = random_problems(m)[:2]
    big = 7
    for k in range(8):
        A_big = np.full((big, big), 1e300)
        A_big[:m, :m] = A[k]
        b_big = np.full(big, np.nan)
        b_big[:m] = b[k]
        ref = solve_lcp(A[k], b[k]).z
        for name in ("small", "murty", "lemke"):
            z = np.full(big, -7.0)
            w = np.full(big, -7.0)
            if name == "small":
                st = lcp_small(A_big, b_big, m, z, w, np.zeros(SMALL_SCRATCH + 5))
            elif name == "murty":
                st, _ = lcp_murty(A_big, b_big, m, z, w, np.zeros(murty_scratch_size(big)),
                                  np.zeros(big, dtype=np.int64), 100)
            else:
                st, _ = lcp_lemke(A_big, b_big, m, z, w, np.zeros(lemke_tableau_shape(big)),
                                  np.zeros(big, dtype=np.int64), 100)
            assert st == STATUS_OK, name
            np.testing.assert_allclose(z[:m], ref, rtol=1e-8, atol=1e-12 * np.abs(ref).max())
            assert np.all(z[m:] == -7.0) and np.all(w[m:] == -7.0), name


def test_lemke_basis_and_murty_iwork_report_the_active_set():
    A = np.array([[2.0, 1.0, 0.0], [1.0, 2.0, 1.0], [0.0, 1.0, 2.0]])
    b = np.array([-1.0, 1.0, -3.0])
    z, w = np.zeros(3), np.zeros(3)
    basis = np.zeros(3, dtype=np.int64)
    st, it = lcp_lemke(A, b, 3, z, w, np.zeros((3, 8)), basis, 100)
    assert (st, basis.tolist()) == (STATUS_OK, [1, 0, 1]) and it >= 2
    iwork = np.zeros(3, dtype=np.int64)
    st, it = lcp_murty(A, b, 3, z, w, np.zeros(murty_scratch_size(3)), iwork, 100)
    # Murty starts from J = {i : b_i < 0} = {1, 3}, which is already the answer
    assert (st, iwork.tolist(), it) == (STATUS_OK, [1, 0, 1], 0)
    # b = (-1, -1/2, -1): J = {1, 2, 3} gives z = (3/4, -1/2, 3/4); one flip (index 2) to
    # J = {1, 3}: z = (1/2, 0, 1/2), w_2 = 1/2 + 1/2 - 1/2 = 1/2
    st, it = lcp_murty(A, np.array([-1.0, -0.5, -1.0]), 3, z, w,
                       np.zeros(murty_scratch_size(3)), iwork, 100)
    assert (st, iwork.tolist(), it) == (STATUS_OK, [1, 0, 1], 1)
    np.testing.assert_allclose(z, [0.5, 0.0, 0.5], rtol=1e-15)
    np.testing.assert_allclose(w, [0.0, 0.5, 0.0], atol=1e-15)


# ----------------------------------------------------------------------------------------
# Residual
# ----------------------------------------------------------------------------------------

@pytest.mark.parametrize("z, expected", [
    ([0.0, 0.0], 1.0),     # w = (-1, 1): |min(0, -1)| = 1, scale max(1, 1, 0) = 1
    ([2.0, 0.0], 0.5),     # w = (1, 1): |min(2, 1)| = 1, scale max(1, 1, 1*2) = 2
    ([-1.0, 0.0], 2.0),    # w = (-2, 1): negative parts 1 and 2, scale 1
    ([1.0, 0.0], 0.0),     # the solution
])
def test_residual_formula(z, expected):
    A = np.eye(2)
    b = np.array([-1.0, 1.0])
    assert complementarity_residual(A, b, z) == expected
    assert lcp_residual(A, b, 2, np.array(z)) == expected


def test_residual_non_finite_and_empty():
    assert complementarity_residual(np.eye(1), [1.0], [np.inf]) == np.inf
    assert complementarity_residual(np.zeros((0, 0)), np.zeros(0), np.zeros(0)) == 0.0
    with pytest.raises(ShapeError, match=r"z must have shape \(2,\).*got shape \(3,\)"):
        complementarity_residual(np.eye(2), [1.0, 1.0], [0.0, 0.0, 0.0])


# ----------------------------------------------------------------------------------------
# Failures
# ----------------------------------------------------------------------------------------

@pytest.mark.parametrize("method", METHODS)
def test_no_solution_raises_lcp_error(method):
    # w = -z - 1 < 0 for every z >= 0: no solution (A is not a P-matrix).
    with pytest.raises(LCPError, match=r"size m=1 not solved .*residual 1\.000e\+00.*"
                                       r"P-matrix") as info:
        solve_lcp([[-1.0]], [-1.0], method=method)
    err = info.value
    assert err.residual == 1.0            # best iterate z = 0: |min(0, -1)| / 1
    assert err.method == method and err.size == 1


def test_no_solution_kernels_report_status():
    A = np.array([[-1.0]])
    b = np.array([-1.0])
    z, w = np.zeros(1), np.zeros(1)
    assert lcp_small(A, b, 1, z, w, np.zeros(SMALL_SCRATCH)) != STATUS_OK
    assert lcp_lemke(A, b, 1, z, w, np.zeros((1, 4)), np.zeros(1, np.int64), 100)[0] \
        == STATUS_NO_SOLUTION
    assert lcp_murty(A, b, 1, z, w, np.zeros(5), np.zeros(1, np.int64), 100)[0] \
        == STATUS_NO_SOLUTION
    # a 2x2 with one impossible row, through the enumeration fallback
    A2 = np.array([[-1.0, 0.0], [0.0, 1.0]])
    b2 = np.array([-1.0, -1.0])
    assert lcp_small(A2, b2, 2, np.zeros(2), np.zeros(2), np.zeros(SMALL_SCRATCH)) != STATUS_OK
    with pytest.raises(LCPError, match="no complementary index set"):
        enumerate_lcp(A2, b2)


@pytest.mark.parametrize("method", METHODS)
def test_nearly_solvable_is_not_accepted(method):
    # Row 2 reads w_2 = -z_2 - 1e-6 < 0: no solution, but z = (1, 0) misses by only 1e-6
    # (relative): every solver must still refuse it.
    A = np.array([[1.0, 0.0], [0.0, -1.0]])
    b = np.array([-1.0, -1e-6])
    if method != "auto":
        z, w = np.zeros(2), np.zeros(2)
        if method == "small":
            st = lcp_small(A, b, 2, z, w, np.zeros(SMALL_SCRATCH))
        elif method == "murty":
            st, _ = lcp_murty(A, b, 2, z, w, np.zeros(murty_scratch_size(2)),
                              np.zeros(2, np.int64), 100)
        else:
            st, _ = lcp_lemke(A, b, 2, z, w, np.zeros((2, 6)), np.zeros(2, np.int64), 100)
        assert st != STATUS_OK
    with pytest.raises(LCPError, match="not solved") as info:
        solve_lcp(A, b, method=method)
    if method == "lemke":       # ray termination at z = 0: residual |min(0, -1)| = 1
        assert info.value.residual == 1.0
    else:                       # the least infeasible candidate z = (1, 0)
        assert info.value.residual == pytest.approx(1e-6, rel=1e-9)


def test_iteration_limit():
    # needs one Murty flip (see above) and several Lemke pivots
    A = np.array([[2.0, 1.0, 0.0], [1.0, 2.0, 1.0], [0.0, 1.0, 2.0]])
    b = np.array([-1.0, -0.5, -1.0])
    z, w = np.zeros(3), np.zeros(3)
    st, it = lcp_lemke(A, b, 3, z, w, np.zeros((3, 8)), np.zeros(3, np.int64), 1)
    assert (st, it) == (STATUS_MAX_ITER, 1)
    st, it = lcp_murty(A, b, 3, z, w, np.zeros(murty_scratch_size(3)),
                       np.zeros(3, np.int64), 0)
    assert (st, it) == (STATUS_MAX_ITER, 0)
    with pytest.raises(LCPError, match=r"iteration limit max_iter reached.*increase "
                                       r"max_iter \(now 1\)") as info:
        solve_lcp(A, b, method="lemke", max_iter=1)
    assert info.value.residual > TOL and info.value.method == "lemke"
    assert solve_lcp(A, b, method="lemke").iterations > 1


# ----------------------------------------------------------------------------------------
# Bad input
# ----------------------------------------------------------------------------------------

def test_bad_shapes():
    with pytest.raises(ShapeError, match=r"A must be a square matrix.*got shape \(2, 3\)"):
        solve_lcp(np.ones((2, 3)), np.ones(2))
    with pytest.raises(ShapeError, match=r"A must be a square matrix.*got shape \(3,\)"):
        solve_lcp(np.ones(3), np.ones(3))
    with pytest.raises(ShapeError, match=r"b must have shape \(2,\).*got shape \(3,\)"):
        solve_lcp(np.eye(2), np.ones(3))
    with pytest.raises(ShapeError, match=r"got shape \(2, 1\).*np\.ravel"):
        solve_lcp(np.eye(2), np.ones((2, 1)))


def test_non_finite_input():
    A = np.eye(2)
    A[0, 1] = np.nan
    with pytest.raises(NonFiniteError, match=r"A must be finite.*1 non-finite.*\[\(0, 1\)\]"):
        solve_lcp(A, np.ones(2))
    with pytest.raises(NonFiniteError, match=r"b must be finite.*indices \[1\]"):
        solve_lcp(np.eye(2), [1.0, np.inf])


def test_unknown_method_suggests_closest():
    with pytest.raises(ValueError, match=r"Unknown LCP method 'lemek'.*'auto', 'small', "
                                         r"'murty', 'lemke'.*Did you mean 'lemke'\?"):
        solve_lcp(np.eye(2), np.ones(2), method="lemek")
    with pytest.raises(ValueError, match=r"Did you mean 'murty'\?"):
        solve_lcp(np.eye(2), np.ones(2), method="Murty")
    with pytest.raises(ValueError, match=r"valid methods are") as info:
        solve_lcp(np.eye(2), np.ones(2), method="xyzzy")
    assert "Did you mean" not in str(info.value)


def test_small_rejects_large_problems():
    with pytest.raises(ValueError, match=r"method='small' handles m <= 4 .*got m = 5.*"
                                         r"'lemke'"):
        solve_lcp(np.eye(5), -np.ones(5), method="small")
    # the kernel itself refuses instead of reading out of range
    assert lcp_small(np.eye(5), -np.ones(5), 5, np.zeros(5), np.zeros(5),
                     np.zeros(SMALL_SCRATCH)) == STATUS_NO_SOLUTION


@pytest.mark.parametrize("kwargs, match", [
    ({"tol": 0.0}, "tol must be a finite number > 0"),
    ({"tol": np.nan}, "tol must be a finite number > 0"),
    ({"max_iter": 0}, "max_iter must be an integer >= 1"),
    ({"max_iter": 2.5}, "max_iter must be an integer >= 1"),
])
def test_bad_options(kwargs, match):
    with pytest.raises(ValueError, match=match):
        solve_lcp(np.eye(2), np.ones(2), **kwargs)


@pytest.mark.parametrize("method", METHODS)
def test_empty_problem(method):
    sol = solve_lcp(np.zeros((0, 0)), np.zeros(0), method=method)
    assert sol.z.shape == (0,) and sol.w.shape == (0,) and sol.residual == 0.0
