"""The switching control law of [MB08, (10)-(26)], compiled, in the simulator's loop.

One call of :func:`control_law` computes, at the current state and time, the desired
trajectories of the phase in force (q_d for the Lyapunov function, q_d* for the input),
the Slotine–Li law U_nc, the transition law U_t, the desired contact force lambda_d and
the constrained law U_c, all in paper coordinates q and mapped to joint torques, and the
Lyapunov function V (13). :func:`detect_events` then reads the step's report and the
reference, and :func:`apply_events` moves the phase machine and records the statistics.
"""

from __future__ import annotations

from collections import namedtuple

import numpy as np

from sim.jit import inlined, kernel
from controllers.coordinates import paper_coordinates
from controllers.phases import (
    EV_APPROACH,
    EV_DETACH,
    EV_IMPACT,
    EV_SETTLED,
    EV_TAKEOFF_DONE,
    Phase,
    next_phase,
)
from controllers.reference import next_time_after, reference_q
from sim.linalg import cholesky, cholesky_solve, lu_factor, lu_solve
from sim.model import (
    coriolis_times,
    coriolis_vector,
    gravity_vector,
    kinematics,
    mass_matrix,
    mass_matrix_derivative,
)

#: Scalar design constants (see :class:`controllers.config.ControllerConfig`);
#: ``depth_law`` is the index in :data:`controllers.config.DEPTH_LAWS`, ``t_f_rule`` the
#: index in :data:`controllers.config.T_F_RULES`.
CtrlParams = namedtuple("CtrlParams", [
    "gamma1", "gamma2", "k_f", "phi", "psi", "delta", "descent", "depth_min", "depth_max",
    "depth_law", "alpha", "beta", "c1", "c2", "epsilon", "takeoff_margin", "settle_time",
    "blend_time", "t_f_rule",
])

#: Values of ``CtrlParams.depth_law`` (order of :data:`controllers.config.DEPTH_LAWS`).
DEPTH_V13_BOUNDED = 0      #: phi V^(1/3)(tau0) clamped to [depth_min, depth_max]
DEPTH_ALPHA_SQRT_V1 = 1    #: the authors' code: alpha sqrt(V1(tau0)), clamped
DEPTH_PRINTED = 2          #: (14) exactly as printed: phi V^(1/3)(tau0), no bounds
#: Values of ``CtrlParams.t_f_rule`` (order of :data:`controllers.config.T_F_RULES`).
T_F_SETTLE = 0             #: a contact impulse on every approached wall for settle_time
T_F_TWO_STEPS = 1          #: the authors' code: an impulse in two consecutive steps

#: Work arrays of the law (n DOF, m walls); see :func:`make_ctrl_work`.
CtrlWork = namedtuple("CtrlWork", [
    "q", "dq", "Jq", "dJq", "Jd", "LU", "piv", "qd", "dqd", "ddqd", "q_d_star",
    "dq_d_star", "ddq_d_star", "qnc", "dqnc", "ddqnc", "qt", "s", "s_bar", "dqr", "ddqr",
    "vr", "ar", "tmp", "tmp2", "Cvr", "Cv", "unc", "q_frozen", "q_blend0", "coef", "lam",
    "lam_d", "lam_design", "b", "A0", "MinvH", "a_takeoff", "lam_ok", "wall_row",
])
# q_d_star, s_bar: q_d* and s-bar of (12)-(16). Cvr: C(theta, dtheta) v_r only (q^nc and
# its derivatives live in qnc, dqnc, ddqnc). q_frozen: the frozen values of (16) at tau0;
# q_blend0: the start values of the tangential blend after t_f (see base_reference).
# lam_d: lambda_d of (19)/(22)/(23), the whole desired force (model feed-forward A^{-1} b
# included); lam_design: its designed level alone (beta, C1 (t_d - t), C2).


def make_ctrl_work(n: int, m: int) -> CtrlWork:
    mm = max(m, 1)
    z = np.zeros
    return CtrlWork(
        z(n), z(n), z((n, n)), z((n, n)), z((2, n)), z((n, n)), z(n, np.int64), z(n), z(n),
        z(n), z(n), z(n), z(n), z(n), z(n), z(n), z(n), z(n), z(n), z(n), z(n), z(n), z(n),
        z(n), z(n), z(n), z(n), z(n), z(n), z(n), z((n, 4)), z(mm), z(mm), z(mm), z(mm),
        z((mm, mm)), z((n, mm)), z(mm), z(mm, np.int64), np.full(mm, -1, np.int64),
    )


