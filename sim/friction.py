"""Coulomb friction at the walls: the frictional Moreau–Jean step as one LCP (issue 17).

A wall ``i`` with ``Wall(mu=mu_i)``, ``mu_i > 0``, adds a tangential impulse to the impact
law of :func:`sim.integrator.mj_step`. Its tangent is the normal turned by +90°,
``t_i = (-n_y, n_x)`` (for the floor ``n = (0, 1)``: ``t = (-1, 0)``, along -x), the
tangential velocity ``ydot_t = H_t^T v`` with ``H_t = J_i^T t_i`` [m/s] (``J_i`` the
Jacobian of the constraint's point: the end effector by default, any point of the arm that
the wall lists, :class:`sim.ContactPoint`; a "wall" here is one constraint, a (wall, point)
pair), and ``P_t`` the tangential impulse along ``t_i`` [N s]. In the plane the Coulomb
cone ``|P_t| <= mu P_n`` has two edges, so the velocity-level law is an exact LCP
(Stewart & Trinkle 1996; Anitescu & Potra 1997; Acary & Brogliato 2008, §13.3), per
frictional contact ::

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
configurations; Stewart 1998); with the plastic law (``e = 0``) it always has one, which
Lemke's method computes (Anitescu & Potra 1997); with Newton's restitution it may have
none (the plastic fallback below).

The solver (:func:`friction_impulses`): the *contact mode* of each wall (no contact,
stick, slip along ±t) of the previous step is a guess of the answer; it fixes a linear
system of at most ``p + p_f`` unknowns, solved directly (one frictional wall alone: the
closed form of each of its four modes, the guessed one first; several walls: the guess,
then up to three corrections of the modes it violates). Then the lexicographic Lemke
method (:func:`sim.lcp.lcp_lemke`; its last point also when it ends on a ray), the free
answer (no impulse), and every complementary index set (``K <= ENUMERATE_MAX_K``). A
candidate is kept only if it is certified (:func:`sim.lcp.lcp_certified_loaded`: the
scale-invariant residual with the scales of the impulses, not of the multipliers
``sigma``, which an unloaded contact leaves free; issue 30). A contact that keeps its mode
(a sustained slide or stick) therefore costs one small solve. The answer is then cleaned,
within the certificate, so that the report satisfies its invariants exactly (``P_n >= 0``,
``P_t = 0`` without load, the cone, a slide only with ``P_t`` on the cone's edge).

*The plastic fallback.* Newton's restitution with Coulomb friction has no solution in some
configurations (measured: self-locking corners with ``mu_1 mu_2 >= 1``, but also corners
with ``mu_1 mu_2 < 1`` or one frictionless wall, and one-link arms on one wall;
docs/friction.md). The velocity-level law with ``e = 0`` always has one (Stewart &
Trinkle 1996; Anitescu & Potra 1997). When no certified answer exists, the step drops the
restitution terms that ask for a rebound, ``b_n <- max(b_n, H_n^T v_free)``, and solves
that LCP, whose answer is certified the same way; ``fr_state[STATE_PLASTIC]`` counts these
steps. Only if that fails too does the step fail (``ImpactLCPError``). With
``SimConfig(frictional_impact_law="dissipative")`` an answer of Newton's law whose impulse
work is positive is replaced by a dissipative one of the LCP's, else by the plastic law's,
whose work is <= 0 by construction (``fr_state[STATE_ENERGY]`` counts these steps).

These kernels are ordinary compiled functions (:func:`sim.jit.kernel`: their own machine
code, never inlined, ``_nrt=False``) behind one C entry point: :func:`sim.integrator.mj_step`
calls it through a pointer (:func:`friction_call`), and only when a wall with ``mu > 0`` is
in the index set. So the frictionless step runs the code it ran before friction existed,
and a process that builds no frictional simulator never compiles the kernels (see "the
entry point" below).

docs/friction.md has the formulation, the tests' closed forms and the references.
"""

from __future__ import annotations

import functools
from collections import namedtuple
from enum import IntEnum

import numpy as np
from numba import types
from numba.extending import intrinsic

from sim.entries import PointerEntry, flat_signature

from sim.jit import callee, inlined, kernel
from sim.lcp import CERT_TOL, ROW_FLOOR, lcp_certified_loaded, lcp_lemke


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


#: The frictional kernels take the packed system itself (``fb``, ``ib``, the simulator's
#: float and int buffers; see :mod:`sim.layout`) and make their views from the offsets in
#: ``offsets`` (the int field ``fr_offsets``, filled by :func:`friction_offsets`): a call
#: with a few arguments costs a few ns, one with the 36 arrays that they use ~90 ns (numba
#: passes every array as its 7-9 members). ``state`` (:data:`STATE_SIZE`,) int is the
#: field ``fr_state``, which mj_step reads to know whether the report needs clearing.
FrictionWork = namedtuple("FrictionWork", ["fb", "ib", "offsets", "state"])

