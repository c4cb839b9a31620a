"""Coulomb friction at the walls: the frictional Moreau–Jean step as one LCP (issue 17).

A wall ``i`` with ``Wall(mu=mu_i)``, ``mu_i > 0``, adds a tangential impulse to the impact
law of :func:`sim.integrator.mj_step`. Its tangent is the normal turned by +90°,
``t_i = (-n_y, n_x)`` (for the floor ``n = (0, 1)``: ``t = (-1, 0)``, along -x), the
tangential velocity ``ydot_t = H_t^T v`` with ``H_t = J^T t_i`` [m/s], and ``P_t`` the
tangential impulse along ``t_i`` [N s]. In the plane the Coulomb cone ``|P_t| <= mu P_n``
has two edges, so the velocity-level law is an exact LCP (Stewart & Trinkle 1996;
Anitescu & Potra 1997; Acary & Brogliato 2008, §13.3), per frictional contact ::

    0 <= P_n  ⟂  w_n = ydot_n^{k+1} + e ydot_n^k (the normal law of mj_step)  >= 0
    P_t = beta_+ - beta_-
    0 <= beta_+  ⟂   ydot_t^{k+1} + sigma  >= 0
    0 <= beta_-  ⟂  -ydot_t^{k+1} + sigma  >= 0
    0 <= sigma   ⟂  mu P_n - beta_+ - beta_-  >= 0

``sigma`` is ``|ydot_t^{k+1}|`` while the contact slides. With ``v^{k+1} = v_free +
M^{-1} (H_n P_n + H_t P_t)`` (``W^{-1}`` with the θ-method) this is ``w = A z + b`` of size
``K = p + 3 p_f`` (``p`` active walls, ``p_f`` of them frictional), ``z = (P_n (p), beta_+
(p_f), beta_- (p_f), sigma / s (p_f))`` and ::

        [ A_nn   A_nt  -A_nt   0  ]        [ b_n       ]
    A = [ A_tn   A_tt  -A_tt   S  ]    b = [ ydot_t^f  ]      A_xy = H_x^T M^{-1} H_y
        [-A_tn  -A_tt   A_tt   S  ]        [ -ydot_t^f ]      ydot_t^f = H_t^T v_free
        [ S mu  -S     -S      0  ]        [ 0         ]

with ``S = diag(s_c)``, ``s_c = (A_tt)_cc`` (``sigma`` and its row are scaled by the
tangential Delassus term so that every block has the units of ``A``; the complementarity
products are unchanged). ``b_n`` is exactly the normal right-hand side of the frictionless
step, so every option of the impact law (restitution, ``persistent_plastic``,
``contact_gap_rate``, ``restitution_threshold``) acts on the normal rows as without
friction. ``A`` is not a P-matrix: the LCP may have several solutions (Painlevé-type
configurations; Stewart 1998) but always has one, and Lemke's method computes one
(Anitescu & Potra 1997).

The solver (:func:`friction_impulses`): the *contact mode* of each wall (no contact,
stick, slip along ±t) of the previous step is a guess of the answer; it fixes a linear
system of at most ``p + p_f`` unknowns, solved directly. The guess is kept only if it is a
certified answer of the whole LCP (:func:`sim.lcp.lcp_certified`, the scale-invariant
acceptance of the frictionless step); otherwise the lexicographic Lemke method
(:func:`sim.lcp.lcp_lemke`) solves it and its answer is certified the same way. A contact
that keeps its mode (a sustained slide or stick) therefore costs one small solve.

These kernels are ordinary compiled functions (``@njit(cache=True)``, not inlined):
:func:`sim.integrator.mj_step` calls them only when a wall with ``mu > 0`` is in the index
set, so the frictionless step runs the code it ran before friction existed.

docs/friction.md has the formulation, the tests' closed forms and the references.
"""

from __future__ import annotations

from collections import namedtuple
from enum import IntEnum

import numpy as np
from numba import njit

from sim.lcp import CERT_TOL, lcp_certified, lcp_lemke
from sim.linalg import cholesky_solve