# ----------------------------------------------------------------------------------------
# desired trajectories
# ----------------------------------------------------------------------------------------
@inlined
def _quintic_blend(x):
    """sigma(x) = 10x^3 - 15x^4 + 6x^5 and its derivatives (C² rest-to-rest ramp)."""
    if x <= 0.0:
        return 0.0, 0.0, 0.0
    if x >= 1.0:
        return 1.0, 0.0, 0.0
    x2 = x * x
    return (x2 * x * (10.0 - 15.0 * x + 6.0 * x2), 30.0 * x2 * (1.0 - x) * (1.0 - x),
            60.0 * x * (1.0 - x) * (1.0 - 2.0 * x))


@inlined
def base_reference(rp, R, c, n, t, active, t_blend, blend_time, q_blend0, q, dq, ddq):
    """The reference tracked outside transitions: q^nc projected on the active walls
    ([MB08, §4, item (ii)]), with the tangential coordinates blended (C²) from their values
    ``q_blend0`` at t_blend (the frozen values of the transition that ended there) into the
    projection over ``blend_time``. The same blended reference is re-timed by the
    deceleration of the next transition, so that q_d* is continuous at its tau0 and
    tau0 + delta even when it starts inside the blend."""
    reference_q(rp, R, c, n, t, q, dq, ddq)
    sg, dsg, ddsg = _quintic_blend((t - t_blend) / blend_time)
    dsg /= blend_time
    ddsg /= blend_time * blend_time
    m = rp.t_exit.shape[0]
    for i in range(n):
        if i < m and (active >> i) & 1:
            q[i] = 0.0
            dq[i] = 0.0
            ddq[i] = 0.0
        elif sg < 1.0:
            diff = q[i] - q_blend0[i]
            ddq[i] = ddsg * diff + 2.0 * dsg * dq[i] + sg * ddq[i]
            dq[i] = dsg * diff + sg * dq[i]
            q[i] = q_blend0[i] + sg * diff


@inlined
def approach_trajectory(rp, R, c, n, t, st, cp, cw):
    """q_d* (= q_d) on [tau0, t0): the deceleration of §4.2 over delta, then the cubic (14)-
    (15) of the approached coordinates down to -depth, the other coordinates frozen (16)."""
    u = t - st.tau0
    delta = cp.delta
    m = rp.t_exit.shape[0]
    if u < delta:
        # q_d*(t) = r(tau0 + sig(u)), sig(u) = u (u - delta)^2 / delta^2
        sig = u * (u - delta) * (u - delta) / (delta * delta)
        dsig = (u - delta) * (3.0 * u - delta) / (delta * delta)
        ddsig = (6.0 * u - 4.0 * delta) / (delta * delta)
        base_reference(rp, R, c, n, st.tau0 + sig, st.active, st.t_blend, cp.blend_time,
                       cw.q_blend0, cw.q_d_star, cw.dq_d_star, cw.ddq_d_star)
        for i in range(n):
            cw.ddq_d_star[i] = cw.ddq_d_star[i] * dsig * dsig + cw.dq_d_star[i] * ddsig
            cw.dq_d_star[i] = cw.dq_d_star[i] * dsig
        return
    tp = (u - delta) / cp.descent
    for i in range(n):
        if i < m and (st.target >> i) & 1:
            a0 = cw.q_frozen[i]
            A = a0 + st.depth
            if tp < 1.0:
                cw.q_d_star[i] = 2.0 * A * tp * tp * tp - 3.0 * A * tp * tp + a0
                cw.dq_d_star[i] = (6.0 * A * tp * tp - 6.0 * A * tp) / cp.descent
                cw.ddq_d_star[i] = (12.0 * A * tp - 6.0 * A) / (cp.descent * cp.descent)
            else:
                cw.q_d_star[i] = -st.depth
                cw.dq_d_star[i] = 0.0
                cw.ddq_d_star[i] = 0.0
        elif i < m and (st.active >> i) & 1:
            cw.q_d_star[i] = 0.0
            cw.dq_d_star[i] = 0.0
            cw.ddq_d_star[i] = 0.0
        else:
            cw.q_d_star[i] = cw.q_frozen[i]
            cw.dq_d_star[i] = 0.0
            cw.ddq_d_star[i] = 0.0


