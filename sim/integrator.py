"""One Moreau–Jean time step for a complementarity Lagrangian system [MB08, eq. (1), (4)].

The scheme (velocity level, the θ-method of Moreau and Jean; see [MB08, §8.2] and
Acary & Brogliato 2008, ch. 9):

1. *Smooth forces* at the start of the step ``t_k``:
   ``f_k = u_k - C(theta_k, v_k) v_k - G(theta_k)``; ``u_k`` is held over the step
   (sampled control).
2. *Free velocity*: ``v_free = v_k + h M(theta_k)^{-1} f_k`` (``smooth_scheme="explicit"``),
   or the θ-method ``W (v_free - v_k) = h f_k - h^2 θ dF/dtheta v_k``, ``W = M + hθ dF/dv +
   h^2 θ^2 dF/dtheta`` (``smooth_scheme="theta"``, :func:`theta_free_velocity`); below,
   read ``W`` for ``M`` in the impulse map with the θ-method.
3. *Index set*: walls whose predicted gap ``g_i + (h/2) gdot_i`` is ``<= 0`` (or below
   ``contact_hold_acc h^2`` for a wall already in contact).
4. *Newton impact law on the index set* (an LCP of size ``p``, the number of active walls):
   ``0 <= ydot_i^{k+1} + e_i ydot_i^k ⟂ P_i >= 0`` with ``ydot = H^T v``, ``H = grad F``
   and ``v^{k+1} = v_free + M^{-1} H P``; so ``w = A z + b`` with ``A = H^T M^{-1} H`` (the
   Delassus matrix) and ``b = H^T v_free + e H^T v_k``. The options of
   :class:`sim.SimConfig` (read from ``ws.scheme`` at every step) modify this standard law:
   with ``persistent_plastic`` a wall in persistent contact (in contact in the previous
   step too) obeys the plastic law ``ydot^{k+1} >= -k max(g_k, 0) / h`` (``k`` =
   ``contact_gap_rate``, which removes the position drift of the scheme; the drift term is
   added to any persistent contact). There ``ydot^k`` is not exactly zero but O(h) (the gap
   Jacobian moves with the arm), and reflecting it with ``e`` makes a sliding contact
   chatter (measured: docs/impact_law.md); with the plastic law a contact carries a
   sustained force (``P / h``) without micro-bounces. With ``restitution_threshold > 0`` an
   impact slower than that many times the smooth normal speed increment is plastic (see
   :data:`RESTITUTION_THRESHOLD`). :meth:`sim.SimConfig.standard_newton` turns all off.

   Relation to Moreau's rule (4) and the energy loss (5): with the *pre-impact velocity*
   ``v^- = v_free + M^{-1} H mu``, ``mu = A^{-1} H^T (v_k - v_free)`` (the free velocity
   whose normal components are those at the start of the step, i.e. the smooth normal
   increment absorbed by the contact), ``v^{k+1} = v^- + M^{-1} H (P - mu)`` is exactly
   Moreau's rule applied to ``v^-`` whenever ``P - mu >= 0`` (every active wall impacts),
   hence (5) holds exactly for ``(v^-, v^{k+1})``. Without smooth forces ``v^- = v_free``.

   *Coulomb friction* (issue 17): when a wall with ``Wall.mu > 0`` is in the index set, the
   impulses come instead from the frictional LCP of :mod:`sim.friction` (the same normal
   rows ``b``, plus the tangential impulses and the stick/slip states; docs/friction.md),
   called (through a pointer, see sim.friction) only then: the frictionless step is
   unchanged and does not compile the frictional kernels.
5. *Positions*: ``theta_{k+1} = theta_k + h [(1 - θ) v_k + θ v_{k+1}]``.

A "wall" in the steps above is one constraint ``F_i(theta) = n_i·p_i(theta) - offset_i >=
0``: a wall and one of the points of the arm that it lists (the end effector by default;
issue 32), with the point's Jacobian ``J_i`` and ``H[:, i] = J_i^T n_i``
(:func:`sim.config.constraints_of` orders them wall by wall, then point by point).

The step writes a report: impulse ``P`` per constraint [N s] (``P / h`` estimates the
contact force [N]), the index set, impact flags (new contacts with ``P > 0``), the gaps and their
rates at the start of the step, the free velocity, the tangential impulses ``P_t`` and
stick/slip states ``slip`` (zero on frictionless walls), and the work of each wall's
impulses ``work`` [J].
"""

