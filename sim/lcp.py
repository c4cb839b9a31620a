"""Linear complementarity problems (LCP) ``w = A z + b, 0 <= z ⟂ w >= 0``.

The one-step problem of the Moreau–Jean time-stepping is the LCP of [MB08, Definition 1,
eq. (2)-(3)]: find ``z`` (the impulses, ``lambda_`` in the paper) with ::

    z >= 0,   w = A z + b >= 0,   z^T w = 0            [MB08, eq. (2)]
    0 <= z ⟂ A z + b >= 0                               [MB08, eq. (3)]

``A`` is ``(m, m)`` (the Delassus matrix, symmetric positive definite for independent
constraints) and ``b`` is ``(m,)``. The usual names ``(M, q)`` are not used here: in this
project they are the mass matrix and the paper coordinates. The problem has a unique solution
for every ``b`` iff ``A`` is a P-matrix (all principal minors positive) [MB08, Sec. 2].

Two layers:

* compiled kernels (``numba.njit(cache=True)``) called at every step of the compiled
  integrator. They allocate nothing: every work array is passed in, preallocated by the
  caller, and may be larger than needed (only the leading ``m x m`` block / ``m`` entries
  are used). They return a status code (``STATUS_OK``, ``STATUS_NO_SOLUTION``,
  ``STATUS_MAX_ITER``) and never raise:

  - :func:`lcp_small`  -- exact solver for ``1 <= m <= SMALL_MAX`` (closed form for m = 1, 2;
    Murty's principal pivoting with a fallback enumeration of all ``2**m`` index sets),
  - :func:`lcp_murty`  -- Murty's least-index principal pivoting, any ``m``,
  - :func:`lcp_lemke`  -- Lemke's complementary pivoting (covering vector of ones,
    lexicographic tie-breaking), any ``m``,
  - :func:`lcp_residual` -- the scale-invariant residual of :func:`complementarity_residual`,
  - :func:`lcp_certified` -- the acceptance test of an answer (residual and size of ``z``,
    see :data:`W_ACCURACY`), inlined in the simulator's step.

* a validating Python API: :func:`solve_lcp` (returns an :class:`LCPSolution` or raises
  :class:`~sim.errors.LCPError`), :func:`complementarity_residual` and the brute-force
  oracle :func:`enumerate_lcp` used by the tests.

Output convention of every kernel: ``z[:m] >= 0`` exactly (tiny negative round-off is
clipped) and ``w[:m]`` is ``A z + b`` evaluated in floating point for that ``z``, so
complementarity holds up to round-off of the order of the residual.
"""

from __future__ import annotations

import difflib
from dataclasses import dataclass

import numpy as np

from numba import types

from sim.entries import BackgroundCompile, PointerEntry, flat_signature, pointer_view
from sim.errors import LCPError, NonFiniteError, ShapeError
from sim.jit import callee, inlined, kernel

__all__ = [
    "load_lcp_entries",
    "prepare_lcp_entries",
    "lcp_entries_loaded",
    "lcp_entries_pending",
    "CERT_TOL",
    "METHODS",
    "SMALL_MAX",
    "SMALL_SCRATCH",
    "STATUS_MAX_ITER",
    "STATUS_MESSAGES",
    "STATUS_NO_SOLUTION",
    "STATUS_OK",
    "W_ACCURACY",
    "LCPSolution",
    "complementarity_residual",
    "default_max_iter",
    "enumerate_lcp",
    "lcp_lemke",
    "lcp_murty",
    "lcp_certified",
    "lcp_certified_loaded",
    "certificate_violation",
    "ROW_FLOOR",
    "lcp_growth",
    "lcp_residual",
    "lcp_small",
    "max_growth",
    "lemke_tableau_shape",
    "murty_scratch_size",
    "solve_lcp",
]

# ----------------------------------------------------------------------------------------
# Constants
# ----------------------------------------------------------------------------------------

STATUS_OK = 0
"""Kernel status: a complementary solution was found."""
STATUS_NO_SOLUTION = 1
"""Kernel status: no complementary solution (Lemke ray termination, singular principal
submatrix, or no index set feasible): ``A`` is probably not a P-matrix."""
STATUS_MAX_ITER = 2
"""Kernel status: the iteration limit ``max_iter`` was reached."""
STATUS_GENERAL = 3
"""Status of :func:`lcp_closed_form`: the closed forms do not apply (``m = 3, 4``, or the
``m = 2`` fallback); :func:`lcp_small`'s general part must solve it."""
STATUS_UNAVAILABLE = 4
"""Status of a call through a :class:`sim.entries.PointerEntry` that is not loaded in this
process (:func:`load_lcp_entries`)."""

STATUS_MESSAGES = {
    STATUS_OK: "ok",
    STATUS_NO_SOLUTION: "no complementary solution found (ray termination, singular "
                        "principal submatrix or no feasible index set)",
    STATUS_MAX_ITER: "iteration limit max_iter reached",
    STATUS_GENERAL: "the closed forms do not apply (internal: the general part solves it)",
    STATUS_UNAVAILABLE: "the compiled fallback solvers are not loaded in this process "
                        "(sim.lcp.load_lcp_entries)",
}

SMALL_MAX = 4
"""Largest ``m`` handled by :func:`lcp_small`."""
SMALL_SCRATCH = 24
"""Length of the float64 ``scratch`` array needed by :func:`lcp_small` (a 4x4 principal
submatrix, a right-hand side and the index-set flags: 16 + 4 + 4)."""

METHODS = ("auto", "small", "murty", "lemke")
"""Valid values of ``solve_lcp(method=...)``."""

# Relative feasibility tolerance of the pivoting kernels: a component counts as negative
# only if it is below ``-_PIVOT_TOL * s`` with ``s = max(||b||_inf, ||A||_inf ||z||_inf)``
# (a scale-invariant measure). It absorbs round-off in degenerate problems (z_i = w_i = 0).
_PIVOT_TOL = 1e-12
# The enumeration fallback of lcp_small accepts the least infeasible index set when its
# relative violation is at most this (ill-conditioned degenerate problems).
_FALLBACK_TOL = 1e-10
# Lemke: a pivot element d_i counts as positive if d_i > _LEMKE_PIV_TOL * max_k |d_k|.
_LEMKE_PIV_TOL = 1e-14
# Lemke: two ratios tie if they differ by at most this relative amount.
_LEMKE_TIE_TOL = 1e-12

CERT_TOL = 1e-10
"""Relative residual (:func:`complementarity_residual`) up to which the simulator's step
accepts an LCP answer (the default ``tol`` of :func:`solve_lcp` too)."""

W_ACCURACY = 1e-4
"""Certification of the size of ``z``: the rounding error of evaluating ``w = A z + b``
in float64 is at most ``m eps ||A|| ||z||`` (``eps`` the machine epsilon, inf-norms), and
the signs of ``w`` certify nothing once that error is comparable with ``||b||``, the
natural scale of ``w`` (``w = b`` at ``z = 0``). An answer is accepted only if that error
is at most ``W_ACCURACY ||b||``, i.e. if its growth ``||A|| ||z|| / ||b||`` is at most
:func:`max_growth` ``(m) = W_ACCURACY / (m eps)`` (about 1.1e11 at m = 4). Every exact
solution of a problem with a symmetric positive definite ``A`` (the Delassus matrix of the
step) satisfies ``||z||_2 <= ||b||_2 / lambda_min(A)`` (from ``z^T A z = -b^T z``, which is
complementarity), so its growth is at most ``m cond_2(A)``: the bound refuses nothing
with ``cond_2(A) <= W_ACCURACY / (m^2 eps)`` (2.8e10 at m = 4) and refuses the huge ``z``
(about ``||b|| / (eps ||A||)``) that a solver returns for a singular problem without
solution."""

_EPS = float(np.finfo(np.float64).eps)


# ----------------------------------------------------------------------------------------
# Compiled helpers (private)
# ----------------------------------------------------------------------------------------