@inlined
def desired(rp, R, c, n, t, st, cp, cw):
    """q_d (Lyapunov function) and q_d* (input) of the phase in force, with derivatives."""
    ph = st.phase
    m = rp.t_exit.shape[0]
    if ph == Phase.FREE or ph == Phase.CONSTRAINED:  # FREE / CONSTRAINED: the (projected) reference
        base_reference(rp, R, c, n, t, st.active, st.t_blend, cp.blend_time, cw.q_blend0,
                       cw.qd, cw.dqd, cw.ddqd)
        for i in range(n):
            cw.q_d_star[i] = cw.qd[i]
            cw.dq_d_star[i] = cw.dqd[i]
            cw.ddq_d_star[i] = cw.ddqd[i]
    elif ph == Phase.APPROACH:  # APPROACH: q_d = q_d*
        approach_trajectory(rp, R, c, n, t, st, cp, cw)
        for i in range(n):
            cw.qd[i] = cw.q_d_star[i]
            cw.dqd[i] = cw.dq_d_star[i]
            cw.ddqd[i] = cw.ddq_d_star[i]
    elif ph == Phase.IMPACTS:  # IMPACTS: (q_d)_p = 0, q_d* = -depth on the approached walls
        for i in range(n):
            cw.dqd[i] = 0.0
            cw.ddqd[i] = 0.0
            cw.dq_d_star[i] = 0.0
            cw.ddq_d_star[i] = 0.0
            if i < m and ((st.target | st.active) >> i) & 1:
                cw.qd[i] = 0.0
                cw.q_d_star[i] = -st.depth if (st.target >> i) & 1 else 0.0
            else:
                cw.qd[i] = cw.q_frozen[i]
                cw.q_d_star[i] = cw.q_frozen[i]
    else:  # TAKEOFF: q_r* of (26) on the released walls, projection elsewhere
        base_reference(rp, R, c, n, t, st.active & ~st.release, st.t_blend, cp.blend_time,
                       cw.q_blend0, cw.qd, cw.dqd, cw.ddqd)
        x = (t - st.t_d) / cp.epsilon
        eps = cp.epsilon
        for i in range(min(n, m)):
            if (st.release >> i) & 1:
                a = cw.a_takeoff[i]
                k3 = cw.coef[i, 1]
                k4 = cw.coef[i, 2]
                k5 = cw.coef[i, 3]
                cw.qd[i] = 0.5 * a * eps * eps * x * x + k3 * x ** 3 + k4 * x ** 4 + k5 * x ** 5
                cw.dqd[i] = (a * eps * eps * x + 3.0 * k3 * x * x + 4.0 * k4 * x ** 3
                             + 5.0 * k5 * x ** 4) / eps
                cw.ddqd[i] = (a * eps * eps + 6.0 * k3 * x + 12.0 * k4 * x * x
                              + 20.0 * k5 * x ** 3) / (eps * eps)
        for i in range(n):
            cw.q_d_star[i] = cw.qd[i]
            cw.dq_d_star[i] = cw.dqd[i]
            cw.ddq_d_star[i] = cw.ddqd[i]


@kernel
def takeoff_coefficients(rp, R, c, n, t_d, cp, cw):
    """Quintic q_r*(t_d + x eps) = a eps² x²/2 + k3 x³ + k4 x⁴ + k5 x⁵ of (26): zero value and
    velocity at t_d, acceleration ``a`` (cw.a_takeoff), and q^nc's value, velocity and
    acceleration at t_d + eps (so that q_d is C² where it rejoins the reference)."""
    eps = cp.epsilon
    reference_q(rp, R, c, n, t_d + eps, cw.qnc, cw.dqnc, cw.ddqnc)
    m = rp.t_exit.shape[0]
    for i in range(min(n, m)):
        a = cw.a_takeoff[i]
        P = cw.qnc[i] - 0.5 * a * eps * eps
        Vn = eps * cw.dqnc[i] - a * eps * eps
        An = eps * eps * cw.ddqnc[i] - a * eps * eps
        cw.coef[i, 0] = a
        cw.coef[i, 1] = 10.0 * P - 4.0 * Vn + 0.5 * An
        cw.coef[i, 2] = -15.0 * P + 7.0 * Vn - An
        cw.coef[i, 3] = 6.0 * P - 3.0 * Vn + 0.5 * An