from __future__ import annotations

from collections import namedtuple

import numpy as np
from numba import types

from sim.entries import PointerEntry, flat_signature
from sim.friction import (
    FRICTION_UNAVAILABLE,
    OP_IMPULSES,
    OP_REPORT,
    SCHEME_FRICTIONAL_LAW,
    friction_call,
)
from sim.friction import STATE_WRITTEN as FRICTION_STATE_WRITTEN
from sim.jit import inlined
from sim.lcp import (
    CERT_TOL,
    SMALL_MAX,
    STATUS_GENERAL,
    STATUS_UNAVAILABLE,
    lcp_certified,
    lcp_closed_form,
    lemke_call,
    small_general_call,
)
from sim.linalg import cholesky, cholesky_solve, lu_factor, lu_solve
from sim.model import (
    coriolis_vector,
    gravity_vector,
    kinematics,
    mass_matrix,
    point_jacobian,
    point_position,
    smooth_force_jacobians,
)

#: The constraints packed for the kernels, one entry per (wall, point) pair
#: (:func:`sim.config.constraints_of`: wall by wall, then point by point; one per wall when
#: every wall constrains the tip only): unit normals (m, 2), offsets (m,), restitution
#: (m,) and Coulomb friction coefficients (m,) (issue 17; sim.friction) of the wall, and
#: the point, at fraction ``s`` (m,) of the 0-based link ``link`` (m,) int (issue 32).
WallParams = namedtuple("WallParams", ["normal", "offset", "e", "mu", "link", "s"])

#: The workspace of one step (allocated once per simulator): scratch arrays, and
#: ``scheme`` (SCHEME_SIZE,), the runtime options of the scheme (:class:`sim.SimConfig`'s
#: impact law and smooth scheme, at the indices ``SCHEME_*``). ``M`` always holds
#: ``M(theta_k)``; ``L`` the Cholesky factor of the iteration matrix (``M``, or ``W`` of
#: the θ-method); ``MinvH`` its inverse applied to the gap Jacobians of the index set;
#: ``friction`` the workspace of the frictional step (:data:`sim.friction.FrictionWork`);
#: ``pee`` (2,) and ``J`` (2, n) the point and the point Jacobian of the constraint being
#: set up, ``point_J`` (m, 2, n) every constraint's point Jacobian at ``theta_k`` (issue
#: 32: the tangential rows ``J_i^T t_i`` of friction and the impulses' work read it).
StepWork = namedtuple(
    "StepWork",
    ["mw", "M", "L", "f", "Cv", "G", "tmp", "J", "pee", "H", "MinvH", "A", "b", "z", "w",
     "idx", "scratch", "tableau", "basis", "scheme", "W", "dF_dtheta", "dF_dv", "acc_com",
     "acc_joint", "piv", "friction", "point_J"],
)

#: Indices into ``StepWork.scheme`` (filled from :class:`sim.SimConfig` by the simulator).
SCHEME_RESTITUTION_THRESHOLD = 0
SCHEME_PERSISTENT_PLASTIC = 1      # 1.0 or 0.0
SCHEME_CONTACT_HOLD_ACC = 2
SCHEME_CONTACT_GAP_RATE = 3
SCHEME_SMOOTH = 4                  # SMOOTH_EXPLICIT or SMOOTH_THETA
# SCHEME_FRICTIONAL_LAW = 5 (sim.friction: FRICTIONAL_LAW_NEWTON or _DISSIPATIVE)
SCHEME_SIZE = SCHEME_FRICTIONAL_LAW + 1
SMOOTH_EXPLICIT = 0.0
SMOOTH_THETA = 1.0