@inlined
def _norms(A, b, m):
    """``(||A||_inf, ||b||_inf)`` of the leading block (max absolute row sum)."""
    a_norm = 0.0
    b_norm = 0.0
    for i in range(m):
        row = 0.0
        for j in range(m):
            row += abs(A[i, j])
        a_norm = max(a_norm, row)
        b_norm = max(b_norm, abs(b[i]))
    return a_norm, b_norm


@inlined
def _eval_w(A, b, m, z, w):
    """``w[:m] = A z + b`` (skipping the zero entries of ``z``)."""
    for i in range(m):
        w[i] = b[i]
    for j in range(m):
        zj = z[j]
        if zj != 0.0:
            for i in range(m):
                w[i] += A[i, j] * zj


@inlined
def _clip_and_eval(A, b, m, z, w):
    """Clip ``z`` to ``>= 0`` and set ``w = A z + b``."""
    for i in range(m):
        if not z[i] > 0.0:     # also maps -0.0 and NaN to 0
            z[i] = 0.0
    _eval_w(A, b, m, z, w)


@inlined
def _growth_limit(m):
    """:func:`max_growth` for the compiled code."""
    return W_ACCURACY / (max(m, 1) * _EPS)


@inlined
def _scaled_residual(A, b, m, z, z_norm, s_w):
    """``max_i max(-w_i / s_w, -z_i / z_norm, |z_i w_i| / (z_norm s_w))`` with ``w = A z +
    b`` (a term whose numerator is 0 counts 0; ``inf`` if a ``w_i`` is not finite, or a
    nonzero numerator meets a zero scale)."""
    r = 0.0
    for i in range(m):
        wi = b[i]
        for j in range(m):
            wi += A[i, j] * z[j]
        if not np.isfinite(wi):
            return np.inf
        zi = z[i]
        if wi < 0.0:
            r = max(r, -wi / s_w if s_w > 0.0 else np.inf)
        if zi < 0.0:
            r = max(r, -zi / z_norm if z_norm > 0.0 else np.inf)
        p = abs(zi * wi)
        if p > 0.0:
            r = max(r, p / z_norm / s_w if z_norm > 0.0 and s_w > 0.0 else np.inf)
    return r


@inlined
def _residual_and_growth(A, b, m, z, z_norm, s_w, az, b_norm):
    """``(residual, growth)`` from the scales ``z_norm``, ``s_w`` and ``az = ||A|| ||z||``:
    :func:`_scaled_residual` and ``az / ||b||``; ``(inf, inf)`` if a scale or ``w`` is not
    finite."""
    if not (np.isfinite(s_w) and np.isfinite(az)):
        return np.inf, np.inf
    if b_norm > 0.0:
        growth = az / b_norm
    elif az > 0.0:
        growth = np.inf
    else:
        growth = 0.0
    r = _scaled_residual(A, b, m, z, z_norm, s_w)
    return r, (growth if np.isfinite(r) else np.inf)


@inlined
def _residual_growth(A, b, m, z):
    """``(residual, growth)`` of ``z`` for the LCP ``(A, b)``: see
    :func:`complementarity_residual` and :data:`W_ACCURACY`. ``(inf, inf)`` if ``z`` or
    ``w = A z + b`` is not finite. About ``m^2`` multiply-adds; no allocation."""
    a_norm, b_norm = _norms(A, b, m)
    z_norm = 0.0
    for i in range(m):
        zi = z[i]
        if not np.isfinite(zi):
            return np.inf, np.inf
        z_norm = max(z_norm, abs(zi))
    az = a_norm * z_norm
    return _residual_and_growth(A, b, m, z, z_norm, max(b_norm, az), az, b_norm)


@inlined
def lcp_certified(A, b, m, z, tol):
    """True iff ``z`` is a certified answer of the LCP ``(A, b)`` of size ``m``: residual
    (:func:`complementarity_residual`) ``<= tol`` and growth ``||A|| ||z|| / ||b||`` at most
    :func:`max_growth` ``(m)``. Scale-invariant, about ``m^2`` multiply-adds, no allocation
    (the check of every LCP answer inside the simulator's step)."""
    r, growth = _residual_growth(A, b, m, z)
    return r <= tol and growth <= _growth_limit(m)


#: The floor of the scales of :func:`lcp_certified_loaded`: the smallest normal float64.
#: An LCP whose every term is below it is round-off of the denormal range (an arm at rest
#: without gravity has ``b ~ 1e-320``): its residual is measured against this floor.
ROW_FLOOR = float(np.finfo(np.float64).tiny)


@inlined
def _loaded_residual_growth(A, b, m, z, m_loaded):
    """``(residual, growth)`` of ``z`` as :func:`_residual_growth`, with the scales taken
    from the *loaded part* only: ``s_z = max(max_{j < m_loaded} |z_j|, ||b|| / ||A_LL||)``
    (the second term is the impulse that the data ask for: it keeps a round-off impulse
    of an open contact, 1e-21 N s where ``b / A`` is 1e-5, from being its own scale) and
    ``s_w =
    max(||b||, max_i sum_j |A_ij z_j|) + ROW_FLOOR`` over ``i, j < m_loaded`` (the
    largest row of terms of ``A_LL z_L``, ``A_LL = A[:m_loaded, :m_loaded]``). The
    components ``j >= m_loaded`` (the frictional LCP's ``sigma``: multipliers, not
    impulses; an unloaded contact's may be anything) enter the residual through their rows
    and products but not its scale, so one huge multiplier cannot hide the error of another
    row; nor do the rows ``i >= m_loaded`` (the cone rows, scaled by ``s_c``: their size
    is the scaling's, not the velocities')."""
    a_norm = 0.0
    b_norm = 0.0
    for i in range(m):
        if i < m_loaded:
            row = 0.0
            for j in range(m_loaded):
                row += abs(A[i, j])
            a_norm = max(a_norm, row)
        b_norm = max(b_norm, abs(b[i]))
    z_norm = 0.0
    for i in range(m):
        if not np.isfinite(z[i]):
            return np.inf, np.inf
        if i < m_loaded:
            z_norm = max(z_norm, abs(z[i]))
    az = a_norm * z_norm
    if a_norm > 0.0:
        z_norm = max(z_norm, b_norm / a_norm)   # the impulses' natural scale, at least
    s_w = b_norm
    for i in range(m_loaded):
        row = 0.0
        for j in range(m_loaded):
            row += abs(A[i, j] * z[j])
        s_w = max(s_w, row)
    return _residual_and_growth(A, b, m, z, z_norm, s_w + ROW_FLOOR, az, b_norm)


@inlined
def lcp_certified_loaded(A, b, m, z, tol, m_loaded):
    """True iff ``z`` is a certified answer of the LCP ``(A, b)`` of size ``m``, its
    scales taken from the loaded part ``z[:m_loaded]`` (:func:`_loaded_residual_growth`):
    ``w_i >= -tol s_w``, ``z_i >= -tol s_z``, ``|z_i w_i| <= tol s_z s_w`` for every
    ``i``, and growth ``||A_LL|| s_z / ||b||`` at most :func:`max_growth`
    ``(m)``. With ``m_loaded = m`` it is :func:`lcp_certified` (plus the denormal floor of
    ``s_w``). The frictional step's certificate (``m_loaded = p + 2 p_f``: the impulses
    ``P_n``, ``beta_+-``, not the multipliers ``sigma``). About ``m^2`` multiply-adds, no
    allocation."""
    r, growth = _loaded_residual_growth(A, b, m, z, m_loaded)
    return r <= tol and growth <= _growth_limit(m)