#: The fields the kernels use, in the order of ``offsets``: the step's (walls, Jacobians,
#: Delassus matrix, factors, velocities, report) and the friction workspace, whose own
#: fields (``fr_*`` in sim.layout; ``mm = max(m, 1)``, ``K = 4 mm`` the largest LCP,
#: ``R = 2 mm`` the largest guessed system) are:
#:
#: * ``fr_Ht`` (n, mm): tangential Jacobians ``J_i^T t_i`` of the frictional contacts
#:   (column c); ``fr_MinvHt`` (n, mm): ``M^{-1} Ht`` (``W^{-1} Ht`` with the θ-method);
#: * ``fr_A`` (K, K), ``fr_b``, ``fr_z``, ``fr_w`` (K,): the LCP; ``fr_tableau``
#:   (K, 2K + 2) and ``fr_basis`` (K,) int: Lemke's work arrays;
#: * ``fr_G`` (R, R + 1): the linear system of guessed contact modes (right-hand side in
#:   the last column); ``fr_x`` (R,) its solution; ``fr_perm`` (R,) int its column order;
#:   ``fr_cols`` (2 mm,) int: the column of ``P_n`` of active wall a (``[a]``) and of
#:   ``P_t`` of frictional contact c (``[mm + c]``), -1 if not an unknown;
#: * ``fr_contact_of`` (mm,) int: active index ``a`` of frictional contact ``c``;
#: * ``fr_mode`` (mm,) int: :class:`Slip` of active wall ``a`` (guessed, then solved);
#: * ``fr_scale`` (mm,): ``s_c``; ``fr_vt`` (mm,): ``ydot_t^{k+1}`` of contact c [m/s];
#: * ``fr_P_t`` (mm,): the tangential impulse of active wall ``a`` [N s] (the report is
#:   written from it only after the step succeeded);
#: * ``fr_state`` (8,) int: ``[STATE_WRITTEN]`` 1 while the report holds a frictional
#:   step's ``P_t`` and ``slip``; ``[STATE_K]``, ``[STATE_P]``, ``[STATE_PF]`` the sizes
#:   ``K``, ``p``, ``p_f`` of the last frictional LCP (passed to the helpers through this
#:   array, not as integer arguments: numba compiles a kernel called with an integer
#:   counter once more for the counter's literal initial value); ``[STATE_STEPS]`` the
#:   number of frictional LCPs solved, ``[STATE_LEMKE]`` the calls of Lemke's method,
#:   ``[STATE_PLASTIC]`` the steps that fell back to the plastic law and
#:   ``[STATE_ENERGY]`` those whose Newton answer the dissipative law replaced
#:   (module docstring) (diagnostics, since the simulator was built).
FRICTION_FLOAT_VIEWS = (
    "normal", "mu", "point_J", "H", "MinvH", "A", "b", "z", "L", "W", "f", "v_free", "tmp", "P_t",
    "fr_Ht", "fr_MinvHt", "fr_A", "fr_b", "fr_z", "fr_w", "fr_tableau", "fr_G", "fr_x",
    "fr_scale", "fr_vt", "fr_P_t", "scheme",
)
FRICTION_INT_VIEWS = (
    "active", "idx", "piv", "slip", "fr_basis", "fr_perm", "fr_cols", "fr_contact_of",
    "fr_mode", "fr_state",
)
(V_NORMAL, V_MU, V_J, V_H, V_MINVH, V_A, V_B, V_Z, V_L, V_W, V_F, V_V_FREE, V_TMP, V_P_T,
 V_HT, V_MINVHT, V_FA, V_FB, V_FZ, V_FW, V_TABLEAU, V_G, V_X, V_SCALE, V_VT,
 V_PENDING_P_T, V_SCHEME) = range(len(FRICTION_FLOAT_VIEWS))
(V_ACTIVE, V_IDX, V_PIV, V_SLIP, V_BASIS, V_PERM, V_COLS, V_CONTACT_OF, V_MODE,
 V_STATE) = range(len(FRICTION_FLOAT_VIEWS),
                  len(FRICTION_FLOAT_VIEWS) + len(FRICTION_INT_VIEWS))
N_VIEWS = len(FRICTION_FLOAT_VIEWS) + len(FRICTION_INT_VIEWS)

STATE_WRITTEN, STATE_K, STATE_P, STATE_PF = 0, 1, 2, 3
STATE_STEPS, STATE_LEMKE, STATE_PLASTIC, STATE_ENERGY = 4, 5, 6, 7
STATE_SIZE = 8

#: ``scheme[SCHEME_FRICTIONAL_LAW]`` (sim.integrator's runtime options of the scheme):
#: :attr:`sim.SimConfig.frictional_impact_law`, ``"newton"`` (0.0, the default) or
#: ``"dissipative"`` (1.0). Defined here, below sim.integrator, which imports it.
SCHEME_FRICTIONAL_LAW = 5
FRICTIONAL_LAW_NEWTON = 0.0
FRICTIONAL_LAW_DISSIPATIVE = 1.0
#: With the dissipative law, an answer of Newton's law whose impulse work exceeds this
#: fraction of the sum of the absolute values of its terms (its round-off is a few eps
#: times that sum) creates energy, and the plastic law's answer is taken instead.
WORK_TOL = CERT_TOL


def friction_offsets(shapes) -> list[int]:
    """The ``fr_offsets`` of a packed system: the offset of every field in
    :data:`FRICTION_FLOAT_VIEWS` + :data:`FRICTION_INT_VIEWS` (``shapes`` from
    :func:`sim.layout.build_layout`)."""
    out = []
    for names, which in ((FRICTION_FLOAT_VIEWS, "f"), (FRICTION_INT_VIEWS, "i")):
        for name in names:
            kind, off, _shape = shapes[name]
            assert kind == which, name
            out.append(off)
    return out