#: What one step reports (arrays of the simulator, overwritten at every step). Row i of
#: each (m,) array is constraint i (``Simulator.constraints[i]``, a (wall, point) pair; one
#: row per wall when every wall constrains the tip only, the default).
#: P: (m,) impulses [N s]; active, impact: (m,) int64 flags; gap, gap_dot: (m,) at t_k
#: [m], [m/s]; v_free: (n,) [rad/s]; contact: (m,) int64, 1 where P > 0 (the contact state
#: the next step reads: set by an impulse, kept while the wall stays in the index set);
#: ydot_pre: (m,) normal velocity H^T v_k used in Newton's law.
#: P_t: (m,) tangential impulses [N s] along the wall's tangent t_i = (-n_y, n_x) (0 on a
#: frictionless wall); slip: (m,) int64 contact state, a sim.friction.Slip (0 none, 1
#: stick, 2 slip along +t, 3 slip along -t; always 0 on a frictionless wall).
#: work: (m,) the work of wall i's impulses in the step [J] (issue 30),
#: ``W_i = 1/2 (v^{k+1} + v_free)^T (H_n,i P_i + H_t,i P_t,i)``; 0 on an inactive wall. With
#: the explicit scheme ``sum_i W_i = 1/2 v^{k+1 T} M v^{k+1} - 1/2 v_free^T M v_free``
#: exactly (in exact arithmetic): a step's impulses create energy iff it is > 0 (with the
#: θ-method not exactly: the impulses enter through W^{-1}, not symmetric).
StepReport = namedtuple(
    "StepReport", ["P", "active", "impact", "gap", "gap_dot", "v_free", "contact", "ydot_pre",
                   "P_t", "slip", "work"]
)

STEP_OK = 0
STEP_LCP_FAILED = 1
STEP_NONFINITE = 2
STEP_MASS_NOT_PD = 3
STEP_BAD_TORQUE = 4
STEP_LCP_NONFINITE = 5
STEP_W_SINGULAR = 6
STEP_FRICTION_UNAVAILABLE = 7
STEP_LCP_FALLBACK_UNAVAILABLE = 8
STEP_ENTRY_UNAVAILABLE = 9
STEP_THETA_UNAVAILABLE = 10

STEP_STATUS_TEXT = {
    STEP_OK: "ok",
    STEP_LCP_FAILED: "the impact LCP has no certified solution (no solution exists, or "
                     "no solver's answer passes the residual and size checks)",
    STEP_NONFINITE: "the new state became non-finite (NaN or inf)",
    STEP_MASS_NOT_PD: "the mass matrix is not positive definite",
    STEP_BAD_TORQUE: "the torque u contains NaN or inf",
    STEP_LCP_NONFINITE: "the impact LCP's data (the free normal velocity b or the Delassus "
                        "matrix A) became non-finite (NaN or inf): the motion overflows",
    STEP_W_SINGULAR: "the θ-method's iteration matrix W = M + hθ dF/dv + h^2 θ^2 dF/dtheta "
                     "is singular (the smooth forces' Jacobians dominate M at this h)",
    STEP_FRICTION_UNAVAILABLE: "a wall with friction (mu > 0) is in contact but the frictional "
                               "kernels are not loaded in this process (sim.friction."
                               "load_friction_kernels, called when a Simulator with such a "
                               "wall is built; buffers copied from another process?)",
    STEP_LCP_FALLBACK_UNAVAILABLE: "the impact LCP needs a fallback solver (Murty, "
                                   "enumeration or Lemke) that is not loaded in this "
                                   "process (sim.lcp.load_lcp_entries, called before a "
                                   "Simulator's first step; buffers copied from another "
                                   "process?)",
    STEP_ENTRY_UNAVAILABLE: "the simulator's compiled step (sim.simulator.PLANT_STEPS) is "
                            "not loaded in this process (sim.simulator.load_plant_steps, "
                            "called before a Simulator's first step; buffers stepped by "
                            "another process's kernel?)",
    STEP_THETA_UNAVAILABLE: "the θ-method's free velocity (sim.integrator.THETA_ENTRY) is not "
                            "loaded in this process (sim.integrator.load_theta_method, "
                            "called when a Simulator with smooth_scheme='theta' is built; "
                            "buffers copied from another process?)",
}