def certificate_violation(A, b, z, m_loaded: int | None = None,
                          tol: float = CERT_TOL) -> str:
    """Why ``z`` fails :func:`lcp_certified_loaded` for the LCP ``(A, b)``, in words: the
    worst row, the quantity, its value and the limit (``""`` if it passes). For error
    messages."""
    A = np.ascontiguousarray(A, dtype=np.float64)
    b = np.ascontiguousarray(b, dtype=np.float64)
    z = np.ascontiguousarray(z, dtype=np.float64)
    m = b.shape[0]
    k = m if m_loaded is None else int(m_loaded)
    if m == 0:
        return ""
    if not np.all(np.isfinite(z)):
        return f"z is not finite (z = {z.tolist()})"
    a_norm = float(np.abs(A[:k, :k]).sum(axis=1).max(initial=0.0))
    b_norm = float(np.abs(b).max())
    growth = a_norm * float(np.abs(z[:k]).max(initial=0.0)) / b_norm if b_norm > 0 else (
        np.inf if np.abs(z[:k]).max(initial=0.0) * a_norm > 0 else 0.0)
    s_z = max(float(np.abs(z[:k]).max(initial=0.0)), b_norm / a_norm if a_norm > 0 else 0.0)
    s_w = max(b_norm, float((np.abs(A[:k, :k]) @ np.abs(z[:k])).max(initial=0.0))) + ROW_FLOOR
    if not growth <= max_growth(m):
        return (f"z too large to certify: growth ||A|| ||z|| / ||b|| = {growth:.3g} > "
                f"{max_growth(m):.3g}")
    w = A @ z + b
    worst, text = 0.0, ""
    for i in range(m):
        cands = [(-w[i] / s_w, f"w_{i} = {w[i]:.3g} < 0: -w_{i} / s_w"),
                 (-z[i] / s_z if s_z > 0 else (np.inf if z[i] < 0 else 0.0),
                  f"z_{i} = {z[i]:.3g} < 0: -z_{i} / s_z"),
                 (abs(z[i] * w[i]) / (s_z * s_w) if s_z > 0 else
                  (np.inf if z[i] * w[i] != 0 else 0.0),
                  f"complementarity z_{i} = {z[i]:.3g}, w_{i} = {w[i]:.3g}: "
                  f"|z_{i} w_{i}| / (s_z s_w)")]
        for value, what in cands:
            if value > worst:
                worst, text = value, what
    if worst <= tol:
        return ""
    return (f"row {text} = {worst:.3g} > tol = {tol:g} (scales of the loaded part "
            f"z[:{k}]: s_z = {s_z:.3g}, s_w = {s_w:.3g})")


@inlined
def _set_violation(a_norm, b_norm, m, flag, foff, z, w):
    """Relative violation of the complementary basic solution of the index set ``J``.

    ``J = {i : flag[foff + i] != 0}``. Returns ``v / s`` with
    ``v = max(0, max_{i in J} -z_i, max_{i not in J} -w_i)`` and
    ``s = max(||b||_inf, ||A||_inf ||z||_inf)``; ``inf`` if ``z`` or ``w`` is not finite or
    if the growth of ``z`` exceeds :func:`max_growth` (see :data:`W_ACCURACY`); ``0`` when
    ``s == 0`` (then ``b = 0`` and ``z = 0``).
    """
    v = 0.0
    z_norm = 0.0
    for i in range(m):
        zi = z[i]
        wi = w[i]
        if not (np.isfinite(zi) and np.isfinite(wi)):
            return np.inf
        z_norm = max(z_norm, abs(zi))
        if flag[foff + i] != 0:
            v = max(v, -zi)
        elif -wi > v:
            v = -wi
    az = a_norm * z_norm
    if az > _growth_limit(m) * b_norm:     # not certifiable (see W_ACCURACY)
        return np.inf
    s = max(b_norm, az)
    if v == 0.0:
        return 0.0
    if s == 0.0:
        return np.inf
    return v / s


@inlined
def _solve_active(A, b, m, flag, foff, work, moff, roff, z):
    """Complementary basic solution of the index set ``J = {i : flag[foff+i] != 0}``.

    Solves ``A_JJ z_J = -b_J`` by Gaussian elimination with partial pivoting in
    ``work[moff : moff + |J|^2]`` (matrix) and ``work[roff : roff + |J|]`` (right-hand side),
    and writes ``z_J`` into ``z`` with ``z_i = 0`` for ``i`` not in ``J``. Returns ``False``
    if ``A_JJ`` is singular or the result is not finite (``z`` is then unspecified).
    """
    n = 0
    for i in range(m):
        if flag[foff + i] != 0:
            n += 1
    r = 0
    for i in range(m):
        if flag[foff + i] != 0:
            c = 0
            for j in range(m):
                if flag[foff + j] != 0:
                    work[moff + r * n + c] = A[i, j]
                    c += 1
            work[roff + r] = -b[i]
            r += 1
    # forward elimination with partial pivoting
    for k in range(n):
        p = k
        amax = abs(work[moff + k * n + k])
        for i in range(k + 1, n):
            a = abs(work[moff + i * n + k])
            if a > amax:
                amax = a
                p = i
        if not amax > 0.0:
            return False
        if p != k:
            for j in range(k, n):
                t = work[moff + k * n + j]
                work[moff + k * n + j] = work[moff + p * n + j]
                work[moff + p * n + j] = t
            t = work[roff + k]
            work[roff + k] = work[roff + p]
            work[roff + p] = t
        inv = 1.0 / work[moff + k * n + k]
        for i in range(k + 1, n):
            f = work[moff + i * n + k] * inv
            if f != 0.0:
                for j in range(k + 1, n):
                    work[moff + i * n + j] -= f * work[moff + k * n + j]
                work[roff + i] -= f * work[roff + k]
    # back substitution
    for k in range(n - 1, -1, -1):
        s = work[roff + k]
        for j in range(k + 1, n):
            s -= work[moff + k * n + j] * work[roff + j]
        s /= work[moff + k * n + k]
        if not np.isfinite(s):
            return False
        work[roff + k] = s
    r = 0
    for i in range(m):
        if flag[foff + i] != 0:
            z[i] = work[roff + r]
            r += 1
        else:
            z[i] = 0.0
    return True


@inlined
def _murty_core(A, b, m, z, w, work, moff, roff, flag, foff, max_iter):
    """Murty's least-index principal pivoting method (Murty 1974; Murty 1988, Sec. 4.2).

    Start from ``J = {i : b_i < 0}`` (the method is finite from any complementary basis;
    this guess is often the answer and saves flips over ``J = {}``). At each iteration
    compute the complementary basic solution of ``J``; if it is feasible stop, otherwise
    flip the membership of the least index ``i`` with ``z_i < 0`` (``i in J``) or
    ``w_i < 0`` (``i not in J``). For a P-matrix no index set is visited twice, so it
    terminates after at most ``2**m`` flips; more flips prove that ``A`` is not a P-matrix
    (``STATUS_NO_SOLUTION``). Returns ``(status, flips)``.
    """
    a_norm, b_norm = _norms(A, b, m)
    for i in range(m):
        flag[foff + i] = 1 if b[i] < 0.0 else 0
    it = 0
    while True:
        if not _solve_active(A, b, m, flag, foff, work, moff, roff, z):
            for i in range(m):
                z[i] = 0.0
            _eval_w(A, b, m, z, w)
            return STATUS_NO_SOLUTION, it
        _eval_w(A, b, m, z, w)
        z_norm = 0.0
        for i in range(m):
            z_norm = max(z_norm, abs(z[i]))
        thr = -_PIVOT_TOL * max(b_norm, a_norm * z_norm)
        leave = -1
        for i in range(m):
            if flag[foff + i] != 0:
                if z[i] < thr:
                    leave = i
                    break
            elif w[i] < thr:
                leave = i
                break
        if leave < 0:
            _clip_and_eval(A, b, m, z, w)
            return STATUS_OK, it
        if it >= max_iter:
            _clip_and_eval(A, b, m, z, w)
            return STATUS_MAX_ITER, it
        if m < 62 and it >= (1 << m):       # impossible for a P-matrix: not one
            _clip_and_eval(A, b, m, z, w)
            return STATUS_NO_SOLUTION, it
        flag[foff + leave] = 1 - flag[foff + leave]
        it += 1