# ----------------------------------------------------------------------------------------
# the law
# ----------------------------------------------------------------------------------------
@inlined
def control_law(p, rp, R, c, cp, t, theta, dtheta, st, cw, mw, M, L, G, u):
    """Joint torques ``u`` of the phase in force at (t, theta, dtheta); returns (V, V1).

    ``cw.lam`` must hold the measured contact forces (previous impulse / h) and
    ``cw.lam_ok`` whether each is a persistent-contact force (no impact in that step).
    """
    n = p.n
    m = rp.t_exit.shape[0]
    g1 = cp.gamma1
    g2 = cp.gamma2
    kinematics(p, theta, mw)
    mass_matrix(p, mw, M)
    cholesky(M, L, n)
    mass_matrix_derivative(p, mw)
    gravity_vector(p, mw, G)
    paper_coordinates(p, mw, theta, dtheta, R, c, cw.q, cw.dq, cw.Jq, cw.dJq, cw.Jd)
    lu_factor(cw.Jq, cw.LU, cw.piv, n)
    desired(rp, R, c, n, t, st, cp, cw)
    ph = st.phase
    for i in range(n):
        cw.qt[i] = cw.q[i] - cw.qd[i]
        cw.s[i] = cw.dq[i] - cw.dqd[i] + g2 * cw.qt[i]
        if ph == Phase.IMPACTS:  # U_t after t0 feeds back s-bar, built on q_d* [MB08, (12)]
            cw.s_bar[i] = cw.dq[i] - cw.dq_d_star[i] + g2 * (cw.q[i] - cw.q_d_star[i])
        else:
            cw.s_bar[i] = cw.s[i]
        cw.dqr[i] = cw.dqd[i] - g2 * cw.qt[i]
        cw.ddqr[i] = cw.ddqd[i] - g2 * (cw.dq[i] - cw.dqd[i])
    # v_r = Jq^{-1} dq_r, a_r = Jq^{-1} (ddq_r - dJq v_r)
    lu_solve(cw.LU, cw.piv, cw.dqr, cw.vr, n)
    for i in range(n):
        s = cw.ddqr[i]
        for k in range(n):
            s -= cw.dJq[i, k] * cw.vr[k]
        cw.tmp[i] = s
    lu_solve(cw.LU, cw.piv, cw.tmp, cw.ar, n)
    coriolis_times(p, mw, dtheta, cw.vr, cw.Cvr)
    # U_nc = M a_r + C v_r + G - gamma1 Jq^T s  [MB08, (12)] (joint-space image)
    for i in range(n):
        s = cw.Cvr[i] + G[i]
        for k in range(n):
            s += M[i, k] * cw.ar[k] - g1 * cw.Jq[k, i] * cw.s_bar[k]
        cw.unc[i] = s
        u[i] = s
    # V = 1/2 s' M_q s + gamma1 gamma2 q~' q~  [MB08, (13)], M_q = Jq^{-T} M Jq^{-1}
    lu_solve(cw.LU, cw.piv, cw.s, cw.tmp, n)
    V1 = 0.0
    qq = 0.0
    for i in range(n):
        for k in range(n):
            V1 += 0.5 * cw.tmp[i] * M[i, k] * cw.tmp[k]
        qq += cw.qt[i] * cw.qt[i]
    V = V1 + g1 * g2 * qq
    # force control on the walls the arm is constrained on
    force = st.active
    if ph == Phase.TAKEOFF:
        force = st.active & ~st.release
    for i in range(m):
        cw.lam_d[i] = 0.0
        cw.lam_design[i] = 0.0
    if force != 0 or (ph == Phase.CONSTRAINED and st.release != 0):
        _force_control(p, rp, cp, t, dtheta, st, cw, mw, L, G, u, force, ph)
    return V, V1