#: Every answer of the impact LCP is certified (sim.lcp.lcp_certified) before it is used:
#: scale-invariant residual <= CERT_TOL and a size of z that float64 can certify; the
#: small exact solver's answer is checked with about p^2 flops, and Lemke's method is
#: tried when it fails the check.


def report_backup_size(n: int, m: int) -> int:
    """Length of the float64 array that :func:`save_report` fills: ``6 m + n``."""
    return 6 * m + n


@inlined
def save_report(rep, backup):
    """Copy the fields of ``rep`` that a step overwrites before it can fail (all but
    ``contact``, which a failed step leaves alone) into ``backup``. Allocation-free."""
    m = rep.P.shape[0]
    n = rep.v_free.shape[0]
    for i in range(m):
        backup[i] = rep.P[i]
        backup[m + i] = rep.gap[i]
        backup[2 * m + i] = rep.gap_dot[i]
        backup[3 * m + i] = rep.ydot_pre[i]
        backup[4 * m + i] = rep.active[i]
        backup[5 * m + i] = rep.impact[i]
    for k in range(n):
        backup[6 * m + k] = rep.v_free[k]


def restore_report(rep, backup) -> None:
    """Undo a failed step's writes into ``rep`` (NumPy views) from :func:`save_report`'s
    ``backup``."""
    m = rep.P.shape[-1]
    rep.P[...] = backup[..., :m]
    rep.gap[...] = backup[..., m:2 * m]
    rep.gap_dot[...] = backup[..., 2 * m:3 * m]
    rep.ydot_pre[...] = backup[..., 3 * m:4 * m]
    rep.active[...] = backup[..., 4 * m:5 * m]
    rep.impact[...] = backup[..., 5 * m:6 * m]
    rep.v_free[...] = backup[..., 6 * m:]

LEMKE_MAX_ITER = 1000

# CONTACT_HOLD_ACC and CONTACT_GAP_RATE are the defaults of the matching SimConfig fields
# (runtime options since issue 9: the step reads them from ``ws.scheme``);
# SimConfig.standard_newton turns them off.

#: A wall in persistent contact stays in the index set while its predicted gap is below
#: CONTACT_HOLD_ACC * h^2 [m] (1e-8 m at h = 1e-4): the O(h^2) drift of the position update
#: of a sliding contact would otherwise drop it for a step now and then, and each return
#: would count as a (spurious) impact. The LCP still lets the contact open (P = 0 with a
#: separating velocity). The bound scales with h^2, so that the bounces it merges into a
#: contact at the end of an accumulation of impacts (apex below it) shorten t_inf by O(h).
CONTACT_HOLD_ACC = 1.0

#: In a persistent contact the velocity-level law alone lets the gap drift by O(h^2) a
#: step (the gap is nonlinear in theta); the plastic law is written ``ydot^{k+1} >= -k g_k /
#: h`` (g_k > 0 only) with k = CONTACT_GAP_RATE, which closes a positive drift over ~1/k
#: steps (it cannot pull: P >= 0). A penetration (O(h |v|) after an impact) is left as it
#: is: pushing it out would leave a separating velocity and restart the bouncing.
CONTACT_GAP_RATE = 0.5

#: With ``SimConfig(restitution_threshold=k)``, k > 0, an impact whose approach speed
#: ``-ydot_k`` is below k times the normal speed that the smooth forces add in one step,
#: ``|ydot_free - ydot_k|``, is plastic. It was the default (k = 2, this value) against a
#: hovering limit cycle of impacts detected from the predicted gap. Measured for issue 9
#: (docs/impact_law.md): it fires in none of the floor / corner / corner3 runs with
#: e <= 0.9 at h = 1e-3, 1e-4, 1e-5 (bitwise the same runs with k = 0) nor in 720 bouncing-
#: ball runs; it does at e = 1 (corner, h = 1e-3: chatter in the constrained phase without
#: it), and under a hard push it makes real impacts plastic (k |ydot_free - ydot_k| =
#: 0.1 m/s at 50 m/s^2, h = 1e-3). The default is now k = 0 (no threshold).
RESTITUTION_THRESHOLD = 2.0