@callee
def _enumerate_best(A, b, m, z, w, work, moff, roff, foff):
    """Least infeasible complementary index set over all ``2**m`` of them (``m <= 4``).

    The flags live in ``work[foff : foff + m]`` (float). Writes its ``z`` (clipped) and
    ``w = A z + b``; returns ``STATUS_OK`` if its relative violation is at most
    ``_FALLBACK_TOL``, else ``STATUS_NO_SOLUTION``.
    """
    a_norm, b_norm = _norms(A, b, m)
    best = -1
    best_v = np.inf
    for mask in range(1 << m):
        for i in range(m):
            work[foff + i] = (mask >> i) & 1
        if not _solve_active(A, b, m, work, foff, work, moff, roff, z):
            continue
        _eval_w(A, b, m, z, w)
        v = _set_violation(a_norm, b_norm, m, work, foff, z, w)
        if v < best_v:
            best_v = v
            best = mask
            if v == 0.0:
                break
    if best < 0:
        for i in range(m):
            z[i] = 0.0
        _eval_w(A, b, m, z, w)
        return STATUS_NO_SOLUTION
    for i in range(m):
        work[foff + i] = (best >> i) & 1
    _solve_active(A, b, m, work, foff, work, moff, roff, z)
    _clip_and_eval(A, b, m, z, w)
    if best_v <= _FALLBACK_TOL:
        return STATUS_OK
    return STATUS_NO_SOLUTION


# ----------------------------------------------------------------------------------------
# Public compiled kernels
# ----------------------------------------------------------------------------------------

@callee
def _lcp_small_general(A, b, m, z, w, scratch):
    """Non-closed-form part of :func:`lcp_small`: ``m = 3, 4`` and the ``m = 2`` fallback.

    Scratch layout: matrix ``[0, 16)``, right-hand side ``[16, 20)``, flags ``[20, 24)``.
    Murty's answer is kept only if :func:`lcp_certified`; otherwise (round-off in a
    degenerate problem, or a singular ``A`` whose near-solution is huge) the enumeration
    looks for a certified index set.
    """
    if m >= 3:
        status, _ = _murty_core(A, b, m, z, w, scratch, np.int64(0), np.int64(16), scratch,
                                np.int64(20), 1 << m)
        if status == STATUS_OK and lcp_certified(A, b, m, z, CERT_TOL):
            return STATUS_OK
    return _enumerate_best(A, b, m, z, w, scratch, np.int64(0), np.int64(16), np.int64(20))


@inlined
def lcp_small(A, b, m, z, w, scratch):
    """Exact LCP solver for ``1 <= m <= SMALL_MAX`` [MB08, eq. (2)-(3)]; no allocation.

    Parameters
    ----------
    A : (>=m, >=m) float64, leading ``m x m`` block used.
    b : (>=m,) float64.
    m : problem size, ``1 <= m <= SMALL_MAX``.
    z, w : (>=m,) float64 outputs: ``z[:m]`` the solution, ``w[:m] = A z + b``.
    scratch : (>=SMALL_SCRATCH,) float64 work array.

    Returns
    -------
    status : ``STATUS_OK`` (0) on success (also for ``m = 0``: nothing is written),
        ``STATUS_NO_SOLUTION`` (1) if no complementary solution was found (``A`` not a
        P-matrix; ``z`` then holds the least infeasible candidate) or ``m > SMALL_MAX``
        (nothing is written).

    Method: closed form for ``m = 1`` and ``m = 2`` (the complementary index sets
    ``{}``, ``{1}``, ``{2}``, ``{1, 2}`` tested with exact sign tests); for ``m = 3, 4``
    Murty's least-index principal pivoting (at most ``2**m`` flips for a P-matrix). If no set
    passes (round-off in degenerate, ill-conditioned problems), all ``2**m`` index sets are
    enumerated and the least infeasible one is taken when its relative violation is at most
    1e-10. Degenerate ``b`` (zeros, ``b >= 0``) is handled: ``b >= 0`` gives ``z = 0``.
    """
    status = lcp_closed_form(A, b, m, z, w)
    if status != STATUS_GENERAL:
        return status
    return _lcp_small_general(A, b, m, z, w, scratch)


# LLVM inlines the closed forms (m = 1, 2) into the caller; an ordinary call of a compiled
# function taking six arrays costs about 70 ns.
@inlined
def lcp_closed_form(A, b, m, z, w):
    """The closed-form part of :func:`lcp_small` (same arguments, no scratch): returns its
    status for ``m = 0, 1`` and for ``m = 2`` when an index set passes the exact sign
    tests, ``STATUS_NO_SOLUTION`` for ``m > SMALL_MAX``, and ``STATUS_GENERAL`` otherwise
    (then nothing is written: the general part, :func:`_lcp_small_general`, solves it)."""
    if m < 1 or m > SMALL_MAX:
        return STATUS_OK if m == 0 else STATUS_NO_SOLUTION
    if m == 1:
        a = A[0, 0]
        b0 = b[0]
        if b0 >= 0.0:
            z[0] = 0.0
            w[0] = b0
            return STATUS_OK
        if a > 0.0:
            z0 = -b0 / a
            z[0] = z0
            w[0] = a * z0 + b0
            return STATUS_OK
        z[0] = 0.0
        w[0] = b0
        return STATUS_NO_SOLUTION
    if m == 2:
        a00 = A[0, 0]
        a01 = A[0, 1]
        a10 = A[1, 0]
        a11 = A[1, 1]
        b0 = b[0]
        b1 = b[1]
        if b0 >= 0.0 and b1 >= 0.0:                     # J = {}
            z[0] = 0.0
            z[1] = 0.0
            w[0] = b0
            w[1] = b1
            return STATUS_OK
        if a00 > 0.0 and b0 < 0.0:                      # J = {1}
            z0 = -b0 / a00
            w1 = a10 * z0 + b1
            if w1 >= 0.0:
                z[0] = z0
                z[1] = 0.0
                w[0] = a00 * z0 + b0
                w[1] = w1
                return STATUS_OK
        if a11 > 0.0 and b1 < 0.0:                      # J = {2}
            z1 = -b1 / a11
            w0 = a01 * z1 + b0
            if w0 >= 0.0:
                z[0] = 0.0
                z[1] = z1
                w[0] = w0
                w[1] = a11 * z1 + b1
                return STATUS_OK
        # J = {1, 2}: Gaussian elimination with partial pivoting (Cramer's rule is not
        # backward stable for ill-conditioned A)
        if abs(a00) >= abs(a10):
            p00, p01, p10, p11, r0, r1 = a00, a01, a10, a11, -b0, -b1
        else:
            p00, p01, p10, p11, r0, r1 = a10, a11, a00, a01, -b1, -b0
        if p00 != 0.0:
            f = p10 / p00
            u11 = p11 - f * p01
            z1 = -1.0
            z0 = -1.0
            if u11 != 0.0:
                z1 = (r1 - f * r0) / u11
                z0 = (r0 - p01 * z1) / p00
            if z0 >= 0.0 and z1 >= 0.0:
                z[0] = z0
                z[1] = z1
                w[0] = a00 * z0 + a01 * z1 + b0
                w[1] = a10 * z0 + a11 * z1 + b1
                return STATUS_OK
    return STATUS_GENERAL


@callee
def lcp_murty(A, b, m, z, w, scratch, iwork, max_iter):
    """Murty's least-index principal pivoting method, any ``m`` [MB08, eq. (2)-(3)].

    Finite for P-matrices (at most ``2**m`` index-set flips, usually about ``m``). Each
    iteration solves the principal subsystem ``A_JJ z_J = -b_J`` from scratch by Gaussian
    elimination with partial pivoting, so round-off does not accumulate. No allocation.

    Parameters
    ----------
    A : (>=m, >=m) float64;  b : (>=m,) float64;  m : size, ``m >= 0``.
    z, w : (>=m,) float64 outputs (``z >= 0``, ``w = A z + b``).
    scratch : float64, length ``>= murty_scratch_size(m)``.
    iwork : int64, length ``>= m``; on exit ``iwork[i] = 1`` iff ``i`` is in the final index
        set (``z_i`` basic).
    max_iter : maximum number of index-set flips.

    Returns
    -------
    (status, iterations) : ``STATUS_OK``, ``STATUS_NO_SOLUTION`` (singular principal
        submatrix: not a P-matrix) or ``STATUS_MAX_ITER``; number of flips.
    """
    return _murty_core(A, b, m, z, w, scratch, np.int64(0), m * m, iwork, np.int64(0),
                       max_iter)