@intrinsic
def _view(typingctx, buf, offset, shape):
    """:func:`sim.layout.buf_view`: a C-contiguous view with ``shape`` of ``buf`` (a 1-D
    array or a pointer) from element ``offset``, with no reference count (usable in
    ``_nrt=False`` kernels). Not imported from there, since sim.layout imports this module:
    the view is built by its helper, imported when a kernel compiles."""
    if not isinstance(buf, (types.Array, types.CPointer)) or not isinstance(
            shape, types.BaseTuple):
        return None
    sig = types.Array(buf.dtype, len(shape), "C")(buf, offset, shape)

    def codegen(context, builder, signature, args):
        from sim.layout import _view_of

        if isinstance(signature.args[0], types.CPointer):
            data = builder.gep(args[0], [args[1]])
        else:
            ary = context.make_array(signature.args[0])(context, builder, args[0])
            data = builder.gep(ary.data, [args[1]])
        return _view_of(context, builder, buf.dtype, len(shape), data, args[2],
                        signature.args[2])

    return sig, codegen


#: Lemke's pivot limit in the frictional step (a few times K in practice).
FRICTION_LEMKE_MAX_ITER = 1000
#: The largest frictional LCP whose complementary index sets are all tried (2^K of them)
#: before a refusal or a fallback to the plastic law: 12, three frictional walls at once.
ENUMERATE_MAX_K = 12
#: Contact-mode guesses tried before Lemke's method with several frictional contacts (the
#: previous step's modes, then corrections of the modes that the last guess violated).
GUESS_MAX_ITER = 4
#: A pivot of the guessed system counts as zero below this fraction of its largest entry:
#: the unknowns left are set to 0 (statically indeterminate friction, e.g. a two-link arm
#: in a corner, where both tangential velocities vanish with the normal ones); the
#: certification of the whole LCP decides whether that answer holds.
GUESS_PIVOT_TOL = 1e-12

#: A loaded contact in the report slides only if ``|ydot_t^{k+1}|`` exceeds this fraction
#: of the certificate's velocity scale ``s_w`` (:func:`sim.lcp.lcp_certified_loaded`):
#: the certificate's own tolerance (CERT_TOL), so that a velocity that the certificate
#: cannot tell from 0 is reported as sticking (e.g. in a corner, where the normal
#: constraints alone fix the velocity). It was 1e-12 of ``max |b|``, 100 times tighter
#: than the certificate, which reported slides with ``P_t = 0`` (issue 30).
SLIP_TOL = CERT_TOL

FRICTION_OK = 0
FRICTION_FAILED = 1
#: friction_call's answer when the frictional kernels are not loaded in this process
FRICTION_UNAVAILABLE = 2


def friction_lcp_size(p: int, p_f: int) -> int:
    """Size ``K = p + 3 p_f`` of the frictional LCP with ``p`` active walls, ``p_f`` of
    them frictional."""
    return p + 3 * p_f


@callee
def _guess_answer(mu, idx, A, b, z, G, x, perm, cols, mode, contact_of, scale, state):
    """The LCP answer ``z`` of the contact modes in ``mode`` (sizes in ``state``).

    Each active wall in contact (mode != NONE) has an unknown ``P_n`` with ``w_n = 0``; a
    sticking contact an unknown ``P_t`` with ``ydot_t^{k+1} = 0``; a sliding one ``P_t =
    -/+ mu P_n``. The linear system (at most ``p + p_f`` unknowns) is solved by Gaussian
    elimination with complete pivoting; unknowns whose pivot falls below
    ``GUESS_PIVOT_TOL`` times the largest entry are set to 0 (a basic solution of a
    rank-deficient system). The caller certifies the answer.
    """
    p = state[STATE_P]
    nf = state[STATE_PF]
    mm = contact_of.shape[0]
    r = 0
    for a in range(p):
        if mode[a] != Slip.NONE:
            cols[a] = r
            r += 1
        else:
            cols[a] = -1
    r_n = r                              # the P_n unknowns come first
    for c in range(nf):
        if mode[contact_of[c]] == Slip.STICK:
            cols[mm + c] = r
            r += 1
        else:
            cols[mm + c] = -1
    # equations: w_n[a] = 0 of the walls in contact, ydot_t[c] = 0 of the sticking
    # contacts (LCP rows a and p + c): A[row, a2] P_n[a2] + A[row, p + c] P_t[c] = -b[row]
    # (every entry of G is set before it is added to: no zeroing pass)
    for row in range(p + nf):
        ge = cols[row] if row < p else cols[mm + row - p]
        if ge < 0:
            continue
        G[ge, r] = -b[row]
        for a2 in range(p):
            if cols[a2] >= 0:
                G[ge, cols[a2]] = A[row, a2]
        for c in range(nf):
            a2 = contact_of[c]
            md = mode[a2]
            if md == Slip.STICK:
                G[ge, cols[mm + c]] = A[row, p + c]
            elif md == Slip.SLIP_POS:
                G[ge, cols[a2]] -= mu[idx[a2]] * A[row, p + c]
            elif md == Slip.SLIP_NEG:
                G[ge, cols[a2]] += mu[idx[a2]] * A[row, p + c]
    # complete pivoting, rank-revealing, P_n columns first: a rank-deficient system (a
    # statically indeterminate contact) keeps the normal impulses and drops friction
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
                if perm[j] < r_n and abs(G[i, j]) > big:
                    big = abs(G[i, j])
                    pi = i
                    pj = j
        if not big > GUESS_PIVOT_TOL * big0:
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
        z[p + 2 * nf + c] = abs(vt) / scale[c]