@inlined
def _force_control(p, rp, cp, t, dtheta, st, cw, mw, L, G, u, force, ph):
    """lambda_d of (19)/(22) (beta) or (23) with C1 (t_d - t) (Prop. 4), and
    U_c = U_nc - P_d + K_f (P_q - P_d) [MB08, (12)] on the walls in ``force``."""
    n = p.n
    m = rp.t_exit.shape[0]
    kf = cp.k_f
    # b = D_p ddq without contact force: Jq M^{-1}(u_nc - C dtheta - G) + dJq dtheta
    coriolis_vector(p, mw, dtheta, cw.Cv)
    for i in range(n):
        cw.tmp[i] = cw.unc[i] - cw.Cv[i] - G[i]
    cholesky_solve(L, cw.tmp, cw.tmp2, n)
    for i in range(m):
        s = 0.0
        for k in range(n):
            s += cw.Jq[i, k] * cw.tmp2[k] + cw.dJq[i, k] * dtheta[k]
        cw.b[i] = s
    # Delassus in q: A0_ij = H_i' M^{-1} H_j with H_i = Jq[i, :]
    for j in range(m):
        for k in range(n):
            cw.tmp[k] = cw.Jq[j, k]
        cholesky_solve(L, cw.tmp, cw.tmp2, n)
        for k in range(n):
            cw.MinvH[k, j] = cw.tmp2[k]
    for i in range(m):
        for j in range(m):
            s = 0.0
            for k in range(n):
                s += cw.Jq[i, k] * cw.MinvH[k, j]
            cw.A0[i, j] = s
    rel = st.release if ph == Phase.CONSTRAINED else 0
    keep = force & ~rel
    # A = (1 + K_f) A0; lambda_d on the walls in `force`
    ramp = cp.c1 * (st.t_d - t) if rel != 0 else 0.0
    if ramp < 0.0:
        ramp = 0.0
    if rel == 0 or keep == 0:
        # (22): lambda_d = beta + A^{-1} b on the active set (beta -> C2 during a take-off),
        # or (23) with p - r = 0: lambda_d,r = A1^{-1} b_r + C1 (t_d - t)
        mask = force if rel == 0 else rel
        level = ramp if rel != 0 else (cp.c2 if ph == Phase.TAKEOFF else cp.beta)
        _solve_on(cw, mask, m, 1.0 + kf)
        for i in range(m):
            if (mask >> i) & 1:
                cw.lam_d[i] += level
                cw.lam_design[i] = level
    else:
        # (23), one wall released (r) and one kept (k), A = (1+K_f) A0:
        # lambda_r = (A1 - A2^2/A3)^{-1} (b_r - A2/A3 b_k) + C1 (t_d - t)
        # lambda_k = C2 + A3^{-1} (b_k - A2 (lambda_r - C1 (t_d - t)))
        # (23) is derived at t_d, where the released wall carries no force (25). Before
        # t_d it still carries C1 (t_d - t); removing that part from the coupling term
        # makes the kept wall carry exactly C2 throughout (the two agree at t_d).
        ir = 0 if (rel & 1) else 1
        ik = 1 - ir
        A1 = (1.0 + kf) * cw.A0[ir, ir]
        A2 = (1.0 + kf) * cw.A0[ir, ik]
        A3 = (1.0 + kf) * cw.A0[ik, ik]
        lr = (cw.b[ir] - A2 / A3 * cw.b[ik]) / (A1 - A2 * A2 / A3) + ramp
        lk = cp.c2 + (cw.b[ik] - A2 * (lr - ramp)) / A3
        cw.lam_d[ir] = lr
        cw.lam_d[ik] = lk
        cw.lam_design[ir] = ramp
        cw.lam_design[ik] = cp.c2
    takeoff_acceleration(cw, rel, m, 1.0 + kf, cp.takeoff_margin)
    # U_c = U_nc + sum_i H_i (-lambda_d,i + K_f (lambda_i - lambda_d,i)). During a
    # transition (new walls being approached) the measured P/h of the walls already active
    # is dominated by the impulses of the impacts, not a contact force: there the desired
    # force is applied feed-forward only (our choice; the paper's U_t^J leaves it open).
    # The measured force is fed back only where it is a force: the wall carried an impulse
    # in the previous step without an impact there (an impact's P/h is a Dirac's trace, and
    # feeding it back would kick the arm off the wall and re-excite the bouncing).
    fb = kf if (ph == Phase.CONSTRAINED or ph == Phase.TAKEOFF) else 0.0
    for i in range(m):
        if (force >> i) & 1:
            f = -cw.lam_d[i]
            if cw.lam_ok[i] != 0:
                f += fb * (cw.lam[i] - cw.lam_d[i])
            for k in range(n):
                u[k] += cw.Jq[i, k] * f


@inlined
def takeoff_acceleration(cw, rel, m, scale, margin):
    """The take-off acceleration of Prop. 4 on the released walls ``rel``:
    ``a > max(0, -A1 lambda_d,r(t_d-))`` componentwise, with A1 = scale * A0[r, r] the whole
    block of the released walls (two walls released together are coupled through its
    off-diagonal terms), plus ``margin`` [m/s^2]."""
    for i in range(m):
        if (rel >> i) & 1:
            a = 0.0
            for j in range(m):
                if (rel >> j) & 1:
                    a -= scale * cw.A0[i, j] * cw.lam_d[j]
            cw.a_takeoff[i] = (a if a > 0.0 else 0.0) + margin


@inlined
def _solve_on(cw, mask, m, scale):
    """cw.lam_d[mask] = (scale * A0[mask, mask])^{-1} b[mask] (m <= 2), zero elsewhere."""
    if m == 1 or mask == 1 or mask == 2:
        for i in range(m):
            cw.lam_d[i] = 0.0
            if (mask >> i) & 1:
                cw.lam_d[i] = cw.b[i] / (scale * cw.A0[i, i])
        return
    a = scale * cw.A0[0, 0]
    bb = scale * cw.A0[0, 1]
    cc = scale * cw.A0[1, 0]
    d = scale * cw.A0[1, 1]
    det = a * d - bb * cc
    cw.lam_d[0] = (d * cw.b[0] - bb * cw.b[1]) / det
    cw.lam_d[1] = (-cc * cw.b[0] + a * cw.b[1]) / det