@inlined
def _lemke_pivot(T, nrow, ncol, r, c):
    """Gauss–Jordan pivot of the tableau on the element ``T[r, c]``."""
    inv = 1.0 / T[r, c]
    for j in range(ncol):
        T[r, j] *= inv
    T[r, c] = 1.0
    for i in range(nrow):
        if i != r:
            f = T[i, c]
            if f != 0.0:
                for j in range(ncol):
                    T[i, j] -= f * T[r, j]
                T[i, c] = 0.0


@inlined
def _lemke_lex_less(T, m, i, di, r, dr):
    """Lexicographic order of the rows ``B^{-1}_i / d_i`` and ``B^{-1}_r / d_r``."""
    for j in range(m):
        vi = T[i, j] / di
        vr = T[r, j] / dr
        if vi < vr:
            return True
        if vi > vr:
            return False
    return False


@callee
def _lemke_polish(A, b, m, z, w, T, basis, a_norm, b_norm):
    """Re-solve the final complementary basis directly and keep the better solution.

    ``z`` (from the tableau) and ``w = A z + b`` are given; ``basis`` holds on entry the
    index-set flags (1 iff ``z_i`` basic). The principal system ``A_JJ z_J = -b_J`` is solved
    by Gaussian elimination in the (no longer needed) tableau: matrix in ``T[:n, :n]``,
    right-hand side in column ``m``, candidate ``z`` / ``w`` in columns ``m + 1`` / ``m + 2``.
    """
    n = 0
    for i in range(m):
        if basis[i] != 0:
            n += 1
    r = 0
    for i in range(m):
        if basis[i] != 0:
            c = 0
            for j in range(m):
                if basis[j] != 0:
                    T[r, c] = A[i, j]
                    c += 1
            T[r, m] = -b[i]
            r += 1
    for k in range(n):
        p = k
        amax = abs(T[k, k])
        for i in range(k + 1, n):
            if abs(T[i, k]) > amax:
                amax = abs(T[i, k])
                p = i
        if not amax > 0.0:
            return
        if p != k:
            for j in range(k, n):
                t = T[k, j]
                T[k, j] = T[p, j]
                T[p, j] = t
            t = T[k, m]
            T[k, m] = T[p, m]
            T[p, m] = t
        inv = 1.0 / T[k, k]
        for i in range(k + 1, n):
            f = T[i, k] * inv
            if f != 0.0:
                for j in range(k + 1, n):
                    T[i, j] -= f * T[k, j]
                T[i, m] -= f * T[k, m]
    for k in range(n - 1, -1, -1):
        s = T[k, m]
        for j in range(k + 1, n):
            s -= T[k, j] * T[j, m]
        T[k, m] = s / T[k, k]
    # scatter into column m + 1 (z candidate), evaluate w into column m + 2
    zc = m + 1
    wc = m + 2
    r = 0
    for i in range(m):
        if basis[i] != 0:
            T[i, zc] = T[r, m]
            r += 1
        else:
            T[i, zc] = 0.0
    for i in range(m):
        s = b[i]
        for j in range(m):
            s += A[i, j] * T[j, zc]
        T[i, wc] = s
    zero = np.int64(0)  # not literals: numba would compile a version per literal value
    v_new = _set_violation(a_norm, b_norm, m, basis, zero, T[:, zc], T[:, wc])
    v_old = _set_violation(a_norm, b_norm, m, basis, zero, z, w)
    if v_new <= v_old and np.isfinite(v_new):
        for i in range(m):
            z[i] = T[i, zc]
        _clip_and_eval(A, b, m, z, w)


@callee
def lcp_lemke(A, b, m, z, w, tableau, basis, max_iter):
    """Lemke's complementary pivoting method, any ``m`` [MB08, eq. (2)-(3)].

    The tableau represents ``B^{-1} [I, -A, -e, b]`` for the columns ``w`` (``0..m-1``),
    ``z`` (``m..2m-1``), the artificial ``z0`` (``2m``, covering vector ``e = 1``) and the
    right-hand side (``2m+1``). ``z0`` enters first (leaving row: most negative ``b_i``,
    largest index on ties, which keeps the rows lexicographically positive); then the
    complement of the leaving variable enters at each pivot. The minimum-ratio test breaks
    ties lexicographically on the rows of ``B^{-1}`` (the first ``m`` columns), preferring
    ``z0`` to leave, so the method cannot cycle on degenerate problems. It ends when ``z0``
    leaves (solution) or when no entry of the entering column is positive (ray
    termination). For a P-matrix it always ends with the solution. The final basis is
    re-solved directly (``A_JJ z_J = -b_J``) to remove the round-off of the pivots. No
    allocation.

    Parameters
    ----------
    A : (>=m, >=m) float64;  b : (>=m,) float64;  m : size, ``m >= 0``.
    z, w : (>=m,) float64 outputs (``z >= 0``, ``w = A z + b``).
    tableau : float64, shape ``>= (m, 2*m + 2)`` (see :func:`lemke_tableau_shape`).
    basis : int64, length ``>= m``; on exit ``basis[i] = 1`` iff ``z_i`` is basic in the
        final complementary basis (the active set), else 0.
    max_iter : maximum number of pivots.

    Returns
    -------
    (status, iterations) : ``STATUS_OK``, ``STATUS_NO_SOLUTION`` (ray termination) or
        ``STATUS_MAX_ITER``; number of pivots.
    """
    T = tableau
    cz0 = 2 * m
    crhs = 2 * m + 1
    ncol = 2 * m + 2
    bmin = 0.0
    r = np.int64(-1)  # not the literal -1 (numba would compile a version for it)
    for i in range(m):
        if b[i] <= bmin and b[i] < 0.0:     # '<=': largest index among ties
            bmin = b[i]
            r = i
    if r < 0:                               # b >= 0: z = 0 solves the LCP
        for i in range(m):
            z[i] = 0.0
            w[i] = b[i]
            basis[i] = 0
        return STATUS_OK, 0
    a_norm, b_norm = _norms(A, b, m)
    for i in range(m):
        for j in range(m):
            T[i, j] = 0.0
            T[i, m + j] = -A[i, j]
        T[i, i] = 1.0
        T[i, cz0] = -1.0
        T[i, crhs] = b[i]
        basis[i] = i
    _lemke_pivot(T, m, ncol, r, cz0)
    leaving = basis[r]
    basis[r] = cz0
    it = 1
    status = STATUS_MAX_ITER
    while it < max_iter:
        enter = leaving + m if leaving < m else leaving - m
        dmax = 0.0
        for i in range(m):
            dmax = max(dmax, abs(T[i, enter]))
        piv_tol = _LEMKE_PIV_TOL * dmax
        # minimum ratio
        theta = np.inf
        for i in range(m):
            d = T[i, enter]
            if d > piv_tol:
                t = max(T[i, crhs], 0.0) / d
                theta = min(theta, t)
        if theta == np.inf:
            status = STATUS_NO_SOLUTION
            break
        tie = theta * (1.0 + _LEMKE_TIE_TOL)
        r = np.int64(-1)
        for i in range(m):
            d = T[i, enter]
            if d > piv_tol and max(T[i, crhs], 0.0) / d <= tie:
                if basis[i] == cz0:
                    r = i
                    break
                if r < 0 or _lemke_lex_less(T, m, i, d, r, T[r, enter]):
                    r = i
        _lemke_pivot(T, m, ncol, r, enter)
        leaving = basis[r]
        basis[r] = enter
        it += 1
        if leaving == cz0:
            status = STATUS_OK
            break
    # read the basic solution
    for i in range(m):
        z[i] = 0.0
    for i in range(m):
        v = basis[i]
        if m <= v < 2 * m:
            z[v - m] = T[i, crhs]
    # active-set flags (1 iff z_i basic) replace the basis indices
    for i in range(m):
        T[i, cz0] = 0.0
    for i in range(m):
        v = basis[i]
        if m <= v < 2 * m:
            T[v - m, cz0] = 1.0
    for i in range(m):
        basis[i] = 1 if T[i, cz0] != 0.0 else 0
    _clip_and_eval(A, b, m, z, w)
    if status == STATUS_OK:
        _lemke_polish(A, b, m, z, w, T, basis, a_norm, b_norm)
    return status, it