@callee
def _correct_modes(mu, idx, A, b, z, mode, contact_of, state):
    """Change the modes in ``mode`` that the guessed answer ``z`` violates (as an
    active-set method does): a wall in contact with ``P_n < 0`` opens; an open wall with
    ``w_n < 0`` closes (sliding along its tangential velocity); a sticking contact outside
    the cone slides against its impulse; a sliding contact whose velocity reversed sticks.
    Returns ``True`` if a mode changed."""
    p = state[STATE_P]
    nf = state[STATE_PF]
    changed = False
    for a in range(p):
        w_n = b[a]
        for j in range(p + 2 * nf):
            w_n += A[a, j] * z[j]
        if mode[a] == Slip.NONE and w_n < 0.0:
            mode[a] = Slip.STICK
            changed = True
        elif mode[a] != Slip.NONE and z[a] < 0.0:
            mode[a] = Slip.NONE
            changed = True
    for c in range(nf):
        a = contact_of[c]
        vt = b[p + c]
        for j in range(p + 2 * nf):
            vt += A[p + c, j] * z[j]
        pt = z[p + c] - z[p + nf + c]
        md = mode[a]
        cone = mu[idx[a]] * z[a]
        if md == Slip.STICK and z[a] >= 0.0 and pt > cone:
            mode[a] = Slip.SLIP_NEG
            changed = True
        elif md == Slip.STICK and z[a] >= 0.0 and pt < -cone:
            mode[a] = Slip.SLIP_POS
            changed = True
        elif (md == Slip.SLIP_POS and vt < 0.0) or (md == Slip.SLIP_NEG and vt > 0.0):
            mode[a] = Slip.STICK
            changed = True
    return changed


@inlined
def _single_contact(md, A, b, z, mu0, s_c):
    """The answer ``z`` of mode ``md`` when the index set is one frictional wall (the
    LCP of size 4), in closed form from the Delassus terms ``a_nn, a_nt, a_tn, a_tt``:
    ``P_n = -b_n / (a_nn -/+ mu a_nt)`` when sliding along ±t, the 2x2 solve when
    sticking. Returns ``False`` if the mode is inconsistent (a sign, the cone or a zero
    denominator) so that certifying it is not worth it."""
    a_nn, a_nt, a_tn, a_tt = A[0, 0], A[0, 1], A[1, 0], A[1, 1]
    b_n, b_t = b[0], b[1]
    if md == Slip.NONE:
        if b_n < 0.0:
            return False
        p_n, p_t, v_t = 0.0, 0.0, b_t
    elif md == Slip.STICK:
        det = a_nn * a_tt - a_nt * a_tn
        if det == 0.0:
            return False
        p_n = (a_nt * b_t - a_tt * b_n) / det
        p_t = (a_tn * b_n - a_nn * b_t) / det
        v_t = 0.0
        if not (p_n >= 0.0 and abs(p_t) <= mu0 * p_n):
            return False
    else:
        sign = -1.0 if md == Slip.SLIP_POS else 1.0      # P_t = sign mu P_n
        d = a_nn + sign * mu0 * a_nt
        if d == 0.0:
            return False
        p_n = -b_n / d
        p_t = sign * mu0 * p_n
        v_t = b_t + a_tn * p_n + a_tt * p_t
        if not (p_n >= 0.0 and sign * v_t <= 0.0):
            return False
    z[0] = p_n
    z[1] = p_t if p_t > 0.0 else 0.0
    z[2] = -p_t if p_t < 0.0 else 0.0
    z[3] = abs(v_t) / s_c
    return True