class Slip(IntEnum):
    """Contact state of a wall in :attr:`sim.StepReport.slip` (``rep.slip[i]``)."""

    #: no frictional contact force this step (no contact, ``P_n = 0``, or ``mu = 0``)
    NONE = 0
    #: sticking: ``P_n > 0``, ``ydot_t^{k+1} = 0``, ``|P_t| <= mu P_n``
    STICK = 1
    #: sliding along +t: ``ydot_t^{k+1} > 0``, ``P_t = -mu P_n``
    SLIP_POS = 2
    #: sliding along -t: ``ydot_t^{k+1} < 0``, ``P_t = +mu P_n``
    SLIP_NEG = 3


#: Workspace of the frictional step (views into the simulator's buffers; ``mm = max(m, 1)``,
#: ``K = 4 mm`` the largest LCP, ``R = 2 mm`` the largest guessed system):
#:
#: * ``Ht`` (n, mm): tangential Jacobians ``J^T t_i`` of the frictional contacts (column c);
#: * ``MinvHt`` (n, mm): ``M^{-1} Ht`` (``W^{-1} Ht`` with the θ-method);
#: * ``A`` (K, K), ``b``, ``z``, ``w`` (K,): the LCP; ``tableau`` (K, 2K + 2) and ``basis``
#:   (K,) int: Lemke's work arrays;
#: * ``G`` (R, R + 1): the linear system of a guessed contact mode (right-hand side in the
#:   last column); ``x`` (R,) its solution; ``perm`` (R,) int its column order;
#: * ``cols`` (2 mm,) int: column of ``P_n`` of active wall a (``[a]``) and of ``P_t`` of
#:   frictional contact c (``[mm + c]``) in ``G``, -1 if not an unknown;
#: * ``contact_of`` (mm,) int: active index ``a`` of frictional contact ``c``;
#: * ``mode`` (mm,) int: :class:`Slip` of active wall ``a`` (guessed, then solved);
#: * ``scale`` (mm,): ``s_c``; ``vt`` (mm,): ``ydot_t^{k+1}`` of contact ``c`` [m/s];
#: * ``P_t`` (mm,): the tangential impulse of active wall ``a`` [N s] (the report is
#:   written from it only after the step succeeded);
#: * ``state`` (4,) int: ``[STATE_WRITTEN]`` 1 while the report holds a frictional step's
#:   ``P_t`` and ``slip``; ``[STATE_K]``, ``[STATE_P]``, ``[STATE_PF]`` the sizes ``K``,
#:   ``p``, ``p_f`` of the last frictional LCP. (The kernels pass sizes through this
#:   array, not as integer arguments: numba would compile a kernel called with an integer
#:   counter once more for its literal initial value.)
FrictionWork = namedtuple(
    "FrictionWork",
    ["Ht", "MinvHt", "A", "b", "z", "w", "tableau", "basis", "G", "x", "perm", "cols",
     "contact_of", "mode", "scale", "vt", "P_t", "state"],
)
STATE_WRITTEN, STATE_K, STATE_P, STATE_PF = 0, 1, 2, 3
STATE_SIZE = 4

#: Lemke's pivot limit in the frictional step (a few times K in practice).
FRICTION_LEMKE_MAX_ITER = 1000
#: A pivot of the guessed system counts as zero below this fraction of its largest entry:
#: the unknowns left are set to 0 (statically indeterminate friction, e.g. a two-link arm
#: in a corner, where both tangential velocities vanish with the normal ones); the
#: certification of the whole LCP decides whether that answer holds.
GUESS_PIVOT_TOL = 1e-12

FRICTION_OK = 0
FRICTION_FAILED = 1


def friction_lcp_size(p: int, p_f: int) -> int:
    """Size ``K = p + 3 p_f`` of the frictional LCP with ``p`` active walls, ``p_f`` of
    them frictional."""
    return p + 3 * p_f