@inlined
def _smooth_arrays(p, theta, dtheta, u, mw, M, L, f, Cv, G, given):
    """Kinematics, ``M``, its Cholesky factor ``L`` and ``f = u - C v - G`` at
    ``(theta, dtheta)``; ``given``: the kinematics, ``M`` and ``G`` of this model at this
    ``theta`` are already in ``mw``, ``M``, ``G`` (see :func:`mj_step`). Returns ``False``
    if ``M`` is not positive definite."""
    n = p.n
    if not given:
        kinematics(p, theta, mw)
        mass_matrix(p, mw, M)
        gravity_vector(p, mw, G)
    if not cholesky(M, L, n):
        return False
    coriolis_vector(p, mw, dtheta, Cv)
    for i in range(n):
        f[i] = u[i] - Cv[i] - G[i]
    return True


@inlined
def theta_free_velocity(p, h, moreau_theta, dtheta, ws, piv, v_free):
    """The θ-method's free velocity, after :func:`_smooth_arrays` (which left ``f_k =
    u - F(theta_k, v_k)`` and ``M(theta_k)`` in ``ws``).

    The θ-method on the smooth forces ``F = C(theta, v) v + G(theta)``, ``u`` held over the
    step, linearised once about ``(theta_k, v_k)`` (one Newton iteration of Siconos's
    ``MoreauJeanOSI``; Acary & Brogliato 2008, ch. 9):
    ``M (v_{k+1} - v_k) = h [u - (1 - θ) F_k - θ F_{k+1}] + H P`` with ``F_{k+1} ~ F_k +
    dF/dtheta (theta_{k+1} - theta_k) + dF/dv (v_{k+1} - v_k)`` and ``theta_{k+1} -
    theta_k = h v_k + hθ (v_{k+1} - v_k)`` give ``W (v_{k+1} - v_k) = h f_k - h^2 θ
    dF/dtheta v_k + H P`` with ``W = M + hθ dF/dv + h^2 θ^2 dF/dtheta``.

    ``W`` is not symmetric (``dF/dv = 2 C``): it is LU-factorised in place of ``ws.W``
    (pivots in ``piv``). Writes ``v_free = v_k + W^{-1} (h f_k - h^2 θ dF/dtheta v_k)``.
    Returns ``False`` if ``W`` is singular (a zero pivot).
    """
    n = p.n
    M, W, f, tmp = ws.M, ws.W, ws.f, ws.tmp
    dF_dtheta, dF_dv = ws.dF_dtheta, ws.dF_dv
    smooth_force_jacobians(p, ws.mw, dtheta, ws.acc_com, ws.acc_joint, dF_dtheta, dF_dv)
    c_v = h * moreau_theta
    c_q = c_v * c_v
    for i in range(n):
        s = 0.0
        for k in range(n):
            W[i, k] = M[i, k] + c_v * dF_dv[i, k] + c_q * dF_dtheta[i, k]
            s += dF_dtheta[i, k] * dtheta[k]
        tmp[i] = h * f[i] - h * c_v * s
    if not (lu_factor(W, W, piv, n) > 0.0):
        return False
    lu_solve(W, piv, tmp, v_free, n)
    for i in range(n):
        v_free[i] += dtheta[i]
    return True


# The θ-method is an option (SimConfig.smooth_scheme="theta"; the default is explicit): the
# step calls it through a pointer, so that neither its code nor that of the smooth forces'
# Jacobians is compiled into, and optimised again in, every compiled step (the closed loop,
# the simulator's steps) that does not use it. Its C function unpacks the packed system
# (sim.simulator._theta_method_entry: sim.layout imports this module).
#: ``status = theta_call(fb, ib, h, moreau_theta)``: :func:`theta_free_velocity` on the
#: packed system ``fb, ib``: STEP_OK, STEP_W_SINGULAR, or STEP_THETA_UNAVAILABLE.
THETA_ENTRY = PointerEntry(
    "complementarity_gym_theta_method_v1",
    flat_signature((types.float64, 1), (types.int64, 1), "f8", "f8"),
    "sim.simulator:_theta_method_entry", STEP_THETA_UNAVAILABLE, options={"_nrt": False})