@callee
def friction_impulses(fb, ib, offsets, theta_method):
    """The impulses of a step whose index set holds a wall with ``mu > 0``.

    ``fb``, ``ib`` are the packed system (views of the simulator's buffers) and ``offsets``
    its ``fr_offsets`` (see :data:`FrictionWork`). Called by
    :func:`sim.integrator.mj_step` once it has built, for the active walls ``idx`` (in the
    order of the flags ``active``), the gap Jacobians ``H``, ``point_J``, ``MinvH = M^{-1} H_a``
    (``W^{-1} H_a`` with ``theta_method``), the normal Delassus matrix ``A`` and the impact
    law's normal right-hand side ``b``, with ``tmp = v_free``. Builds the frictional LCP
    (module docstring) in the ``fr_*`` fields and solves it: with one frictional wall
    alone, the closed form of its four modes (the previous step's first); otherwise the
    previous step's modes and their corrections; then lexicographic Lemke, the free answer
    and every index set; then the same for the plastic law (module docstring). The first
    answer that passes :func:`sim.lcp.lcp_certified_loaded` is taken, and cleaned to the
    report's invariants. On success writes the
    normal impulses into ``z`` (mj_step applies them), adds the tangential ones
    ``M^{-1} H_t P_t`` to ``tmp``, and leaves ``P_t`` and the modes of the active walls in
    ``fr_P_t``, ``fr_mode`` for :func:`friction_report`. Returns ``FRICTION_OK`` or
    ``FRICTION_FAILED`` (no certified answer). No allocation.
    """
    n = ib[0]
    m = ib[1]
    mm = m if m > 1 else 1
    kf = 4 * mm
    rf = 2 * mm
    normal = _view(fb, offsets[V_NORMAL], (m, 2))
    mu = _view(fb, offsets[V_MU], (m,))
    J = _view(fb, offsets[V_J], (m, 2, n))       # J[i]: the point Jacobian of constraint i
    H = _view(fb, offsets[V_H], (n, mm))
    MinvH = _view(fb, offsets[V_MINVH], (n, mm))
    A_n = _view(fb, offsets[V_A], (mm, mm))
    b_n = _view(fb, offsets[V_B], (mm,))
    z_n = _view(fb, offsets[V_Z], (mm,))
    L = _view(fb, offsets[V_L], (n, n))
    W = _view(fb, offsets[V_W], (n, n))
    f = _view(fb, offsets[V_F], (n,))
    v_free = _view(fb, offsets[V_V_FREE], (n,))
    v_new = _view(fb, offsets[V_TMP], (n,))
    Ht = _view(fb, offsets[V_HT], (n, mm))
    MinvHt = _view(fb, offsets[V_MINVHT], (n, mm))
    A = _view(fb, offsets[V_FA], (kf, kf))
    b = _view(fb, offsets[V_FB], (kf,))
    z = _view(fb, offsets[V_FZ], (kf,))
    w = _view(fb, offsets[V_FW], (kf,))
    tableau = _view(fb, offsets[V_TABLEAU], (kf, 2 * kf + 2))
    G = _view(fb, offsets[V_G], (rf, rf + 1))
    x = _view(fb, offsets[V_X], (rf,))
    scale = _view(fb, offsets[V_SCALE], (mm,))
    vt_new = _view(fb, offsets[V_VT], (mm,))
    pending_P_t = _view(fb, offsets[V_PENDING_P_T], (mm,))
    active = _view(ib, offsets[V_ACTIVE], (m,))
    idx = _view(ib, offsets[V_IDX], (mm,))
    piv = _view(ib, offsets[V_PIV], (n,))
    slip_prev = _view(ib, offsets[V_SLIP], (m,))
    basis = _view(ib, offsets[V_BASIS], (kf,))
    perm = _view(ib, offsets[V_PERM], (rf,))
    cols = _view(ib, offsets[V_COLS], (rf,))
    contact_of = _view(ib, offsets[V_CONTACT_OF], (mm,))
    mode = _view(ib, offsets[V_MODE], (mm,))
    state = _view(ib, offsets[V_STATE], (STATE_SIZE,))
    scheme = _view(fb, offsets[V_SCHEME], (SCHEME_FRICTIONAL_LAW + 1,))
    n = v_free.shape[0]
    m = active.shape[0]
    p = 0
    for i in range(m):
        if active[i] != 0:
            p += 1
    # frictional contacts c = 0..nf-1 (active index contact_of[c]), H_t = J_i^T t_i (J_i
    # the Jacobian of constraint i's point) and M^{-1} H_t (W^{-1} H_t with the θ-method)
    nf = 0
    for a in range(p):
        i = idx[a]
        if mu[i] > 0.0:
            contact_of[nf] = a
            tx = -normal[i, 1]
            ty = normal[i, 0]
            for k in range(n):
                Ht[k, nf] = J[i, 0, k] * tx + J[i, 1, k] * ty
            nf += 1
    if not theta_method:
        for r in range(n):                  # 1 / L_rr (independent divisions)
            f[r] = 1.0 / L[r, r]
    for c in range(nf):
        if theta_method:
            for r in range(n):              # forward and back substitution, LU of W
                s = Ht[piv[r], c]
                for k in range(r):
                    s -= W[r, k] * MinvHt[k, c]
                MinvHt[r, c] = s
            for r in range(n - 1, -1, -1):
                s = MinvHt[r, c]
                for k in range(r + 1, n):
                    s -= W[r, k] * MinvHt[k, c]
                MinvHt[r, c] = s / W[r, r]
        else:
            for r in range(n):              # L y = Ht, then L^T x = y (M = L L^T)
                s = Ht[r, c]
                for k in range(r):
                    s -= L[r, k] * MinvHt[k, c]
                MinvHt[r, c] = s * f[r]
            for r in range(n - 1, -1, -1):
                s = MinvHt[r, c]
                for k in range(r + 1, n):
                    s -= L[k, r] * MinvHt[k, c]
                MinvHt[r, c] = s * f[r]
    K = p + 3 * nf
    state[STATE_K] = K
    state[STATE_P] = p
    state[STATE_PF] = nf
    single = p == 1 and nf == 1
    if single:
        # one frictional wall alone (the common case): the four Delassus terms
        i = idx[0]
        a_nt = 0.0
        a_tn = 0.0
        a_tt = 0.0
        b_t = 0.0
        for k in range(n):
            a_nt += H[k, i] * MinvHt[k, 0]
            a_tn += Ht[k, 0] * MinvH[k, 0]
            a_tt += Ht[k, 0] * MinvHt[k, 0]
            b_t += Ht[k, 0] * v_free[k]
        s_c = a_tt if a_tt > 0.0 else 1.0
        scale[0] = s_c
        A[0, 0], A[0, 1], A[0, 2], A[0, 3] = A_n[0, 0], a_nt, -a_nt, 0.0
        A[1, 0], A[1, 1], A[1, 2], A[1, 3] = a_tn, a_tt, -a_tt, s_c
        A[2, 0], A[2, 1], A[2, 2], A[2, 3] = -a_tn, -a_tt, a_tt, s_c
        A[3, 0], A[3, 1], A[3, 2], A[3, 3] = s_c * mu[i], -s_c, -s_c, 0.0
        b[0], b[1], b[2], b[3] = b_n[0], b_t, -b_t, 0.0
    else:
        # every entry of the K x K block is written once (a separate zeroing pass costs
        # a memset call per row)
        for c in range(nf):
            s = 0.0
            for k in range(n):
                s += Ht[k, c] * MinvHt[k, c]
            scale[c] = s if s > 0.0 else 1.0   # 1 for a tangent the arm cannot move along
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
                A[a, p + 2 * nf + c] = 0.0
        # tangential rows: +-[A_tn, A_tt, -A_tt] + S sigma, b = +-H_t^T v_free; the
        # friction-cone rows [S mu, -S, -S, 0] (S mu P_n - S beta_+ - S beta_-)
        for c in range(nf):
            r_plus = p + c
            r_minus = p + nf + c
            r_cone = p + 2 * nf + c
            vt = 0.0
            for k in range(n):
                vt += Ht[k, c] * v_free[k]
            b[r_plus] = vt
            b[r_minus] = -vt
            b[r_cone] = 0.0
            s_c = scale[c]
            for a2 in range(p):
                s = 0.0
                for k in range(n):
                    s += Ht[k, c] * MinvH[k, a2]
                A[r_plus, a2] = s
                A[r_minus, a2] = -s
                A[r_cone, a2] = s_c * mu[idx[a2]] if a2 == contact_of[c] else 0.0
            for c2 in range(nf):
                s = 0.0
                for k in range(n):
                    s += Ht[k, c] * MinvHt[k, c2]
                d = s_c if c2 == c else 0.0
                A[r_plus, p + c2] = s
                A[r_plus, p + nf + c2] = -s
                A[r_plus, p + 2 * nf + c2] = d
                A[r_minus, p + c2] = -s
                A[r_minus, p + nf + c2] = s
                A[r_minus, p + 2 * nf + c2] = d
                A[r_cone, p + c2] = -d
                A[r_cone, p + nf + c2] = -d
                A[r_cone, p + 2 * nf + c2] = 0.0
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
    state[STATE_STEPS] += 1
    dissipative = scheme[SCHEME_FRICTIONAL_LAW] == FRICTIONAL_LAW_DISSIPATIVE
    # candidates, each accepted only if certified (lcp_certified_loaded: scaled by the
    # impulses, not by the multipliers sigma, so that one huge sigma cannot hide an error):
    # one frictional wall alone, its four modes in closed form (the guessed one first); else
    # the guessed modes and up to GUESS_MAX_ITER - 1 corrections; then Lemke's last point
    # (also when it ends on a ray: that point may still be an answer); then the free answer
    # (no impulse); then every complementary index set; then, if none certifies, the same
    # three for the plastic law. With frictional_impact_law="dissipative", a certified
    # answer of Newton's law whose impulses create energy (work > WORK_TOL times the sum of
    # its terms) is replaced by a dissipative one among the index sets, else by the plastic
    # law's, whose work is <= 0 (docs/friction.md)
    n_guess = 5 if single else GUESS_MAX_ITER
    n_cand = n_guess + 3
    guess = mode[0]
    stalled = False
    plastic = False
    energetic = False
    m_loaded = p + 2 * nf
    attempt = 0
    while True:
        if attempt == n_cand:
            if plastic or not _plastic_law(H, idx, v_free, b, state, True):
                # refused: leave Lemke's last point in z for the error message (the
                # enumeration left its last index set there)
                lcp_lemke(A, b, K, z, w, tableau, basis, np.int64(FRICTION_LEMKE_MAX_ITER))
                return FRICTION_FAILED
            plastic = True
            state[STATE_PLASTIC] += 1
            attempt = n_guess
        if attempt == n_guess:
            state[STATE_LEMKE] += 1
            lcp_lemke(A, b, K, z, w, tableau, basis,
                      np.int64(FRICTION_LEMKE_MAX_ITER))   # mj_step's signature
            ready = True
        elif attempt == n_guess + 1:
            # the free answer: no impulse, sigma_c = |ydot_t^free| / s_c (every contact
            # opens; also z = 0 of an LCP at denormal scale, e.g. an arm at rest without
            # gravity: b ~ 1e-320). A degenerate basis (A_sigma,sigma = 0), which the
            # enumeration below cannot reach
            for j in range(p + 2 * nf):
                z[j] = 0.0
            for c in range(nf):
                z[p + 2 * nf + c] = abs(b[p + c]) / scale[c]
            ready = True
        elif attempt == n_guess + 2:
            # every complementary index set (K <= ENUMERATE_MAX_K), so that a refusal, or
            # a fallback to the plastic law, means that the LCP has no certified answer
            # (with the dissipative law after an energetic answer: none that dissipates)
            ready = K <= ENUMERATE_MAX_K and _enumerate_answer(
                A, b, K, z, tableau, basis, m_loaded, energetic, H, idx, v_free, state)
        elif single:
            md = guess if attempt == 0 else attempt - 1      # then NONE, STICK, SLIP_+-
            ready = (attempt == 0 or md != guess) and _single_contact(
                md, A, b, z, mu[idx[0]], scale[0])
        elif stalled or (attempt > 0 and not _correct_modes(mu, idx, A, b, z, mode,
                                                             contact_of, state)):
            stalled = True
            ready = False
        else:
            _guess_answer(mu, idx, A, b, z, G, x, perm, cols, mode, contact_of, scale, state)
            ready = True
        attempt += 1
        if ready and lcp_certified_loaded(A, b, K, z, CERT_TOL, m_loaded):
            if dissipative and not plastic and not energetic:
                work, work_scale = _impulse_work(H, idx, v_free, A, b, z, state)
                if work > WORK_TOL * work_scale and _plastic_law(H, idx, v_free, b, state,
                                                                 False):
                    # (an LCP that is already the plastic law's dissipates: its work is
                    # > 0 by round-off only) a dissipative answer of Newton's law among
                    # all index sets, else the plastic law's
                    state[STATE_ENERGY] += 1
                    energetic = True
                    attempt = n_guess + 2
                    continue
            break
    # the answer, cleaned so that the report satisfies its invariants exactly (P_n >= 0;
    # P_t = 0 where P_n = 0; |P_t| <= mu P_n; a slide only with P_t = -/+ mu P_n exactly
    # and ydot_t^{k+1} of its sign). Each change is bounded by the certificate
    # (docs/friction.md, "the certificate"): a negative P_n or the beta of an unloaded
    # contact is at most CERT_TOL of the scales; a contact reads as a slide iff its
    # tangential velocity exceeds both SLIP_TOL s_w and the cone row's residual (the
    # velocity that snapping P_t onto the cone's edge changes), else as a stick
    s_w = 0.0                      # the certificate's velocity scale
    for i in range(K):
        s_w = max(s_w, abs(b[i]))
        if i < m_loaded:
            row = 0.0
            for j in range(m_loaded):
                row += abs(A[i, j] * z[j])
            s_w = max(s_w, row)
    v_tol = SLIP_TOL * (s_w + ROW_FLOOR)
    for a in range(p):
        z_n[a] = z[a] if z[a] > 0.0 else 0.0
        pending_P_t[a] = 0.0
        mode[a] = Slip.NONE
    for c in range(nf):
        a = contact_of[c]
        r = p + c
        r_cone = p + 2 * nf + c
        vt = b[r]
        w_cone = b[r_cone]
        for j in range(m_loaded):
            vt += A[r, j] * z[j]
            w_cone += A[r_cone, j] * z[j]
        pn = z_n[a]
        cone = mu[idx[a]] * pn
        pt = z[p + c] - z[p + nf + c]
        slides = pn > 0.0 and abs(vt) > v_tol and abs(vt) > abs(w_cone)
        if slides and vt > 0.0:
            mode[a] = Slip.SLIP_POS
            pt = -cone
        elif slides:
            mode[a] = Slip.SLIP_NEG
            pt = cone
        elif pn > 0.0:
            mode[a] = Slip.STICK
            pt = min(max(pt, -cone), cone)
        else:
            pt = 0.0
        pending_P_t[a] = pt
        for k in range(n):
            v_new[k] += MinvHt[k, c] * pt
        vt_new[c] = vt
    return FRICTION_OK