@njit(cache=True, _nrt=False)
def _guess_answer(mu, idx, fw):
    """The LCP answer ``fw.z`` of the contact modes in ``fw.mode`` (sizes in ``fw.state``).

    Each active wall in contact (mode != NONE) has an unknown ``P_n`` with ``w_n = 0``; a
    sticking contact an unknown ``P_t`` with ``ydot_t^{k+1} = 0``; a sliding one ``P_t =
    -/+ mu P_n``. The linear system (at most ``p + p_f`` unknowns) is solved by Gaussian
    elimination with complete pivoting; unknowns whose pivot falls below
    ``GUESS_PIVOT_TOL`` times the largest entry are set to 0 (a basic solution of a
    rank-deficient system). The caller certifies the answer.
    """
    A, b, z, G, x, perm = fw.A, fw.b, fw.z, fw.G, fw.x, fw.perm
    cols, mode, contact_of = fw.cols, fw.mode, fw.contact_of
    p = fw.state[STATE_P]
    nf = fw.state[STATE_PF]
    mm = contact_of.shape[0]
    r = 0
    for a in range(p):
        if mode[a] != Slip.NONE:
            cols[a] = r
            r += 1
        else:
            cols[a] = -1
    for c in range(nf):
        if mode[contact_of[c]] == Slip.STICK:
            cols[mm + c] = r
            r += 1
        else:
            cols[mm + c] = -1
    for i in range(r):
        for j in range(r + 1):
            G[i, j] = 0.0
    # equations: w_n[a] = 0 of the walls in contact, ydot_t[c] = 0 of the sticking
    # contacts (LCP rows a and p + c): A[row, a2] P_n[a2] + A[row, p + c] P_t[c] = -b[row]
    for row in range(p + nf):
        ge = cols[row] if row < p else cols[mm + row - p]
        if ge < 0:
            continue
        G[ge, r] = -b[row]
        for a2 in range(p):
            if cols[a2] >= 0:
                G[ge, cols[a2]] += A[row, a2]
        for c in range(nf):
            a2 = contact_of[c]
            md = mode[a2]
            if md == Slip.STICK:
                G[ge, cols[mm + c]] += A[row, p + c]
            elif md == Slip.SLIP_POS:
                G[ge, cols[a2]] -= mu[idx[a2]] * A[row, p + c]
            elif md == Slip.SLIP_NEG:
                G[ge, cols[a2]] += mu[idx[a2]] * A[row, p + c]
    # complete pivoting, rank-revealing
    for j in range(r):
        perm[j] = j
    big0 = 0.0
    for i in range(r):
        for j in range(r):
            big0 = max(big0, abs(G[i, j]))
    rank = r
    for k in range(r):
        pi = k
        pj = k
        big = 0.0
        for i in range(k, r):
            for j in range(k, r):
                if abs(G[i, j]) > big:
                    big = abs(G[i, j])
                    pi = i
                    pj = j
        if not big > GUESS_PIVOT_TOL * big0:
            rank = k
            break
        if pi != k:
            for j in range(r + 1):
                t = G[k, j]
                G[k, j] = G[pi, j]
                G[pi, j] = t
        if pj != k:
            for i in range(r):
                t = G[i, k]
                G[i, k] = G[i, pj]
                G[i, pj] = t
            t2 = perm[k]
            perm[k] = perm[pj]
            perm[pj] = t2
        inv = 1.0 / G[k, k]
        for i in range(k + 1, r):
            f = G[i, k] * inv
            if f != 0.0:
                for j in range(k + 1, r + 1):
                    G[i, j] -= f * G[k, j]
    for j in range(r):
        x[j] = 0.0
    for k in range(rank - 1, -1, -1):
        s = G[k, r]
        for j in range(k + 1, rank):
            s -= G[k, j] * x[perm[j]]
        x[perm[k]] = s / G[k, k]
    # z = (P_n, beta_+, beta_-, sigma / s)
    for a in range(p):
        z[a] = x[cols[a]] if cols[a] >= 0 else 0.0
    for c in range(nf):
        a2 = contact_of[c]
        md = mode[a2]
        pt = 0.0
        if md == Slip.STICK:
            pt = x[cols[mm + c]]
        elif md == Slip.SLIP_POS:
            pt = -mu[idx[a2]] * z[a2]
        elif md == Slip.SLIP_NEG:
            pt = mu[idx[a2]] * z[a2]
        z[p + c] = pt if pt > 0.0 else 0.0
        z[p + nf + c] = -pt if pt < 0.0 else 0.0
    # sigma = |ydot_t^{k+1}|, the least sigma that the beta rows admit
    for c in range(nf):
        vt = b[p + c]
        for j in range(p + 2 * nf):
            vt += A[p + c, j] * z[j]
        z[p + 2 * nf + c] = abs(vt) / fw.scale[c]