@kernel
def lcp_residual(A, b, m, z):
    """Relative complementarity residual of ``z`` (see :func:`complementarity_residual`);
    ``inf`` if ``z`` or ``w`` is not finite; ``0`` for ``m = 0``. No allocation."""
    return _residual_growth(A, b, m, z)[0]


@kernel
def lcp_growth(A, b, m, z):
    """Growth ``||A||_inf ||z||_inf / ||b||_inf`` of ``z`` (``inf`` for ``b = 0`` and
    ``A z != 0``-sized ``z``, or non-finite data); see :data:`W_ACCURACY`."""
    return _residual_growth(A, b, m, z)[1]


def max_growth(m: int) -> float:
    """Largest certified growth ``||A|| ||z|| / ||b||`` for size ``m``:
    ``W_ACCURACY / (m eps)`` (see :data:`W_ACCURACY`)."""
    return W_ACCURACY / (max(int(m), 1) * _EPS)


def murty_scratch_size(m: int) -> int:
    """Length of the float64 ``scratch`` of :func:`lcp_murty` for size ``m``: ``m*m + 4*m``."""
    return m * m + 4 * m


def lemke_tableau_shape(m: int) -> tuple[int, int]:
    """Minimum shape of the ``tableau`` of :func:`lcp_lemke`: ``(m, 2*m + 2)``."""
    return (m, 2 * m + 2)


def default_max_iter(m: int) -> int:
    """Default iteration limit of :func:`solve_lcp`: ``max(100, min(2**m, 100 m^2))``.

    ``2**m`` bounds the number of complementary bases (hence the pivots of both methods on a
    P-matrix); in practice both need about ``m`` pivots.
    """
    return max(100, min(2 ** min(m, 62), 100 * m * m))


# ----------------------------------------------------------------------------------------
# Python API
# ----------------------------------------------------------------------------------------

@dataclass(frozen=True)
class LCPSolution:
    """Solution of ``w = A z + b, 0 <= z ⟂ w >= 0`` [MB08, eq. (3)].

    Attributes
    ----------
    z : (m,) solution (``>= 0``).
    w : (m,) ``A z + b`` (``>= 0`` up to the residual).
    residual : relative complementarity residual, see :func:`complementarity_residual`.
    method : solver that produced the solution: ``"small"``, ``"murty"`` or ``"lemke"``
        (``"none"`` for ``m = 0``).
    iterations : pivots (``lemke``) or index-set flips (``murty``); 0 for ``small`` (closed
        form / enumeration, not counted).
    """

    z: np.ndarray
    w: np.ndarray
    residual: float
    method: str
    iterations: int


def _as_problem(A, b) -> tuple[np.ndarray, np.ndarray]:
    """Validate ``(A, b)``: ``A`` square ``(m, m)``, ``b`` ``(m,)``, all finite."""
    A = np.ascontiguousarray(A, dtype=np.float64)
    b = np.ascontiguousarray(b, dtype=np.float64)
    if A.ndim != 2 or A.shape[0] != A.shape[1]:
        raise ShapeError(
            f"A must be a square matrix of shape (m, m), got shape {A.shape}. Pass the "
            f"Delassus matrix of the m active constraints (for a scalar problem use "
            f"[[a]])."
        )
    m = A.shape[0]
    if b.shape != (m,):
        raise ShapeError(
            f"b must have shape ({m},) to match A of shape {A.shape}, got shape {b.shape}. "
            f"Pass a 1-D vector with one entry per constraint (use np.ravel(b) for a "
            f"column vector)."
        )
    for name, arr in (("A", A), ("b", b)):
        bad = ~np.isfinite(arr)
        if bad.any():
            idx = [tuple(int(k) for k in ix) if arr.ndim > 1 else int(ix[0])
                   for ix in np.argwhere(bad)[:10]]
            raise NonFiniteError(
                f"{name} must be finite, got {int(bad.sum())} non-finite entries (NaN/inf) "
                f"at indices {idx}. Check the upstream computation (mass matrix, gap "
                f"Jacobian, free velocity) for a division by zero or an overflow."
            )
    return A, b


def complementarity_residual(A, b, z) -> float:
    """Scale-invariant complementarity residual of ``z`` for the LCP ``(A, b)`` [MB08, eq. (2)].

    With ``w = A z + b``, ``s_w = max(||b||_inf, ||A||_inf ||z||_inf)`` (the scale of the
    terms of ``w``) and ``s_z = ||z||_inf``::

        r = max_i max( max(-w_i, 0) / s_w,          w >= 0
                       max(-z_i, 0) / s_z,          z >= 0
                       |z_i w_i| / (s_z s_w) )      z_i w_i = 0 (so z^T w = 0)

    (``||A||_inf`` is the maximum absolute row sum; a term whose numerator is 0 counts 0).
    ``r = 0`` iff ``z`` solves the LCP. Every term has the units of its own quantity, so
    ``r`` is unchanged when ``(A, b)`` is multiplied by ``c > 0`` (``z`` unchanged, ``w``
    times ``c``) or ``A`` divided by ``c`` (``z`` times ``c``): no floor at 1, so tiny and
    huge problems are measured alike. Returns ``inf`` if ``z`` or ``w`` is not finite and
    ``0.0`` for ``m = 0``. A small residual alone does not certify a huge ``z`` (a singular
    problem without solution has near-solutions of size ``||b|| / (eps ||A||)``): see
    :data:`W_ACCURACY` and :func:`solve_lcp`.

    Parameters
    ----------
    A : (m, m);  b : (m,);  z : (m,).
    """
    A, b = _as_problem(A, b)
    m = b.shape[0]
    z = np.ascontiguousarray(z, dtype=np.float64)
    if z.shape != (m,):
        raise ShapeError(f"z must have shape ({m},) to match A of shape {A.shape}, got "
                         f"shape {z.shape}.")
    if m == 0:
        return 0.0
    return float(lcp_residual(A, b, m, z))


def _within_norm_bound(A: np.ndarray, b: np.ndarray, z: np.ndarray) -> bool:
    """``||z||_2 <= 2 ||b||_2 / mu`` with ``mu`` the smallest eigenvalue of ``(A + A^T) / 2``
    when it is positive (every solution satisfies ``mu ||z||^2 <= z^T A z = -b^T z <=
    ||z|| ||b||`` without the factor 2); True when ``A`` is not positive definite.
    Evaluated on normalised data (logarithms of the scales), so that no scale overflows."""
    alpha = float(np.abs(A).max())
    beta = float(np.abs(b).max())
    zeta = float(np.abs(z).max())
    if zeta == 0.0:
        return True
    if alpha == 0.0 or beta == 0.0:
        return False           # b = 0 (or A = 0 with b != 0): a solution of P-LCP is z = 0
    Ah = A / alpha
    mu = float(np.linalg.eigvalsh(0.5 * (Ah + Ah.T))[0])
    if not mu > A.shape[0] * _EPS:
        return True
    lhs = np.log(zeta) + np.log(np.linalg.norm(z / zeta))
    rhs = np.log(2.0) + np.log(beta) - np.log(alpha) + np.log(np.linalg.norm(b / beta)) \
        - np.log(mu)
    return bool(lhs <= rhs)