@callee
def _plastic_law(H, idx, v_free, b, state, apply):
    """The plastic fallback (module docstring): drop the restitution terms of the normal
    rows that ask for a rebound, ``b_n <- max(b_n, H_n^T v_free)`` (only if ``apply``).
    Returns ``True`` if a row changes (else the LCP already is the plastic law's)."""
    p = state[STATE_P]
    n = v_free.shape[0]
    changed = False
    for a in range(p):
        i = idx[a]
        y_free = 0.0
        for k in range(n):
            y_free += H[k, i] * v_free[k]
        if b[a] < y_free:
            if apply:
                b[a] = y_free
            changed = True
    return changed


@callee
def _enumerate_answer(A, b, K, z, T, pivcol, m_loaded, dissipative, H, idx, v_free, state):
    """The first complementary basic solution of the LCP ``(A, b)`` of size ``K`` that
    passes :func:`sim.lcp.lcp_certified_loaded` (and, if ``dissipative``, whose impulse
    work is at most ``WORK_TOL`` times its scale), over all ``2^K`` index sets ``J``:
    ``A_JJ z_J = -b_J`` by Gaussian elimination with partial pivoting in ``T[:, :K + 1]``
    (``pivcol`` (K,) int: the pivot column of each row), ``z_i = 0`` off ``J``. A column
    whose pivot is below ``GUESS_PIVOT_TOL`` of the largest entry is a free unknown, set
    to 0 (a basic solution of a rank-deficient system: a one-link arm's Delassus matrix has
    rank 1, a three-link arm in a corner rank 3 of 4). Leaves the answer in ``z`` and
    returns ``True``; ``False`` if there is none. ``2^K K^3 / 3`` flops at most: the last
    resort before a refusal."""
    for mask in range(1 << K):
        r = 0
        big0 = 0.0
        for i in range(K):
            if (mask >> i) & 1:
                c = 0
                for j in range(K):
                    if (mask >> j) & 1:
                        T[r, c] = A[i, j]
                        big0 = max(big0, abs(A[i, j]))
                        c += 1
                T[r, K] = -b[i]
                r += 1
        n_j = r
        rank = 0
        for k in range(n_j):
            piv = rank
            big = 0.0
            for i in range(rank, n_j):
                if abs(T[i, k]) > big:
                    big = abs(T[i, k])
                    piv = i
            if not big > GUESS_PIVOT_TOL * big0:
                continue                    # a free unknown
            if piv != rank:
                for j in range(k, n_j):
                    t = T[rank, j]
                    T[rank, j] = T[piv, j]
                    T[piv, j] = t
                t = T[rank, K]
                T[rank, K] = T[piv, K]
                T[piv, K] = t
            inv = 1.0 / T[rank, k]
            for i in range(rank + 1, n_j):
                f = T[i, k] * inv
                if f != 0.0:
                    for j in range(k + 1, n_j):
                        T[i, j] -= f * T[rank, j]
                    T[i, K] -= f * T[rank, K]
            pivcol[rank] = k
            rank += 1
        # z_J in T[:, K + 1] (free unknowns 0), by back substitution
        for k in range(n_j):
            T[k, K + 1] = 0.0
        for r2 in range(rank - 1, -1, -1):
            k = pivcol[r2]
            t = T[r2, K]
            for j in range(k + 1, n_j):
                t -= T[r2, j] * T[j, K + 1]
            T[k, K + 1] = t / T[r2, k]
        r = 0
        for i in range(K):
            if (mask >> i) & 1:
                z[i] = T[r, K + 1]
                r += 1
            else:
                z[i] = 0.0
        if not lcp_certified_loaded(A, b, K, z, CERT_TOL, m_loaded):
            continue
        if dissipative:
            work, work_scale = _impulse_work(H, idx, v_free, A, b, z, state)
            if work > WORK_TOL * work_scale:
                continue
        return True
    return False