@njit(cache=True, _nrt=False)
def friction_impulses(normal, mu, active, idx, J, H, MinvH, A_n, b_n, z_n, L, W, piv, f,
                      theta_method, slip_prev, v_free, v_new, fw):
    """The impulses of a step whose index set holds a wall with ``mu > 0``.

    Called by :func:`sim.integrator.mj_step` once it has built, for the active walls
    ``idx`` (in the order of the flags ``active``), the gap Jacobians ``H`` (n, m), ``J``
    (2, n), ``MinvH = M^{-1} H_a`` (or ``W^{-1} H_a``), the normal Delassus matrix ``A_n``
    and the impact law's normal right-hand side ``b_n``. ``L`` is the Cholesky factor of
    ``M``; with ``theta_method``, ``W``/``piv`` the LU factors of the θ-method's matrix;
    ``f`` (n,) is scratch. Builds the frictional LCP (module docstring) in ``fw`` (a
    :data:`FrictionWork`), tries the previous step's contact modes (``slip_prev``, the
    report's ``slip``), else lexicographic Lemke, and certifies the answer. On success
    writes the normal impulses into ``z_n`` (mj_step applies them), adds the tangential
    ones ``M^{-1} H_t P_t`` to ``v_new`` (n,), and leaves ``P_t`` and the modes of the
    active walls in ``fw.P_t`` / ``fw.mode`` for :func:`friction_report`. Returns
    ``FRICTION_OK`` or ``FRICTION_FAILED`` (no certified answer). No allocation.
    """
    Ht, MinvHt, A, b, z = fw.Ht, fw.MinvHt, fw.A, fw.b, fw.z
    contact_of, mode, scale = fw.contact_of, fw.mode, fw.scale
    n = v_free.shape[0]
    m = active.shape[0]
    p = 0
    for i in range(m):
        if active[i] != 0:
            p += 1
    # frictional contacts c = 0..nf-1 (active index contact_of[c]), H_t = J^T t_i and
    # M^{-1} H_t (W^{-1} H_t with the θ-method)
    nf = 0
    for a in range(p):
        i = idx[a]
        if mu[i] > 0.0:
            contact_of[nf] = a
            tx = -normal[i, 1]
            ty = normal[i, 0]
            for k in range(n):
                Ht[k, nf] = J[0, k] * tx + J[1, k] * ty
            nf += 1
    for c in range(nf):
        for k in range(n):
            f[k] = Ht[k, c]
        if theta_method:
            for r in range(n):              # forward and back substitution, LU of W
                s = f[piv[r]]
                for k in range(r):
                    s -= W[r, k] * MinvHt[k, c]
                MinvHt[r, c] = s
            for r in range(n - 1, -1, -1):
                s = MinvHt[r, c]
                for k in range(r + 1, n):
                    s -= W[r, k] * MinvHt[k, c]
                MinvHt[r, c] = s / W[r, r]
        else:
            cholesky_solve(L, f, f, n)
            for k in range(n):
                MinvHt[k, c] = f[k]
    K = p + 3 * nf
    fw.state[STATE_K] = K
    fw.state[STATE_P] = p
    fw.state[STATE_PF] = nf
    for r in range(K):
        for c in range(K):
            A[r, c] = 0.0
    # normal rows: [A_nn, A_nt, -A_nt, 0], b_n of the impact law
    for a in range(p):
        i = idx[a]
        b[a] = b_n[a]
        for a2 in range(p):
            A[a, a2] = A_n[a, a2]
        for c in range(nf):
            s = 0.0
            for k in range(n):
                s += H[k, i] * MinvHt[k, c]
            A[a, p + c] = s
            A[a, p + nf + c] = -s
    # tangential rows: +-[A_tn, A_tt, -A_tt] + S sigma, b = +-H_t^T v_free
    for c in range(nf):
        vt = 0.0
        for k in range(n):
            vt += Ht[k, c] * v_free[k]
        b[p + c] = vt
        b[p + nf + c] = -vt
        b[p + 2 * nf + c] = 0.0
        for a2 in range(p):
            s = 0.0
            for k in range(n):
                s += Ht[k, c] * MinvH[k, a2]
            A[p + c, a2] = s
            A[p + nf + c, a2] = -s
        for c2 in range(nf):
            s = 0.0
            for k in range(n):
                s += Ht[k, c] * MinvHt[k, c2]
            A[p + c, p + c2] = s
            A[p + c, p + nf + c2] = -s
            A[p + nf + c, p + c2] = -s
            A[p + nf + c, p + nf + c2] = s
    # sigma's column and the friction-cone rows S (mu P_n - beta_+ - beta_-)
    for c in range(nf):
        s_c = A[p + c, p + c]
        if not s_c > 0.0:           # a tangent the arm cannot move along (singular posture)
            s_c = 1.0
        scale[c] = s_c
        a = contact_of[c]
        A[p + c, p + 2 * nf + c] = s_c
        A[p + nf + c, p + 2 * nf + c] = s_c
        A[p + 2 * nf + c, a] = s_c * mu[idx[a]]
        A[p + 2 * nf + c, p + c] = -s_c
        A[p + 2 * nf + c, p + nf + c] = -s_c
    # the guess: each frictional wall keeps the previous step's mode; a wall that had
    # none is in contact if its normal law is violated at P = 0, sliding along its free
    # tangential velocity (a frictionless wall: STICK here means "in contact")
    for a in range(p):
        mode[a] = Slip.STICK if b[a] < 0.0 else Slip.NONE
    for c in range(nf):
        a = contact_of[c]
        prev = slip_prev[idx[a]]
        if prev != Slip.NONE:
            mode[a] = prev
        elif mode[a] != Slip.NONE:
            if b[p + c] > 0.0:
                mode[a] = Slip.SLIP_POS
            elif b[p + c] < 0.0:
                mode[a] = Slip.SLIP_NEG
    _guess_answer(mu, idx, fw)
    # accept the guess if it is certified, else Lemke's answer if it is
    for attempt in range(2):
        if attempt == 1:
            status, _it = lcp_lemke(A, b, K, z, fw.w, fw.tableau, fw.basis,
                                    FRICTION_LEMKE_MAX_ITER)
            if status != 0:
                return FRICTION_FAILED
        if lcp_certified(A, b, K, z, CERT_TOL):
            break
        if attempt == 1:
            return FRICTION_FAILED
    # the answer: normal impulses to mj_step, tangential ones into v_new, modes
    for a in range(p):
        z_n[a] = z[a]
        fw.P_t[a] = 0.0
        mode[a] = Slip.NONE
    for c in range(nf):
        a = contact_of[c]
        pt = z[p + c] - z[p + nf + c]
        fw.P_t[a] = pt
        for k in range(n):
            v_new[k] += MinvHt[k, c] * pt
        vt = b[p + c]
        for j in range(p + 2 * nf):
            vt += A[p + c, j] * z[j]
        fw.vt[c] = vt
        if z[a] > 0.0:
            if z[p + 2 * nf + c] > 0.0 and vt > 0.0:
                mode[a] = Slip.SLIP_POS
            elif z[p + 2 * nf + c] > 0.0 and vt < 0.0:
                mode[a] = Slip.SLIP_NEG
            else:
                mode[a] = Slip.STICK
    return FRICTION_OK


@njit(cache=True, _nrt=False)
def friction_report(mu, active, P_t, slip, fw):
    """Write the report's ``P_t`` and ``slip`` (m,) after a successful step: from ``fw``
    if a wall with ``mu > 0`` was ``active`` (the step was frictional), else zeros (called
    only when a frictional step wrote them)."""
    m = active.shape[0]
    frictional = False
    for i in range(m):
        P_t[i] = 0.0
        slip[i] = Slip.NONE
        if active[i] != 0 and mu[i] > 0.0:
            frictional = True
    if frictional:
        a = 0
        for i in range(m):
            if active[i] != 0:
                P_t[i] = fw.P_t[a]
                slip[i] = fw.mode[a]
                a += 1
        fw.state[STATE_WRITTEN] = 1
    else:
        fw.state[STATE_WRITTEN] = 0


def tangent(normal) -> np.ndarray:
    """The tangent ``t = (-n_y, n_x)`` of a wall with unit ``normal`` (the +90° turn)."""
    return np.array([-float(normal[1]), float(normal[0])])