# ----------------------------------------------------------------------------------------
# events and the phase machine
# ----------------------------------------------------------------------------------------
@inlined
def detect_events(rp, R, c, n, t, st, cp, cw, rep):
    """Event flags at time ``t`` (end of the step whose report is ``rep``).

    Also returns the mask of walls ready for a transition (17)."""
    m = rp.t_exit.shape[0]
    ev = 0
    ready = 0
    ph = st.phase
    if ph == Phase.FREE or ph == Phase.CONSTRAINED:
        # (17): walls not active whose reference gap is <= psi and decreasing, and that the
        # circle does cross
        reference_q(rp, R, c, n, t, cw.qnc, cw.dqnc, cw.ddqnc)
        nrm = 0.0
        for i in range(m):
            if (st.active >> i) & 1:
                continue
            if not np.isfinite(rp.t_exit[i]):
                continue
            g = cw.qnc[i]
            if g <= cp.psi and cw.dqnc[i] < 0.0:
                ready |= 1 << i
                nrm += g * g
        if ready != 0 and np.sqrt(nrm) <= cp.psi:
            ev |= EV_APPROACH
        else:
            ready = 0
    if ph == Phase.APPROACH:
        # t0: the first impact on an approached wall, or a contact with it that began
        # without one (the arm settled on the wall before or during the approach, e.g. a
        # heavier plant than the controller's model sagging onto it: a landing at zero
        # normal velocity, the degenerate impact of Newton's law)
        for i in range(m):
            if (st.target >> i) & 1 and (rep.impact[i] != 0 or rep.contact[i] != 0):
                ev |= EV_IMPACT
    # t_f: the accumulation is over once every approached (and active) wall has carried a
    # contact impulse in every step for settle_time (t - t_inf >= settle_time, t_inf the end
    # of the first step of that run), or, with the authors' rule, in two consecutive steps
    if (ph == Phase.IMPACTS and _all_impulse(st.target | st.active, rep, m)
            and np.isfinite(st.t_contact)
            and (cp.t_f_rule == T_F_TWO_STEPS or t - st.t_contact >= cp.settle_time - 1e-12)):
        ev |= EV_SETTLED
    if ph == Phase.CONSTRAINED and st.release != 0 and t >= st.t_d - 1e-12:
        ev |= EV_DETACH
    if ph == Phase.TAKEOFF and t >= st.t_d + cp.epsilon - 1e-12:
        ev |= EV_TAKEOFF_DONE
    return ev, ready


@inlined
def _entry_after(rp, qnc, dqnc, i, t):
    """Next re-entry instant of q^nc w.r.t. wall i at or after t; ``t`` itself if q^nc is
    already back inside and moving away from the wall (the transition outlasted the
    re-entry). Inside but still approaching (a transition that ended before q^nc left,
    as when the arm was already resting on the wall at tau0), the re-entry is the one
    after the coming exit."""
    if qnc[i] >= 0.0 and dqnc[i] >= 0.0:
        return t
    return next_time_after(rp.t_entry[i], rp.period, t)


@kernel
def plan_release(rp, R, c, n, t, st, cw):
    """On entering a constrained phase on ``st.active``: the walls to release next and t_d.

    t_d is the next instant at which q^nc re-enters the admissible side of an active wall
    ([MB08, §4, (iii)]), unless the reference first leaves through a wall not yet active (then
    the constrained phase ends with a new transition and nothing is released). If q^nc is
    already back inside w.r.t. an active wall (a transition that outlasted the re-entry),
    that wall is released at once: t_d = t."""
    m = rp.t_exit.shape[0]
    reference_q(rp, R, c, n, t, cw.qnc, cw.dqnc, cw.ddqnc)
    td = np.inf
    for i in range(m):
        if (st.active >> i) & 1:
            te = _entry_after(rp, cw.qnc, cw.dqnc, i, t)
            if np.isfinite(te) and te < td:
                td = te
    nxt = np.inf
    for i in range(m):
        if not (st.active >> i) & 1:
            tx = next_time_after(rp.t_exit[i], rp.period, t)
            if np.isfinite(tx) and tx < nxt:
                nxt = tx
    release = 0
    if np.isfinite(td) and td <= nxt:
        for i in range(m):
            if (st.active >> i) & 1:
                te = _entry_after(rp, cw.qnc, cw.dqnc, i, t)
                if np.isfinite(te) and abs(te - td) < 1e-9:
                    release |= 1 << i
    return release, td