@callee
def _impulse_work(H, idx, v_free, A, b, z, state):
    """``(work, scale)``: the work of the impulses of the answer ``z`` [J],
    ``W = 1/2 (v^{k+1} + v_free)^T r = y_free^T P + 1/2 P^T D P`` with ``r = H_n P_n +
    H_t P_t``, ``P = (P_n, P_t)``, ``y_free = (H_n, H_t)^T v_free`` and ``D`` the
    Delassus blocks ``[[A_nn, A_nt], [A_tn, A_tt]]`` of the LCP; ``scale`` is the sum of
    the absolute values of its terms (the round-off of ``W`` is a few eps times it)."""
    p = state[STATE_P]
    nf = state[STATE_PF]
    n = v_free.shape[0]
    work = 0.0
    scale = 0.0
    for a in range(p):
        i = idx[a]
        y_free = 0.0
        for k in range(n):
            y_free += H[k, i] * v_free[k]
        t = y_free * z[a]
        work += t
        scale += abs(t)
    for c in range(nf):
        t = b[p + c] * (z[p + c] - z[p + nf + c])
        work += t
        scale += abs(t)
    for r in range(p + nf):
        p_r = z[r] if r < p else z[r] - z[r + nf]
        for c in range(p + nf):
            p_c = z[c] if c < p else z[c] - z[c + nf]
            t = 0.5 * p_r * A[r, c] * p_c
            work += t
            scale += abs(t)
    return work, scale