def _pow2_exponent(x: float) -> int:
    """The exponent ``k`` of the power of two ``2**k`` nearest ``x > 0`` (0 for x = 0)."""
    return int(np.frexp(x)[1]) - 1 if x > 0.0 else 0


def _run_kernel(name: str, A: np.ndarray, b: np.ndarray, max_iter: int):
    """Run one kernel on a validated problem; returns ``(z, w, status, iterations)``.

    The kernel sees the problem scaled to ``||A||_inf ~ ||b||_inf ~ 1`` by powers of two
    (exact in floating point): ``LCP(A / 2**a, b / 2**c)`` has the solution ``z 2**(a-c)``,
    so no kernel tolerance depends on the units of ``A`` and ``b``."""
    ea = _pow2_exponent(float(np.abs(A).sum(axis=1).max()))
    eb = _pow2_exponent(float(np.abs(b).max()))
    z, w, status, iterations = _run_scaled_kernel(name, np.ldexp(A, -ea), np.ldexp(b, -eb),
                                                  max_iter)
    z = np.ldexp(z, eb - ea)
    w = A @ z + b if np.all(np.isfinite(z)) else np.ldexp(w, eb)
    return z, w, status, iterations


def _run_scaled_kernel(name: str, A: np.ndarray, b: np.ndarray, max_iter: int):
    m = b.shape[0]
    z = np.zeros(m)
    w = np.zeros(m)
    if name == "small":
        status = lcp_small(A, b, m, z, w, np.zeros(SMALL_SCRATCH))
        iterations = 0
    elif name == "murty":
        status, iterations = lcp_murty(A, b, m, z, w, np.zeros(murty_scratch_size(m)),
                                       np.zeros(m, dtype=np.int64), max_iter)
    else:
        status, iterations = lcp_lemke(A, b, m, z, w, np.zeros(lemke_tableau_shape(m)),
                                       np.zeros(m, dtype=np.int64), max_iter)
    return z, w, int(status), int(iterations)


def _check_method(method) -> str:
    if not isinstance(method, str) or method not in METHODS:
        close = difflib.get_close_matches(str(method), METHODS, n=1)
        hint = f" Did you mean {close[0]!r}?" if close else ""
        raise ValueError(f"Unknown LCP method {method!r}; valid methods are "
                         f"{', '.join(repr(x) for x in METHODS)}.{hint}")
    return method


def solve_lcp(A, b, *, method: str = "auto", tol: float = CERT_TOL,
              max_iter: int | None = None) -> LCPSolution:
    """Solve ``w = A z + b, 0 <= z ⟂ w >= 0`` [MB08, Definition 1, eq. (2)-(3)].

    Parameters
    ----------
    A : (m, m) array_like, finite (a P-matrix for a unique solution, e.g. the symmetric
        positive definite Delassus matrix).
    b : (m,) array_like, finite.
    method : ``"auto"`` (default), ``"small"`` (``m <= SMALL_MAX``), ``"murty"``,
        ``"lemke"``. ``"auto"`` tries ``small``, then ``lemke``, then ``murty`` for
        ``m <= SMALL_MAX``, and ``lemke`` then ``murty`` otherwise, returning the first
        certified result.
    tol : accepted relative residual (:func:`complementarity_residual`), ``> 0``.
    max_iter : iteration limit of ``murty`` / ``lemke``; default
        :func:`default_max_iter` ``(m)``.

    Returns
    -------
    LCPSolution
        A kernel's result is accepted (certified) iff all of:

        * its status is ``STATUS_OK`` (a result the solver itself reports as failed is
          never returned, whatever its residual);
        * its scale-invariant residual (:func:`complementarity_residual`) is ``<= tol``;
        * its growth ``||A|| ||z|| / ||b||`` is at most :func:`max_growth` ``(m)`` (the
          rounding error of ``A z + b`` stays below ``W_ACCURACY ||b||``, see
          :data:`W_ACCURACY`);
        * when ``(A + A^T) / 2`` is positive definite with smallest eigenvalue ``mu``,
          ``||z||_2 <= 2 ||b||_2 / mu`` (every exact solution satisfies it without the
          factor 2).

    Raises
    ------
    ShapeError, NonFiniteError
        Bad ``A`` or ``b``.
    ValueError
        Unknown ``method`` (with the closest valid name), ``"small"`` with
        ``m > SMALL_MAX``, bad ``tol`` or ``max_iter``.
    LCPError
        No solver produced a certified result (no solution, or one that cannot be
        certified in float64); carries the best residual, the method and ``m``.
    """
    method = _check_method(method)
    A, b = _as_problem(A, b)
    m = b.shape[0]
    if isinstance(tol, bool) or not (isinstance(tol, (int, float, np.floating))
                                     and np.isfinite(tol) and tol > 0):
        raise ValueError(f"tol must be a finite number > 0, got {tol!r}; the default is "
                         f"{CERT_TOL:g}.")
    if max_iter is None:
        max_iter = default_max_iter(m)
    elif isinstance(max_iter, bool) or not isinstance(max_iter, (int, np.integer)) \
            or max_iter < 1:
        raise ValueError(f"max_iter must be an integer >= 1 or None, got {max_iter!r}.")
    if method == "small" and m > SMALL_MAX:
        raise ValueError(
            f"method='small' handles m <= {SMALL_MAX} constraints, got m = {m}. Use "
            f"method='lemke', 'murty' or 'auto' for larger problems."
        )
    if m == 0:
        return LCPSolution(np.zeros(0), np.zeros(0), 0.0, "none" if method == "auto"
                           else method, 0)
    if method == "auto":
        chain = ("small", "lemke", "murty") if m <= SMALL_MAX else ("lemke", "murty")
    else:
        chain = (method,)
    g_max = max_growth(m)
    attempts = []
    for name in chain:
        z, w, status, iterations = _run_kernel(name, A, b, int(max_iter))
        residual = float(lcp_residual(A, b, m, z))
        growth = float(lcp_growth(A, b, m, z))
        if status == STATUS_OK and residual <= tol and growth <= g_max \
                and _within_norm_bound(A, b, z):
            return LCPSolution(z, w, residual, name, iterations)
        if status != STATUS_OK:
            why = STATUS_MESSAGES[status]
        elif residual > tol:
            why = f"residual {residual:.3e} > tol"
        elif growth > g_max:
            why = (f"z too large to certify: ||A|| ||z|| / ||b|| = {growth:.3e} > "
                   f"{g_max:.3e}")
        else:
            why = "z too large: ||z||_2 > 2 ||b||_2 / lambda_min((A + A^T) / 2)"
        attempts.append((residual, name, why, iterations))
    best = min(attempts, key=lambda a: a[0])
    tried = "; ".join(
        f"{name}: {why} after {iterations} iterations (residual {residual:.3e})"
        for residual, name, why, iterations in attempts)
    others = [x for x in METHODS[1:] if x not in chain and not (x == "small" and m > SMALL_MAX)]
    try_other = f"try method={' or '.join(repr(x) for x in others)}, " if others else ""
    raise LCPError(
        f"LCP of size m={m} not solved by method={method!r} to tol={tol:.1e} ({tried}); "
        f"best relative residual {best[0]:.3e}. A unique solution exists for every b only "
        f"if A is a P-matrix (e.g. a symmetric positive definite Delassus matrix of "
        f"independent constraints) [MB08, Definition 1]: check A for dependent or "
        f"redundant constraints (a singular A may have no solution); otherwise "
        f"{try_other}increase max_iter (now {max_iter}) or loosen tol.",
        residual=best[0], method=method, size=m,
    )