@inlined
def apply_events(rp, R, c, n, t, st, stats, cp, cw, rep, ev, ready, V, V1):
    """Move the phase machine after a step and record the statistics of Prop. 1/Thm. 1.

    ``V``, ``V1`` are the values of the step just taken (at its start)."""
    m = rp.t_exit.shape[0]
    ph = st.phase
    row = st.row
    # statistics that accumulate every step
    if row >= 0:
        for i in range(m):
            pen = -rep.gap[i]
            if pen > stats[row].max_penetration:
                stats[row].max_penetration = pen
        if (ph == Phase.IMPACTS or ph == Phase.APPROACH) and st.rebound_open != 0:
            for i in range(m):
                if (st.target >> i) & 1 and rep.gap[i] > stats[row].H:
                    stats[row].H = rep.gap[i]
        if ph == Phase.CONSTRAINED:
            for i in range(m):
                if (st.active >> i) & 1:
                    stats[row].force_err_sum += abs(cw.lam[i] - cw.lam_design[i])
                    stats[row].force_ref_sum += abs(cw.lam_design[i])
            stats[row].force_n += 1
    # impacts on a wall after its designed detachment, credited to the transition that
    # had activated it
    for i in range(m):
        wr = cw.wall_row[i]
        if rep.impact[i] != 0 and wr >= 0 and (stats[wr].detached >> i) & 1 \
                and not (st.active >> i) & 1 and not (st.target >> i) & 1:
            stats[wr].impacts_after_td += 1
    if ph == Phase.IMPACTS:
        # impacts, impulse steps and the persistent contact of the approached walls
        impact = False
        impulse = False
        for i in range(m):
            if (st.target >> i) & 1:
                if rep.impact[i] != 0:
                    impact = True
                if rep.P[i] > 0.0:
                    impulse = True
        if impact:
            stats[row].n_impacts += 1
            st.rebound_open = 0
            st.jump_pending = 1
        else:
            st.flow_pending = 1  # V changes by the flow of (10)-(12) only: condition (c)
        if impulse:
            stats[row].n_impulse_steps += 1
        if _all_impulse(st.target | st.active, rep, m):
            if not np.isfinite(st.t_contact):
                st.t_contact = t
                stats[row].V_t_inf = V
        else:
            st.t_contact = np.nan
    new = next_phase(ph, ev, (st.active & ~st.release) != 0)
    if new == ph:
        return
    if new == Phase.APPROACH:  # a transition starts: tau0
        if ph == Phase.FREE:
            st.cycle += 1
        # the statistics table is preallocated: past its end the last row is reused (the
        # Python side warns), so that every stats[row] below stays in bounds
        st.row = st.n_rows if st.n_rows < stats.shape[0] else stats.shape[0] - 1
        st.n_rows += 1
        row = st.row
        st.target = ready
        st.tau0 = t
        st.tau1 = t + cp.delta + cp.descent
        st.t0 = np.nan
        st.t_f = np.nan
        st.t_contact = np.nan
        st.depth = np.nan  # set from V(tau0) by the first APPROACH step
        st.release = 0
        # frozen values of (16): the reference at tau0, blended if a blend is running (the
        # blend goes on under the deceleration of the approach: q_d* stays continuous)
        base_reference(rp, R, c, n, t, st.active, st.t_blend, cp.blend_time, cw.q_blend0,
                       cw.q_frozen, cw.tmp, cw.tmp2)
        stats[row].cycle = st.cycle
        stats[row].walls = ready
        nrm = 0.0
        for i in range(m):
            if (ready >> i) & 1:
                nrm += cw.qnc[i] * cw.qnc[i]  # q^nc(tau0), from detect_events at this t
        stats[row].q_nc_tau0 = np.sqrt(nrm)
        stats[row].tau0 = t
        stats[row].tau1 = st.tau1
        stats[row].n_impacts = 0
    elif new == Phase.IMPACTS:  # first impact t0
        st.t0 = t
        stats[row].t0 = t
        stats[row].V_t0_minus = V
        by_impact = False
        gap2 = 0.0
        for i in range(m):
            if (st.target >> i) & 1:
                gap2 += rep.gap[i] * rep.gap[i]
                if rep.P[i] > 0.0:
                    stats[row].n_impulse_steps = 1
                if rep.impact[i] != 0:
                    by_impact = True
        stats[row].eps_t0 = np.sqrt(gap2)  # ||q_p(t0)||: the epsilon of a p_eps-impact
        if by_impact:
            stats[row].n_impacts = 1
            st.jump_pending = 1
            st.first_jump = 1
            st.rebound_open = 1
        else:  # a contact without an impact: no jump of V, no rebound
            stats[row].n_impacts = 0
            stats[row].t0_by_contact = 1
            st.jump_pending = 0
            st.first_jump = 0
            st.rebound_open = 0
        st.t_contact = t if _all_impulse(st.target | st.active, rep, m) else np.nan
        if np.isfinite(st.t_contact):
            stats[row].V_t_inf = V
    elif new == Phase.CONSTRAINED and ph == Phase.IMPACTS:
        # accumulation over: t_f = now, the instant U_c takes over (the phase timeline
        # switches here too); t_inf = the start of the persistent contact that decided it
        st.t_f = t
        stats[row].t_f = t
        stats[row].t_inf = st.t_contact
        for i in range(m):
            if (st.target >> i) & 1:
                cw.wall_row[i] = row
        st.active |= st.target
        st.target = 0
        # the tangential blend starts from the frozen values of this transition
        for i in range(n):
            cw.q_blend0[i] = cw.q_frozen[i]
        st.t_blend = t
        st.release, st.t_d = plan_release(rp, R, c, n, t, st, cw)
    elif new == Phase.TAKEOFF:  # detachment t_d, recorded in the row of the transition of each wall
        for i in range(m):
            if (st.release >> i) & 1 and cw.wall_row[i] >= 0:
                stats[cw.wall_row[i]].t_d = st.t_d
                stats[cw.wall_row[i]].detached |= 1 << i
        takeoff_coefficients(rp, R, c, n, st.t_d, cp, cw)
    elif new == Phase.CONSTRAINED and ph == Phase.TAKEOFF:  # take-off over, some walls stay active
        st.active &= ~st.release
        st.release = 0
        st.release, st.t_d = plan_release(rp, R, c, n, t, st, cw)
        st.t_blend = -np.inf
    elif new == Phase.FREE:  # back to free motion
        st.active &= ~st.release
        st.release = 0
        st.t_blend = -np.inf
    st.phase = new