@kernel
def friction_report(fb, ib, offsets):
    """Write the report's ``P_t`` and ``slip`` (m,) after a successful step: from
    ``fr_P_t``, ``fr_mode`` if a wall with ``mu > 0`` was active (the step was
    frictional), else zeros (mj_step calls it then only if a frictional step wrote them).
    ``fb``, ``ib``, ``offsets`` as in :func:`friction_impulses`."""
    m = ib[1]
    mm = m if m > 1 else 1
    mu = _view(fb, offsets[V_MU], (m,))
    P_t = _view(fb, offsets[V_P_T], (m,))
    pending_P_t = _view(fb, offsets[V_PENDING_P_T], (mm,))
    active = _view(ib, offsets[V_ACTIVE], (m,))
    slip = _view(ib, offsets[V_SLIP], (m,))
    mode = _view(ib, offsets[V_MODE], (mm,))
    state = _view(ib, offsets[V_STATE], (STATE_SIZE,))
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
                P_t[i] = pending_P_t[a]
                slip[i] = mode[a]
                a += 1
        state[STATE_WRITTEN] = 1
    else:
        state[STATE_WRITTEN] = 0


def tangent(normal) -> np.ndarray:
    """The tangent ``t = (-n_y, n_x)`` of a wall with unit ``normal`` (the +90° turn)."""
    return np.array([-float(normal[1]), float(normal[0])])


# ----------------------------------------------------------------------------------------
# the entry point: one C function, called through a pointer (sim.entries.PointerEntry)
# ----------------------------------------------------------------------------------------
# numba links every compiled callee into each caller and optimises it again there, so a
# direct call from mj_step would compile the frictional kernels into every entry point of
# the simulator, the controllers and the envs, frictional or not (measured: +10 s, +40 %,
# at the first step of a cold cache). Instead mj_step calls one C function (a numba
# ``cfunc``) through its address, which the process keeps in a global cell known to LLVM
# by name: the callers' machine code holds only a load and an indirect call, and stays
# cacheable (the name is resolved when the cached code is loaded). The cfunc is compiled
# (or loaded from the cache) when the first simulator with a frictional wall is built, by
# :func:`load_friction_kernels`; a cell still 0 makes the call answer
# FRICTION_UNAVAILABLE (mj_step then fails with STEP_FRICTION_UNAVAILABLE) instead of
# jumping anywhere.
OP_IMPULSES = 0
OP_REPORT = 1


def _friction_entry(op, fb_ptr, n_fb, ib_ptr, n_ib, offsets_ptr, n_offsets, theta_method):
    """The C entry: ``op`` OP_IMPULSES (:func:`friction_impulses`) or OP_REPORT
    (:func:`friction_report`), the packed system as pointers and lengths."""
    fb = _view(fb_ptr, 0, (n_fb,))
    ib = _view(ib_ptr, 0, (n_ib,))
    offsets = _view(offsets_ptr, 0, (n_offsets,))
    if op == OP_REPORT:
        friction_report(fb, ib, offsets)
        return FRICTION_OK
    return friction_impulses(fb, ib, offsets, theta_method != 0)


#: The frictional kernels as one :class:`sim.entries.PointerEntry`:
#: ``status = friction_call(op, fb, ib, offsets, theta_method)``.
FRICTION_ENTRY = PointerEntry(
    "complementarity_gym_friction_entry_v2",
    flat_signature("i8", (types.float64, 1), (types.int64, 1), (types.int64, 1), "i8"),
    _friction_entry, FRICTION_UNAVAILABLE)
friction_call = FRICTION_ENTRY.caller


@functools.cache
def load_friction_kernels() -> int:
    """Compile (or load from numba's cache) the frictional kernels and publish their entry
    to the compiled step of this process. Called when a simulator with a wall of
    ``mu > 0`` is built; returns the entry's address."""
    return FRICTION_ENTRY.load()