theta_call = THETA_ENTRY.caller


def load_theta_method() -> int:
    """Compile (or load from numba's cache) the θ-method's C function and publish it to the
    compiled steps of this process (called when a simulator with
    ``smooth_scheme="theta"`` is built); returns its address."""
    from sim.jit import compile_notice

    with compile_notice(THETA_ENTRY, "the θ-method's free velocity"):   # silent if loaded
        return THETA_ENTRY.load()


@inlined
def _lu_solve_column(LU, piv, H, i, X, a, n):
    """``X[:, a] = W^{-1} H[:, i]`` from :func:`sim.linalg.lu_factor`'s ``LU``, ``piv``."""
    for r in range(n):
        s = H[piv[r], i]
        for k in range(r):
            s -= LU[r, k] * X[k, a]
        X[r, a] = s
    for r in range(n - 1, -1, -1):
        s = X[r, a]
        for k in range(r + 1, n):
            s -= LU[r, k] * X[k, a]
        X[r, a] = s / LU[r, r]


@inlined
def mj_step(p, walls, h, moreau_theta, theta, dtheta, u, ws, rep, given):
    """Advance ``(theta, dtheta)`` by one Moreau–Jean step of length ``h`` under torque ``u``.

    ``given``: the caller has already computed, with this model ``p`` at this ``theta``,
    the kinematics into ``ws.mw``, ``M(theta)`` into ``ws.M`` and ``G(theta)`` into
    ``ws.G`` (the closed loop, whose control law computes them when the controller's model
    is the plant's); the step then does not compute them again. ``False`` everywhere else.

    The impact law and the smooth scheme are the runtime options in ``ws.scheme``
    (``SCHEME_*``, from :class:`sim.SimConfig`). ``theta``, ``dtheta`` (n,) are updated in
    place; ``rep`` is overwritten; ``rep.contact`` is both read (the previous step's
    contacts) and written. Returns a ``STEP_*`` status. The answer of the impact LCP is
    certified (:func:`sim.lcp.lcp_certified`) before it is used; a failed step leaves
    ``theta``, ``dtheta`` and ``rep.contact`` unchanged (the other report fields are
    restored by the caller, see :func:`save_report`). Allocation-free.
    """
    normal, offset, e = walls.normal, walls.offset, walls.e
    mw, M, L, f, Cv, G, tmp = ws.mw, ws.M, ws.L, ws.f, ws.Cv, ws.G, ws.tmp
    J, pee, H, MinvH, A, b, z, w = ws.J, ws.pee, ws.H, ws.MinvH, ws.A, ws.b, ws.z, ws.w
    idx, scratch, tableau, basis = ws.idx, ws.scratch, ws.tableau, ws.basis
    P, active, impact, gap, gap_dot = rep.P, rep.active, rep.impact, rep.gap, rep.gap_dot
    v_free, contact, ydot_pre = rep.v_free, rep.contact, rep.ydot_pre
    scheme = ws.scheme
    restitution_threshold = scheme[SCHEME_RESTITUTION_THRESHOLD]
    persistent_plastic = scheme[SCHEME_PERSISTENT_PLASTIC] != 0.0
    contact_hold_acc = scheme[SCHEME_CONTACT_HOLD_ACC]
    contact_gap_rate = scheme[SCHEME_CONTACT_GAP_RATE]
    theta_method = scheme[SCHEME_SMOOTH] == SMOOTH_THETA
    n = p.n
    m = offset.shape[0]
    for k in range(n):
        if not np.isfinite(u[k]):
            return STEP_BAD_TORQUE
    if not _smooth_arrays(p, theta, dtheta, u, mw, M, L, f, Cv, G, given):
        return STEP_MASS_NOT_PD
    if theta_method:
        # v_free = v + W^{-1} (h f - h^2 θ dF/dtheta v); ws.W holds the LU factors of W
        # (THETA_ENTRY, by address, on the packed system: ws.friction's views of it)
        status = theta_call(ws.friction.fb, ws.friction.ib, h, moreau_theta)
        if status != STEP_OK:
            return status
    else:
        # free velocity v_free = v + h M^{-1} f
        cholesky_solve(L, f, tmp, n)
        for i in range(n):
            v_free[i] = dtheta[i] + h * tmp[i]
    # per constraint i (a wall and a point of the arm): the point p_i, its Jacobian J_i,
    # the gap n_i . p_i - offset_i, the gap Jacobian H[:, i] = J_i^T n_i, the index set.
    # A constraint on the same point as the one before reuses its p and J (the default,
    # every wall on the tip, computes them once, as before issue 32)
    point_link, point_s, point_J = walls.link, walls.s, ws.point_J
    n_act = np.int64(0)  # not the literal 0: numba would compile the LCP for it too
    for i in range(m):
        if i == 0 or point_link[i] != point_link[i - 1] or point_s[i] != point_s[i - 1]:
            point_position(p, mw, point_link[i], point_s[i], pee)
            point_jacobian(p, mw, point_link[i], pee, J)
        for k in range(n):
            point_J[i, 0, k] = J[0, k]
            point_J[i, 1, k] = J[1, k]
        nx = normal[i, 0]
        ny = normal[i, 1]
        g = nx * pee[0] + ny * pee[1] - offset[i]
        gd = 0.0
        for k in range(n):
            hk = J[0, k] * nx + J[1, k] * ny
            H[k, i] = hk
            gd += hk * dtheta[k]
        gap[i] = g
        gap_dot[i] = gd
        P[i] = 0.0
        impact[i] = 0
        ydot_pre[i] = 0.0
        gp = g + 0.5 * h * gd
        if gp <= 0.0 or (contact[i] != 0 and gp <= contact_hold_acc * h * h):
            active[i] = 1
            idx[n_act] = i
            n_act += 1
        else:
            active[i] = 0
    for k in range(n):
        tmp[k] = v_free[k]
    friction = False
    if n_act > 0:
        # Delassus matrix A = H_a^T M^{-1} H_a (W^{-1} with the θ-method) and
        # b = H_a^T v_free + e ydot^-
        for a in range(n_act):
            i = idx[a]
            if theta_method:
                _lu_solve_column(ws.W, ws.piv, H, i, MinvH, a, n)
            else:
                for k in range(n):
                    f[k] = H[k, i]
                cholesky_solve(L, f, f, n)
                for k in range(n):
                    MinvH[k, a] = f[k]
        for a in range(n_act):
            i = idx[a]
            yfree = 0.0
            yk = 0.0
            for k in range(n):
                yfree += H[k, i] * v_free[k]
                yk += H[k, i] * dtheta[k]
            ydot_pre[i] = yk
            if contact[i] == 0 or not persistent_plastic:
                # Newton's law with restitution, unless the approach is below the scheme's
                # resolution (restitution_threshold > 0, see RESTITUTION_THRESHOLD)
                if restitution_threshold <= 0.0 or (
                        -yk > restitution_threshold * abs(yfree - yk)):
                    b[a] = yfree + e[i] * yk
                else:
                    b[a] = yfree
                if contact[i] != 0 and contact_gap_rate > 0.0:
                    gi = gap[i] if gap[i] > 0.0 else 0.0
                    b[a] += contact_gap_rate * gi / h
            else:
                # a persistent contact: plastic, with the gap drift of the velocity-level
                # scheme removed at the rate contact_gap_rate (never pulls: P >= 0)
                gi = gap[i] if gap[i] > 0.0 else 0.0
                b[a] = yfree + contact_gap_rate * gi / h
            for c in range(n_act):
                s = 0.0
                for k in range(n):
                    s += H[k, i] * MinvH[k, c]
                A[a, c] = s
        for a in range(n_act):
            finite = np.isfinite(b[a])
            for c in range(n_act):
                finite = finite and np.isfinite(A[a, c])
            if not finite:
                return STEP_LCP_NONFINITE
        for a in range(n_act):
            if walls.mu[idx[a]] > 0.0:
                friction = True
        status = 1
        if friction:
            # Coulomb friction on a wall of the index set: the frictional LCP (sim.friction,
            # called through a pointer: neither run nor compiled by the frictionless step);
            # it reads this step's arrays through the packed buffers, writes z[:n_act] and
            # adds the tangential impulses to tmp
            status = friction_call(OP_IMPULSES, ws.friction.fb, ws.friction.ib,
                                   ws.friction.offsets, theta_method)
            if status == FRICTION_UNAVAILABLE:
                return STEP_FRICTION_UNAVAILABLE
        elif n_act <= SMALL_MAX:
            # the closed forms (inlined); Murty and the enumeration through a pointer
            # (sim.lcp.SMALL_GENERAL_ENTRY: compiled once, not into every caller)
            status = lcp_closed_form(A, b, n_act, z, w)
            if status == STATUS_GENERAL:
                status = small_general_call(n_act, A, b, z, w, scratch)
                if status == STATUS_UNAVAILABLE:
                    return STEP_LCP_FALLBACK_UNAVAILABLE
            if status == 0 and not lcp_certified(A, b, n_act, z, CERT_TOL):
                status = 1
        if status != 0 and not friction:
            # Lemke's method, through a pointer too (sim.lcp.LEMKE_ENTRY); its last point
            # is kept also when it ends on a ray if it is certified (issue 30: it may be an
            # answer); a step that succeeded before is unchanged
            status = lemke_call(n_act, A, b, z, w, tableau, basis, np.int64(LEMKE_MAX_ITER))
            if status == STATUS_UNAVAILABLE:
                return STEP_LCP_FALLBACK_UNAVAILABLE
            if status == 0:
                if not lcp_certified(A, b, n_act, z, CERT_TOL):
                    status = 1
            elif lcp_certified(A, b, n_act, z, CERT_TOL):
                status = 0
        if status != 0:
            return STEP_LCP_FAILED
        for a in range(n_act):
            za = z[a]
            for k in range(n):
                tmp[k] += MinvH[k, a] * za
    # positions and velocities; nothing (state, contact state) is written unless the new
    # state is finite, so a failed step leaves the simulator as it was
    c0 = h * (1.0 - moreau_theta)
    c1 = h * moreau_theta
    for k in range(n):
        if not (np.isfinite(tmp[k]) and np.isfinite(theta[k] + c0 * dtheta[k]
                                                       + c1 * tmp[k])):
            return STEP_NONFINITE
    for k in range(n):
        vn = tmp[k]
        theta[k] += c0 * dtheta[k] + c1 * vn
        dtheta[k] = vn
    # contact state for the next step, impact flags
    for i in range(m):
        if active[i] == 0:
            contact[i] = 0
    for a in range(n_act):
        i = idx[a]
        za = z[a]
        P[i] = za
        if za > 0.0:
            if contact[i] == 0:
                impact[i] = 1
            contact[i] = 1
        # P = 0 on a wall still in the index set: a contact stays a contact (a lightly
        # loaded sliding contact may carry no impulse for a step); it ends when the wall
        # leaves the index set
    if friction or ws.friction.state[FRICTION_STATE_WRITTEN] != 0:
        # tangential impulses and stick/slip states (zeros after the last frictional step)
        friction_call(OP_REPORT, ws.friction.fb, ws.friction.ib, ws.friction.offsets, False)
    # the work of each wall's impulses, 1/2 (v^{k+1} + v_free)^T (H_n P + H_t P_t) [J]
    work, P_t = rep.work, rep.P_t
    for i in range(m):
        wi = 0.0
        if active[i] != 0:
            tx = -normal[i, 1]
            ty = normal[i, 0]
            for k in range(n):
                wi += (dtheta[k] + v_free[k]) * (H[k, i] * P[i] + (point_J[i, 0, k] * tx
                                                                   + point_J[i, 1, k] * ty)
                                                 * P_t[i])
            wi *= 0.5
        work[i] = wi
    return STEP_OK