def _as_problem_batch(A, b) -> tuple[np.ndarray, np.ndarray, bool]:
    A = np.asarray(A, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    if A.ndim == 2:
        A, b = _as_problem(A, b)
        return A[None], b[None], False
    if A.ndim != 3 or A.shape[1] != A.shape[2] or b.shape != A.shape[:2]:
        raise ShapeError(
            f"enumerate_lcp takes A of shape (m, m) with b (m,), or a stack A (N, m, m) "
            f"with b (N, m); got A {A.shape} and b {b.shape}."
        )
    if not (np.all(np.isfinite(A)) and np.all(np.isfinite(b))):
        raise NonFiniteError("A and b must be finite; got NaN/inf entries. Check the "
                             "generator of the problems.")
    return A, b, True


def enumerate_lcp(A, b, *, accept: float = 1e-8) -> np.ndarray:
    """Brute-force LCP oracle over all ``2**m`` complementary index sets (for tests).

    For every index set ``J`` the complementary basic solution ``A_JJ z_J = -b_J``,
    ``z_i = 0`` (``i`` not in ``J``) is computed with ``numpy.linalg``; the set with the
    smallest relative violation ``max(0, -z_J, -w_notJ) / max(||b||, ||A|| ||z||)`` wins;
    a set whose ``z`` is too large to certify (growth above :func:`max_growth`, see
    :data:`W_ACCURACY`) does not count. Vectorised over a stack of problems.

    Parameters
    ----------
    A : (m, m) or (N, m, m);  b : (m,) or (N, m).
    accept : largest accepted relative violation of the winning set.

    Returns
    -------
    z : (m,) or (N, m), clipped to ``>= 0``.

    Raises
    ------
    LCPError
        If for some problem no index set has violation ``<= accept`` (no solution).
    """
    A, b, batched = _as_problem_batch(A, b)
    n_prob, m = b.shape
    best_v = np.full(n_prob, np.inf)
    best_z = np.zeros((n_prob, m))
    a_norm = np.abs(A).sum(axis=2).max(axis=1) if m else np.zeros(n_prob)
    b_norm = np.abs(b).max(axis=1) if m else np.zeros(n_prob)
    for mask in range(1 << m):
        inside = np.array([(mask >> i) & 1 == 1 for i in range(m)], dtype=bool)
        J = np.flatnonzero(inside)
        z = np.zeros((n_prob, m))
        ok = np.ones(n_prob, dtype=bool)
        if J.size:
            AJJ = A[:, J][:, :, J]
            rhs = -b[:, J]
            try:
                z[:, J] = np.linalg.solve(AJJ, rhs[..., None])[..., 0]
            except np.linalg.LinAlgError:
                for k in range(n_prob):
                    try:
                        z[k, J] = np.linalg.solve(AJJ[k], rhs[k])
                    except np.linalg.LinAlgError:
                        ok[k] = False
        w = np.einsum("kij,kj->ki", A, z) + b
        neg = np.maximum(np.where(inside, -z, -w), 0.0).max(axis=1) if m else np.zeros(n_prob)
        scale = np.maximum(b_norm, a_norm * np.abs(z).max(axis=1, initial=0.0))
        with np.errstate(divide="ignore", invalid="ignore"):
            v = np.where(neg == 0.0, 0.0, neg / scale)
        # a z too large to certify (see W_ACCURACY) is not a solution
        certifiable = a_norm * np.abs(z).max(axis=1, initial=0.0) <= max_growth(m) * b_norm
        v = np.where(ok & certifiable & np.isfinite(v) & np.all(np.isfinite(z), axis=1), v,
                     np.inf)
        better = v < best_v
        best_v[better] = v[better]
        best_z[better] = z[better]
    failed = np.flatnonzero(~(best_v <= accept))
    if failed.size:
        k = int(failed[0])
        raise LCPError(
            f"enumerate_lcp: no complementary index set solves problem {k} of {n_prob} "
            f"(size m={m}); least relative violation {best_v[k]:.3e} > accept={accept:.1e}. "
            f"A is probably not a P-matrix.",
            residual=float(best_v[k]), method="enumerate", size=m,
        )
    best_z = np.maximum(best_z, 0.0)
    return best_z if batched else best_z[0]


# ----------------------------------------------------------------------------------------
# The fallbacks of the simulator's step, called through a pointer (sim.entries)
# ----------------------------------------------------------------------------------------
# The step solves its LCP with the inlined closed forms (m = 1, 2: every step of the
# scenarios); Murty, the enumeration and Lemke's method run only when those do not apply
# or fail certification. Called through pointers, they are compiled once, not linked into
# every entry point that steps the simulator (docs/compile.md).

def _small_general_entry(m, A_ptr, A_rows, A_cols, b_ptr, n_b, z_ptr, n_z, w_ptr, n_w,
                         s_ptr, n_s):
    return _lcp_small_general(pointer_view(A_ptr, (A_rows, A_cols)),
                              pointer_view(b_ptr, (n_b,)), m, pointer_view(z_ptr, (n_z,)),
                              pointer_view(w_ptr, (n_w,)), pointer_view(s_ptr, (n_s,)))


def _lemke_entry(m, A_ptr, A_rows, A_cols, b_ptr, n_b, z_ptr, n_z, w_ptr, n_w, T_ptr,
                 T_rows, T_cols, basis_ptr, n_basis, max_iter):
    status, _iterations = lcp_lemke(pointer_view(A_ptr, (A_rows, A_cols)),
                                    pointer_view(b_ptr, (n_b,)), m,
                                    pointer_view(z_ptr, (n_z,)), pointer_view(w_ptr, (n_w,)),
                                    pointer_view(T_ptr, (T_rows, T_cols)),
                                    pointer_view(basis_ptr, (n_basis,)), max_iter)
    return status


_F1, _F2, _I1 = (types.float64, 1), (types.float64, 2), (types.int64, 1)
#: ``status = small_general_call(m, A, b, z, w, scratch)``: :func:`_lcp_small_general`.
SMALL_GENERAL_ENTRY = PointerEntry(
    "complementarity_gym_lcp_small_general_v1",
    flat_signature("i8", _F2, _F1, _F1, _F1, _F1), _small_general_entry, STATUS_UNAVAILABLE)
#: ``status = lemke_call(m, A, b, z, w, tableau, basis, max_iter)``: :func:`lcp_lemke`.
LEMKE_ENTRY = PointerEntry(
    "complementarity_gym_lcp_lemke_v1",
    flat_signature("i8", _F2, _F1, _F1, _F1, _F2, _I1, "i8"), _lemke_entry,
    STATUS_UNAVAILABLE)
small_general_call = SMALL_GENERAL_ENTRY.caller
lemke_call = LEMKE_ENTRY.caller


_LCP_ENTRIES = (SMALL_GENERAL_ENTRY, LEMKE_ENTRY)
_BACKGROUND = BackgroundCompile("sim.lcp:load_lcp_entries", priority=5)


def lcp_entries_loaded() -> bool:
    return SMALL_GENERAL_ENTRY.loaded and LEMKE_ENTRY.loaded


def load_lcp_entries() -> None:
    """Compile (or load from the cache) the step's LCP fallbacks and publish them to the
    compiled code of this process. The simulator calls this before it steps (it starts
    their background compile, :func:`prepare_lcp_entries`, when it builds a system); fast
    once loaded. After :func:`prepare_lcp_entries` it first waits for
    the background compile, so that the load is a cache hit."""
    if lcp_entries_loaded():
        return
    if _BACKGROUND.running:
        _BACKGROUND.wait("the LCP fallback solvers")
    for entry in _LCP_ENTRIES:
        entry.load()


def prepare_lcp_entries() -> bool:
    """Make the fallbacks loadable without waiting for their compile: load them when
    numba's cache has them (milliseconds); on a cold cache, compile them in a background
    process (:class:`sim.entries.BackgroundCompile`) while this process compiles the
    closed loop, and let :func:`load_lcp_entries` load them before the first step.
    Returns whether they are loaded now."""
    if lcp_entries_loaded():
        return True
    if not _BACKGROUND.started:
        if all(entry.is_cached() for entry in _LCP_ENTRIES) or not _BACKGROUND.enabled():
            load_lcp_entries()
            return True
        _BACKGROUND.start()
    return lcp_entries_loaded()


def lcp_entries_pending() -> bool:
    """A background compile of the fallbacks is running (a system built now defers their
    load to its first step)."""
    return not lcp_entries_loaded() and _BACKGROUND.running