@inlined
def _all_impulse(mask, rep, m):
    """Every wall of ``mask`` carried a contact impulse (P > 0) in the step."""
    for i in range(m):
        if (mask >> i) & 1 and not rep.P[i] > 0.0:
            return False
    return True


@inlined
def account_jump(st, stats, V):
    """sigma_V of the impact step just taken: V(t_l+) - V(t_l-) [MB08, (34)-(37)]."""
    if st.jump_pending == 0:
        return
    row = st.row
    sig = V - st.V_prev
    if st.first_jump != 0:
        stats[row].sigma_V_first = sig
        st.first_jump = 0
    else:
        stats[row].sigma_V_rest += sig
        stats[row].n_jumps_rest += 1
        if sig > stats[row].sigma_V_rest_max:
            stats[row].sigma_V_rest_max = sig
    stats[row].V_t_f = V  # V after the latest step of [t0, t_f]: V(t_f) once it is over
    st.jump_pending = 0


@inlined
def account_flow(st, stats, V):
    """The change of V over the step just taken in [t0, t_f] without an impact: the flow
    between impacts of condition (c) of Prop. 1 [MB08, (30)-(33)]."""
    if st.flow_pending == 0:
        return
    stats[st.row].flow_V_sum += V - st.V_prev
    stats[st.row].V_t_f = V  # V after the latest step of [t0, t_f]: V(t_f) once it is over
    st.flow_pending = 0


@kernel
def set_depth(st, stats, cp, V, V1):
    """The depth of (14) from V(tau0) [MB08, eq. (14)]: ``phi V^(1/3)(tau0)`` as printed
    (DEPTH_PRINTED), or clamped to [depth_min, depth_max] (DEPTH_V13_BOUNDED), or the
    authors' ``alpha sqrt(V1(tau0))`` clamped (DEPTH_ALPHA_SQRT_V1)."""
    if cp.depth_law == DEPTH_ALPHA_SQRT_V1:
        d = cp.alpha * np.sqrt(V1)
    else:
        d = cp.phi * V ** (1.0 / 3.0)
    if cp.depth_law != DEPTH_PRINTED:
        if d < cp.depth_min:
            d = cp.depth_min
        if d > cp.depth_max:
            d = cp.depth_max
    st.depth = d
    st.V_tau0 = V
    st.V1_tau0 = V1
    stats[st.row].V_tau0 = V
    stats[st.row].depth = d
