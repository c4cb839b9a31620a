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

from sim.jit import callee, inlined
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
    "blend_time", "t_f_rule", "transition_budget", "grid_slack",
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
    "lam_d", "lambda_target", "b", "A0", "MinvH", "a_takeoff", "lam_ok", "wall_row",
    "t_nc",
])
# q_d_star, s_bar: q_d* and s-bar of (12)-(16). Cvr: C(theta, dtheta) v_r only (q^nc and
# its derivatives live in qnc, dqnc, ddqnc). q_frozen: the frozen values of (16) at tau0;
# q_blend0: the start values of the tangential blend after t_f (see base_reference).
# lam_d: lambda_d of (19)/(22)/(23), the whole desired force (model feed-forward A^{-1} b
# included); lambda_target: the contact force the design makes the closed loop exert, its
# designed level alone (beta of (22), C2 and C1 (t_d - t) of (23); Remark 6: lambda_p =
# beta). The decimated trace keeps it as ``lam_design``. t_nc (1,): the instant whose
# q^nc qnc, dqnc, ddqnc hold (NaN: none; see reference_nc).


def make_ctrl_work(n: int, m: int) -> CtrlWork:
    mm = max(m, 1)
    z = np.zeros
    return CtrlWork(
        z(n), z(n), z((n, n)), z((n, n)), z((2, n)), z((n, n)), z(n, np.int64), z(n), z(n),
        z(n), z(n), z(n), z(n), z(n), z(n), z(n), z(n), z(n), z(n), z(n), z(n), z(n), z(n),
        z(n), z(n), z(n), z(n), z(n), z(n), z(n), z((n, 4)), z(mm), z(mm), z(mm), z(mm),
        z((mm, mm)), z((n, mm)), z(mm), z(mm, np.int64), np.full(mm, -1, np.int64),
        np.full(1, np.nan),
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
def reference_nc(ref, R, c, n, t, ctrl_work):
    """q^nc(t), dq^nc(t), ddq^nc(t) into ``ctrl_work.qnc``, ``.dqnc``, ``.ddqnc``, computed
    once per instant: ``ctrl_work.t_nc[0]`` is the instant they hold (NaN: none).

    In the free and constrained phases the reference at t_{k+1} is read twice: by the
    events of step k (17) and by the law of step k + 1 (its q_d). The second read is a copy
    of the first (the same values: the same kernel on the same arguments). The instant is
    forgotten at the start of every compiled call (:func:`forget_reference`), so that a
    reference changed between calls (an environment's reset) is never read stale."""
    if ctrl_work.t_nc[0] != t:
        reference_q(ref, R, c, n, t, ctrl_work.qnc, ctrl_work.dqnc, ctrl_work.ddqnc)
        ctrl_work.t_nc[0] = t


@inlined
def reference_at(ref, R, c, n, t, ctrl_work, q, dq, ddq):
    """q^nc(t), dq^nc(t), ddq^nc(t) into ``q``, ``dq``, ``ddq``, through
    :func:`reference_nc` (computed once per instant; ``ctrl_work.qnc`` then holds it)."""
    reference_nc(ref, R, c, n, t, ctrl_work)
    for i in range(n):
        q[i] = ctrl_work.qnc[i]
        dq[i] = ctrl_work.dqnc[i]
        ddq[i] = ctrl_work.ddqnc[i]


@inlined
def forget_reference(ctrl_work):
    """Forget the instant of :func:`reference_nc` (the start of a compiled call)."""
    ctrl_work.t_nc[0] = np.nan


@inlined
def base_reference(ref, R, c, n, t, active, t_blend, blend_time, ctrl_work, q, dq, ddq):
    """The reference tracked outside transitions: q^nc projected on the active walls
    ([MB08, §4, item (ii)]), with the tangential coordinates blended (C²) from their values
    ``ctrl_work.q_blend0`` at t_blend (the frozen values of the transition that ended there)
    into the projection over ``blend_time``. The same blended reference is re-timed by the
    deceleration of the next transition, so that q_d* is continuous at its tau0 and
    tau0 + delta even when it starts inside the blend. q^nc(t) comes from
    :func:`reference_at`."""
    reference_at(ref, R, c, n, t, ctrl_work, q, dq, ddq)
    q_blend0 = ctrl_work.q_blend0
    sg, dsg, ddsg = _quintic_blend((t - t_blend) / blend_time)
    if sg < 1.0:  # a blend under way (the rates are read only then)
        dsg /= blend_time
        ddsg /= blend_time * blend_time
    m = ref.t_exit.shape[0]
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
def approach_trajectory(ref, R, c, n, t, switching, ctrl_params, ctrl_work):
    """q_d* (= q_d) on [tau0, t0): the deceleration of §4.2 over delta, then the cubic (14)-
    (15) of the approached coordinates down to -depth, the other coordinates frozen (16)."""
    u = t - switching.tau0
    delta = ctrl_params.delta
    m = ref.t_exit.shape[0]
    if u < delta - ctrl_params.grid_slack:
        # q_d*(t) = r(tau0 + sig(u)), sig(u) = u (u - delta)^2 / delta^2
        sig = u * (u - delta) * (u - delta) / (delta * delta)
        dsig = (u - delta) * (3.0 * u - delta) / (delta * delta)
        ddsig = (6.0 * u - 4.0 * delta) / (delta * delta)
        base_reference(ref, R, c, n, switching.tau0 + sig, switching.active,
                       switching.t_blend, ctrl_params.blend_time, ctrl_work,
                       ctrl_work.q_d_star, ctrl_work.dq_d_star, ctrl_work.ddq_d_star)
        for i in range(n):
            ctrl_work.ddq_d_star[i] = (ctrl_work.ddq_d_star[i] * dsig * dsig
                                       + ctrl_work.dq_d_star[i] * ddsig)
            ctrl_work.dq_d_star[i] = ctrl_work.dq_d_star[i] * dsig
        return
    tp = (u - delta) / ctrl_params.descent
    for i in range(n):
        if i < m and (switching.target >> i) & 1:
            a0 = ctrl_work.q_frozen[i]
            A = a0 + switching.depth
            if tp < 1.0 - ctrl_params.grid_slack / ctrl_params.descent:
                ctrl_work.q_d_star[i] = 2.0 * A * tp * tp * tp - 3.0 * A * tp * tp + a0
                ctrl_work.dq_d_star[i] = (6.0 * A * tp * tp - 6.0 * A * tp) / ctrl_params.descent
                ctrl_work.ddq_d_star[i] = ((12.0 * A * tp - 6.0 * A)
                                           / (ctrl_params.descent * ctrl_params.descent))
            else:
                ctrl_work.q_d_star[i] = -switching.depth
                ctrl_work.dq_d_star[i] = 0.0
                ctrl_work.ddq_d_star[i] = 0.0
        elif i < m and (switching.active >> i) & 1:
            ctrl_work.q_d_star[i] = 0.0
            ctrl_work.dq_d_star[i] = 0.0
            ctrl_work.ddq_d_star[i] = 0.0
        else:
            ctrl_work.q_d_star[i] = ctrl_work.q_frozen[i]
            ctrl_work.dq_d_star[i] = 0.0
            ctrl_work.ddq_d_star[i] = 0.0


@inlined
def desired_outside_transitions(ref, R, c, n, t, switching, ctrl_params, ctrl_work):
    """q_d = q_d* of the free and constrained phases, with derivatives: the reference
    projected on the active walls (:func:`base_reference`)."""
    base_reference(ref, R, c, n, t, switching.active, switching.t_blend,
                   ctrl_params.blend_time, ctrl_work,
                   ctrl_work.qd, ctrl_work.dqd, ctrl_work.ddqd)
    for i in range(n):
        ctrl_work.q_d_star[i] = ctrl_work.qd[i]
        ctrl_work.dq_d_star[i] = ctrl_work.dqd[i]
        ctrl_work.ddq_d_star[i] = ctrl_work.ddqd[i]


@inlined
def desired(ref, R, c, n, t, switching, ctrl_params, ctrl_work):
    """q_d (Lyapunov function) and q_d* (input) of the phase in force, with derivatives."""
    ph = switching.phase
    m = ref.t_exit.shape[0]
    if ph == Phase.FREE or ph == Phase.CONSTRAINED:  # FREE / CONSTRAINED: the (projected) reference
        desired_outside_transitions(ref, R, c, n, t, switching, ctrl_params, ctrl_work)
    elif ph == Phase.APPROACH:  # APPROACH: q_d = q_d*
        approach_trajectory(ref, R, c, n, t, switching, ctrl_params, ctrl_work)
        for i in range(n):
            ctrl_work.qd[i] = ctrl_work.q_d_star[i]
            ctrl_work.dqd[i] = ctrl_work.dq_d_star[i]
            ctrl_work.ddqd[i] = ctrl_work.ddq_d_star[i]
    elif ph == Phase.IMPACTS:  # IMPACTS: (q_d)_p = 0, q_d* = -depth on the approached walls
        for i in range(n):
            ctrl_work.dqd[i] = 0.0
            ctrl_work.ddqd[i] = 0.0
            ctrl_work.dq_d_star[i] = 0.0
            ctrl_work.ddq_d_star[i] = 0.0
            if i < m and ((switching.target | switching.active) >> i) & 1:
                ctrl_work.qd[i] = 0.0
                ctrl_work.q_d_star[i] = -switching.depth if (switching.target >> i) & 1 else 0.0
            else:
                ctrl_work.qd[i] = ctrl_work.q_frozen[i]
                ctrl_work.q_d_star[i] = ctrl_work.q_frozen[i]
    else:  # TAKEOFF: q_r* of (26) on the released walls, projection elsewhere
        base_reference(ref, R, c, n, t, switching.active & ~switching.release, switching.t_blend,
                       ctrl_params.blend_time,
                       ctrl_work, ctrl_work.qd, ctrl_work.dqd, ctrl_work.ddqd)
        x = (t - switching.t_d) / ctrl_params.epsilon
        eps = ctrl_params.epsilon
        for i in range(min(n, m)):
            if (switching.release >> i) & 1:
                a = ctrl_work.a_takeoff[i]
                k3 = ctrl_work.coef[i, 1]
                k4 = ctrl_work.coef[i, 2]
                k5 = ctrl_work.coef[i, 3]
                ctrl_work.qd[i] = (0.5 * a * eps * eps * x * x + k3 * x ** 3 + k4 * x ** 4
                                   + k5 * x ** 5)
                ctrl_work.dqd[i] = (a * eps * eps * x + 3.0 * k3 * x * x + 4.0 * k4 * x ** 3
                             + 5.0 * k5 * x ** 4) / eps
                ctrl_work.ddqd[i] = (a * eps * eps + 6.0 * k3 * x + 12.0 * k4 * x * x
                              + 20.0 * k5 * x ** 3) / (eps * eps)
        for i in range(n):
            ctrl_work.q_d_star[i] = ctrl_work.qd[i]
            ctrl_work.dq_d_star[i] = ctrl_work.dqd[i]
            ctrl_work.ddq_d_star[i] = ctrl_work.ddqd[i]


@callee
def takeoff_coefficients(ref, R, c, n, t_d, ctrl_params, ctrl_work):
    """Quintic q_r*(t_d + x eps) = a eps² x²/2 + k3 x³ + k4 x⁴ + k5 x⁵ of (26): zero value and
    velocity at t_d, acceleration ``a`` (cw.a_takeoff), and q^nc's value, velocity and
    acceleration at t_d + eps (so that q_d is C² where it rejoins the reference)."""
    eps = ctrl_params.epsilon
    reference_nc(ref, R, c, n, t_d + eps, ctrl_work)
    m = ref.t_exit.shape[0]
    for i in range(min(n, m)):
        a = ctrl_work.a_takeoff[i]
        P = ctrl_work.qnc[i] - 0.5 * a * eps * eps
        Vn = eps * ctrl_work.dqnc[i] - a * eps * eps
        An = eps * eps * ctrl_work.ddqnc[i] - a * eps * eps
        ctrl_work.coef[i, 0] = a
        ctrl_work.coef[i, 1] = 10.0 * P - 4.0 * Vn + 0.5 * An
        ctrl_work.coef[i, 2] = -15.0 * P + 7.0 * Vn - An
        ctrl_work.coef[i, 3] = 6.0 * P - 3.0 * Vn + 0.5 * An


# ----------------------------------------------------------------------------------------
# the law
# ----------------------------------------------------------------------------------------
@inlined
def control_law(model, ref, R, c, ctrl_params, t, theta, dtheta, switching, ctrl_work, model_work,
                M, L, G, u):
    """Joint torques ``u`` of the phase in force at (t, theta, dtheta); returns (V, V1).

    ``cw.lam`` must hold the measured contact forces (previous impulse / h) and
    ``cw.lam_ok`` whether each is a persistent-contact force (no impact in that step).
    """
    n = model.n
    m = ref.t_exit.shape[0]
    g1 = ctrl_params.gamma1
    g2 = ctrl_params.gamma2
    kinematics(model, theta, model_work)
    mass_matrix(model, model_work, M)
    mass_matrix_derivative(model, model_work)
    gravity_vector(model, model_work, G)
    paper_coordinates(model, model_work, theta, dtheta, R, c, ctrl_work.q, ctrl_work.dq,
                      ctrl_work.Jq, ctrl_work.dJq, ctrl_work.Jd)
    lu_factor(ctrl_work.Jq, ctrl_work.LU, ctrl_work.piv, n)
    desired(ref, R, c, n, t, switching, ctrl_params, ctrl_work)
    ph = switching.phase
    for i in range(n):
        ctrl_work.qt[i] = ctrl_work.q[i] - ctrl_work.qd[i]
        ctrl_work.s[i] = ctrl_work.dq[i] - ctrl_work.dqd[i] + g2 * ctrl_work.qt[i]
        if ph == Phase.IMPACTS:  # U_t after t0 feeds back s-bar, built on q_d* [MB08, (12)]
            ctrl_work.s_bar[i] = (ctrl_work.dq[i] - ctrl_work.dq_d_star[i]
                                  + g2 * (ctrl_work.q[i] - ctrl_work.q_d_star[i]))
        else:
            ctrl_work.s_bar[i] = ctrl_work.s[i]
        ctrl_work.dqr[i] = ctrl_work.dqd[i] - g2 * ctrl_work.qt[i]
        ctrl_work.ddqr[i] = ctrl_work.ddqd[i] - g2 * (ctrl_work.dq[i] - ctrl_work.dqd[i])
    # v_r = Jq^{-1} dq_r, a_r = Jq^{-1} (ddq_r - dJq v_r)
    lu_solve(ctrl_work.LU, ctrl_work.piv, ctrl_work.dqr, ctrl_work.vr, n)
    for i in range(n):
        s = ctrl_work.ddqr[i]
        for k in range(n):
            s -= ctrl_work.dJq[i, k] * ctrl_work.vr[k]
        ctrl_work.tmp[i] = s
    lu_solve(ctrl_work.LU, ctrl_work.piv, ctrl_work.tmp, ctrl_work.ar, n)
    coriolis_times(model, model_work, dtheta, ctrl_work.vr, ctrl_work.Cvr)
    # U_nc = M a_r + C v_r + G - gamma1 Jq^T s  [MB08, (12)] (joint-space image)
    for i in range(n):
        s = ctrl_work.Cvr[i] + G[i]
        for k in range(n):
            s += M[i, k] * ctrl_work.ar[k] - g1 * ctrl_work.Jq[k, i] * ctrl_work.s_bar[k]
        ctrl_work.unc[i] = s
        u[i] = s
    # V = 1/2 s' M_q s + gamma1 gamma2 q~' q~  [MB08, (13)], M_q = Jq^{-T} M Jq^{-1}
    lu_solve(ctrl_work.LU, ctrl_work.piv, ctrl_work.s, ctrl_work.tmp, n)
    V1 = 0.0
    qq = 0.0
    for i in range(n):
        for k in range(n):
            V1 += 0.5 * ctrl_work.tmp[i] * M[i, k] * ctrl_work.tmp[k]
        qq += ctrl_work.qt[i] * ctrl_work.qt[i]
    V = V1 + g1 * g2 * qq
    # force control on the walls the arm is constrained on
    force = switching.active
    if ph == Phase.TAKEOFF:
        force = switching.active & ~switching.release
    for i in range(m):
        ctrl_work.lam_d[i] = 0.0
        ctrl_work.lambda_target[i] = 0.0
    if force != 0 or (ph == Phase.CONSTRAINED and switching.release != 0):
        # the Cholesky factor L of M: only the force control solves with M (none of the
        # free motion's substeps needs it)
        cholesky(M, L, n)
        _force_control(model, ref, ctrl_params, t, dtheta, switching, ctrl_work, model_work, L, G,
                       u, force, ph)
    return V, V1


@inlined
def _force_control(model, ref, ctrl_params, t, dtheta, switching, ctrl_work, model_work, L, G, u,
                   force, ph):
    """lambda_d of (19)/(22) (beta) or (23) with C1 (t_d - t) (Prop. 4), and
    U_c = U_nc - P_d + K_f (P_q - P_d) [MB08, (12)] on the walls in ``force``."""
    n = model.n
    m = ref.t_exit.shape[0]
    kf = ctrl_params.k_f
    # b = D_p ddq without contact force: Jq M^{-1}(u_nc - C dtheta - G) + dJq dtheta
    coriolis_vector(model, model_work, dtheta, ctrl_work.Cv)
    for i in range(n):
        ctrl_work.tmp[i] = ctrl_work.unc[i] - ctrl_work.Cv[i] - G[i]
    cholesky_solve(L, ctrl_work.tmp, ctrl_work.tmp2, n)
    for i in range(m):
        s = 0.0
        for k in range(n):
            s += ctrl_work.Jq[i, k] * ctrl_work.tmp2[k] + ctrl_work.dJq[i, k] * dtheta[k]
        ctrl_work.b[i] = s
    # Delassus in q: A0_ij = H_i' M^{-1} H_j with H_i = Jq[i, :]
    for j in range(m):
        for k in range(n):
            ctrl_work.tmp[k] = ctrl_work.Jq[j, k]
        cholesky_solve(L, ctrl_work.tmp, ctrl_work.tmp2, n)
        for k in range(n):
            ctrl_work.MinvH[k, j] = ctrl_work.tmp2[k]
    for i in range(m):
        for j in range(m):
            s = 0.0
            for k in range(n):
                s += ctrl_work.Jq[i, k] * ctrl_work.MinvH[k, j]
            ctrl_work.A0[i, j] = s
    rel = switching.release if ph == Phase.CONSTRAINED else 0
    keep = force & ~rel
    # A = (1 + K_f) A0; lambda_d on the walls in `force`
    ramp = ctrl_params.c1 * (switching.t_d - t) if rel != 0 else 0.0
    if ramp < 0.0:
        ramp = 0.0
    if rel == 0 or keep == 0:
        # (22): lambda_d = beta + A^{-1} b on the active set (beta -> C2 during a take-off),
        # or (23) with p - r = 0: lambda_d,r = A1^{-1} b_r + C1 (t_d - t)
        mask = force if rel == 0 else rel
        level = ramp if rel != 0 else (ctrl_params.c2 if ph == Phase.TAKEOFF else ctrl_params.beta)
        _solve_on(ctrl_work, mask, m, 1.0 + kf)
        for i in range(m):
            if (mask >> i) & 1:
                ctrl_work.lam_d[i] += level
                ctrl_work.lambda_target[i] = level
    else:
        # (23), one wall released (r) and one kept (k), A = (1+K_f) A0:
        # lambda_r = (A1 - A2^2/A3)^{-1} (b_r - A2/A3 b_k) + C1 (t_d - t)
        # lambda_k = C2 + A3^{-1} (b_k - A2 (lambda_r - C1 (t_d - t)))
        # (23) is derived at t_d, where the released wall carries no force (25). Before
        # t_d it still carries C1 (t_d - t); removing that part from the coupling term
        # makes the kept wall carry exactly C2 throughout (the two agree at t_d).
        ir = 0 if (rel & 1) else 1
        ik = 1 - ir
        A1 = (1.0 + kf) * ctrl_work.A0[ir, ir]
        A2 = (1.0 + kf) * ctrl_work.A0[ir, ik]
        A3 = (1.0 + kf) * ctrl_work.A0[ik, ik]
        lr = (ctrl_work.b[ir] - A2 / A3 * ctrl_work.b[ik]) / (A1 - A2 * A2 / A3) + ramp
        lk = ctrl_params.c2 + (ctrl_work.b[ik] - A2 * (lr - ramp)) / A3
        ctrl_work.lam_d[ir] = lr
        ctrl_work.lam_d[ik] = lk
        ctrl_work.lambda_target[ir] = ramp
        ctrl_work.lambda_target[ik] = ctrl_params.c2
    takeoff_acceleration(ctrl_work, rel, m, 1.0 + kf, ctrl_params.takeoff_margin)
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
            f = -ctrl_work.lam_d[i]
            if ctrl_work.lam_ok[i] != 0:
                f += fb * (ctrl_work.lam[i] - ctrl_work.lam_d[i])
            for k in range(n):
                u[k] += ctrl_work.Jq[i, k] * f


@inlined
def takeoff_acceleration(ctrl_work, rel, m, scale, margin):
    """The take-off acceleration of Prop. 4 on the released walls ``rel``:
    ``a > max(0, -A1 lambda_d,r(t_d-))`` componentwise, with A1 = scale * A0[r, r] the whole
    block of the released walls (two walls released together are coupled through its
    off-diagonal terms), plus ``margin`` [m/s^2]."""
    for i in range(m):
        if (rel >> i) & 1:
            a = 0.0
            for j in range(m):
                if (rel >> j) & 1:
                    a -= scale * ctrl_work.A0[i, j] * ctrl_work.lam_d[j]
            ctrl_work.a_takeoff[i] = (a if a > 0.0 else 0.0) + margin


@inlined
def _solve_on(ctrl_work, mask, m, scale):
    """cw.lam_d[mask] = (scale * A0[mask, mask])^{-1} b[mask] (m <= 2), zero elsewhere."""
    if m == 1 or mask == 1 or mask == 2:
        for i in range(m):
            ctrl_work.lam_d[i] = 0.0
            if (mask >> i) & 1:
                ctrl_work.lam_d[i] = ctrl_work.b[i] / (scale * ctrl_work.A0[i, i])
        return
    a = scale * ctrl_work.A0[0, 0]
    bb = scale * ctrl_work.A0[0, 1]
    cc = scale * ctrl_work.A0[1, 0]
    d = scale * ctrl_work.A0[1, 1]
    det = a * d - bb * cc
    ctrl_work.lam_d[0] = (d * ctrl_work.b[0] - bb * ctrl_work.b[1]) / det
    ctrl_work.lam_d[1] = (-cc * ctrl_work.b[0] + a * ctrl_work.b[1]) / det


# ----------------------------------------------------------------------------------------
# events and the phase machine
# ----------------------------------------------------------------------------------------
@inlined
def detect_events(ref, R, c, n, t, switching, ctrl_params, ctrl_work, report):
    """Event flags at time ``t`` (end of the step whose report is ``rep``).

    Also returns the mask of walls ready for a transition (17)."""
    m = ref.t_exit.shape[0]
    events = 0
    ready = 0
    ph = switching.phase
    if ph == Phase.FREE or ph == Phase.CONSTRAINED:
        # (17): walls not active whose reference gap is <= psi and decreasing, and that the
        # circle does cross
        reference_nc(ref, R, c, n, t, ctrl_work)
        nrm = 0.0
        for i in range(m):
            if (switching.active >> i) & 1:
                continue
            if not np.isfinite(ref.t_exit[i]):
                continue
            g = ctrl_work.qnc[i]
            if g <= ctrl_params.psi and ctrl_work.dqnc[i] < 0.0:
                ready |= 1 << i
                nrm += g * g
        if ready != 0 and np.sqrt(nrm) <= ctrl_params.psi:
            events |= EV_APPROACH
        else:
            ready = 0
    if ph == Phase.APPROACH:
        # t0: the first impact on an approached wall, or a contact with it that began
        # without one (the arm settled on the wall before or during the approach, e.g. a
        # heavier plant than the controller's model sagging onto it: a landing at zero
        # normal velocity, the degenerate impact of Newton's law)
        for i in range(m):
            if (switching.target >> i) & 1 and (report.impact[i] != 0 or report.contact[i] != 0):
                events |= EV_IMPACT
    # t_f: the accumulation is over once every approached (and active) wall has carried a
    # contact impulse in every step for settle_time (t - t_inf >= settle_time, t_inf the end
    # of the first step of that run), or, with the authors' rule, in two consecutive steps
    if (ph == Phase.IMPACTS and _all_impulse(switching.target | switching.active, report, m)
            and np.isfinite(switching.t_contact)
            and (ctrl_params.t_f_rule == T_F_TWO_STEPS
                 or t - switching.t_contact >= ctrl_params.settle_time - 1e-12)):
        events |= EV_SETTLED
    if ph == Phase.CONSTRAINED and switching.release != 0 and t >= switching.t_d - 1e-12:
        events |= EV_DETACH
    if ph == Phase.TAKEOFF and t >= switching.t_d + ctrl_params.epsilon - 1e-12:
        events |= EV_TAKEOFF_DONE
    return events, ready


@inlined
def _entry_after(ref, qnc, dqnc, i, t):
    """Next re-entry instant of q^nc w.r.t. wall i at or after t; ``t`` itself if q^nc is
    already back inside and moving away from the wall (the transition outlasted the
    re-entry). Inside but still approaching (a transition that ended before q^nc left,
    as when the arm was already resting on the wall at tau0), the re-entry is the one
    after the coming exit."""
    if qnc[i] >= 0.0 and dqnc[i] >= 0.0:
        return t
    return next_time_after(ref.t_entry[i], ref.period, t)


@callee
def plan_release(ref, R, c, n, t, switching, ctrl_work):
    """On entering a constrained phase on ``st.active``: the walls to release next and t_d.

    t_d is the next instant at which q^nc re-enters the admissible side of an active wall
    ([MB08, §4, (iii)]), unless the reference first leaves through a wall not yet active (then
    the constrained phase ends with a new transition and nothing is released). If q^nc is
    already back inside w.r.t. an active wall (a transition that outlasted the re-entry),
    that wall is released at once: t_d = t."""
    m = ref.t_exit.shape[0]
    reference_nc(ref, R, c, n, t, ctrl_work)
    td = np.inf
    for i in range(m):
        if (switching.active >> i) & 1:
            te = _entry_after(ref, ctrl_work.qnc, ctrl_work.dqnc, i, t)
            if np.isfinite(te) and te < td:
                td = te
    nxt = np.inf
    for i in range(m):
        if not (switching.active >> i) & 1:
            tx = next_time_after(ref.t_exit[i], ref.period, t)
            if np.isfinite(tx) and tx < nxt:
                nxt = tx
    release = 0
    if np.isfinite(td) and td <= nxt:
        for i in range(m):
            if (switching.active >> i) & 1:
                te = _entry_after(ref, ctrl_work.qnc, ctrl_work.dqnc, i, t)
                if np.isfinite(te) and abs(te - td) < 1e-9:
                    release |= 1 << i
    return release, td


@inlined
def transition_deadline(ref, tau0, target, ctrl_params):
    """The deadline of the transition I_k that starts at ``tau0`` on the walls of
    ``target`` (bit mask): ``min(tau0 + transition_budget, t_d_plan - epsilon)``.

    Both terms come from the design and the reference's schedule, never from the state,
    so that no torque can move them. ``transition_budget`` (default ``2 (delta +
    descent)``) bounds lambda[I_k] (Prop. 1 a)); t_d_plan is the planned detachment from
    the approached walls, the next re-entry of q^nc through one of them ([MB08, §4 (iii)]),
    and the transition must end an ``epsilon`` (the take-off of Prop. 4) before it, so
    that a constrained phase [t_f, t_d] exists at all (docs/transition_deadline.md)."""
    m = ref.t_exit.shape[0]
    deadline = tau0 + ctrl_params.transition_budget
    for i in range(m):
        if (target >> i) & 1:
            te = next_time_after(ref.t_entry[i], ref.period, tau0)
            if np.isfinite(te) and te - ctrl_params.epsilon < deadline:
                deadline = te - ctrl_params.epsilon
    return deadline


@inlined
def apply_events(ref, R, c, n, t, switching, stats, ctrl_params, ctrl_work, report, events, ready,
                 V, V1):
    """Move the phase machine after a step and record the statistics of Prop. 1/Thm. 1.

    ``V``, ``V1`` are the values of the step just taken (at its start)."""
    m = ref.t_exit.shape[0]
    ph = switching.phase
    row = switching.row
    # statistics that accumulate every step
    if row >= 0:
        for i in range(m):
            pen = -report.gap[i]
            if pen > stats[row].max_penetration:
                stats[row].max_penetration = pen
        if (ph == Phase.IMPACTS or ph == Phase.APPROACH) and switching.rebound_open != 0:
            for i in range(m):
                if (switching.target >> i) & 1 and report.gap[i] > stats[row].H:
                    stats[row].H = report.gap[i]
        if ph == Phase.CONSTRAINED:
            for i in range(m):
                if (switching.active >> i) & 1:
                    stats[row].force_err_sum += abs(ctrl_work.lam[i] - ctrl_work.lambda_target[i])
                    stats[row].force_ref_sum += abs(ctrl_work.lambda_target[i])
            stats[row].force_n += 1
    # impacts on a wall after its designed detachment, credited to the transition that
    # had activated it
    for i in range(m):
        wr = ctrl_work.wall_row[i]
        if report.impact[i] != 0 and wr >= 0 and (stats[wr].detached >> i) & 1 \
                and not (switching.active >> i) & 1 and not (switching.target >> i) & 1:
            stats[wr].impacts_after_td += 1
    if ph == Phase.IMPACTS:
        # impacts, impulse steps and the persistent contact of the approached walls
        impact = False
        impulse = False
        for i in range(m):
            if (switching.target >> i) & 1:
                if report.impact[i] != 0:
                    impact = True
                if report.P[i] > 0.0:
                    impulse = True
        if impact:
            stats[row].n_impacts += 1
            switching.rebound_open = 0
            switching.jump_pending = 1
        else:
            switching.flow_pending = 1  # V changes by the flow of (10)-(12) only: condition (c)
        if impulse:
            stats[row].n_impulse_steps += 1
        if _all_impulse(switching.target | switching.active, report, m):
            if not np.isfinite(switching.t_contact):
                switching.t_contact = t
                stats[row].V_t_inf = V
        else:
            switching.t_contact = np.nan
    new = next_phase(ph, events, (switching.active & ~switching.release) != 0)
    if new == ph:
        return
    if new == Phase.APPROACH:  # a transition starts: tau0
        if ph == Phase.FREE:
            switching.cycle += 1
        # the statistics table is preallocated: past its end the last row is reused (the
        # Python side warns), so that every stats[row] below stays in bounds
        switching.row = (switching.n_rows if switching.n_rows < stats.shape[0]
                         else stats.shape[0] - 1)
        switching.n_rows += 1
        row = switching.row
        switching.target = ready
        switching.tau0 = t
        switching.tau1 = t + ctrl_params.delta + ctrl_params.descent
        switching.t0 = np.nan
        switching.t_f = np.nan
        switching.t_contact = np.nan
        switching.depth = np.nan  # set from V(tau0) by the first APPROACH step
        switching.release = 0
        switching.t_deadline = transition_deadline(ref, t, ready, ctrl_params)
        # frozen values of (16): the reference at tau0, blended if a blend is running (the
        # blend goes on under the deceleration of the approach: q_d* stays continuous)
        base_reference(ref, R, c, n, t, switching.active, switching.t_blend,
                       ctrl_params.blend_time, ctrl_work,
                       ctrl_work.q_frozen, ctrl_work.tmp, ctrl_work.tmp2)
        stats[row].cycle = switching.cycle
        stats[row].walls = ready
        nrm = 0.0
        for i in range(m):
            if (ready >> i) & 1:
                # q^nc(tau0), from detect_events at this t
                nrm += ctrl_work.qnc[i] * ctrl_work.qnc[i]
        stats[row].q_nc_tau0 = np.sqrt(nrm)
        stats[row].tau0 = t
        stats[row].tau1 = switching.tau1
        stats[row].t_deadline = switching.t_deadline
        stats[row].n_impacts = 0
    elif new == Phase.IMPACTS:  # first impact t0
        switching.t0 = t
        stats[row].t0 = t
        stats[row].V_t0_minus = V
        by_impact = False
        gap2 = 0.0
        for i in range(m):
            if (switching.target >> i) & 1:
                gap2 += report.gap[i] * report.gap[i]
                if report.P[i] > 0.0:
                    stats[row].n_impulse_steps = 1
                if report.impact[i] != 0:
                    by_impact = True
        stats[row].eps_t0 = np.sqrt(gap2)  # ||q_p(t0)||: the epsilon of a p_eps-impact
        if by_impact:
            stats[row].n_impacts = 1
            switching.jump_pending = 1
            switching.first_jump = 1
            switching.rebound_open = 1
        else:  # a contact without an impact: no jump of V, no rebound
            stats[row].n_impacts = 0
            stats[row].t0_by_contact = 1
            switching.jump_pending = 0
            switching.first_jump = 0
            switching.rebound_open = 0
        switching.t_contact = t if _all_impulse(switching.target | switching.active, report,
                                                m) else np.nan
        if np.isfinite(switching.t_contact):
            stats[row].V_t_inf = V
    elif new == Phase.CONSTRAINED and ph == Phase.IMPACTS:
        # accumulation over: t_f = now, the instant U_c takes over (the phase timeline
        # switches here too); t_inf = the start of the persistent contact that decided it
        switching.t_f = t
        stats[row].t_f = t
        stats[row].t_inf = switching.t_contact
        for i in range(m):
            if (switching.target >> i) & 1:
                ctrl_work.wall_row[i] = row
        switching.active |= switching.target
        switching.target = 0
        # the tangential blend starts from the frozen values of this transition
        for i in range(n):
            ctrl_work.q_blend0[i] = ctrl_work.q_frozen[i]
        switching.t_blend = t
        switching.release, switching.t_d = plan_release(ref, R, c, n, t, switching, ctrl_work)
    elif new == Phase.TAKEOFF:  # detachment t_d, recorded in the row of the transition of each wall
        for i in range(m):
            if (switching.release >> i) & 1 and ctrl_work.wall_row[i] >= 0:
                stats[ctrl_work.wall_row[i]].t_d = switching.t_d
                stats[ctrl_work.wall_row[i]].detached |= 1 << i
        takeoff_coefficients(ref, R, c, n, switching.t_d, ctrl_params, ctrl_work)
    elif new == Phase.CONSTRAINED and ph == Phase.TAKEOFF:  # take-off over, some walls stay active
        switching.active &= ~switching.release
        switching.release = 0
        switching.release, switching.t_d = plan_release(ref, R, c, n, t, switching, ctrl_work)
        switching.t_blend = -np.inf
    elif new == Phase.FREE:  # back to free motion
        switching.active &= ~switching.release
        switching.release = 0
        switching.t_blend = -np.inf
    switching.phase = new


@inlined
def _all_impulse(mask, report, m):
    """Every wall of ``mask`` carried a contact impulse (P > 0) in the step."""
    for i in range(m):
        if (mask >> i) & 1 and not report.P[i] > 0.0:
            return False
    return True


@inlined
def account_jump(switching, stats, V):
    """sigma_V of the impact step just taken: V(t_l+) - V(t_l-) [MB08, (34)-(37)]."""
    if switching.jump_pending == 0:
        return
    row = switching.row
    sig = V - switching.V_prev
    if switching.first_jump != 0:
        stats[row].sigma_V_first = sig
        switching.first_jump = 0
    else:
        stats[row].sigma_V_rest += sig
        stats[row].n_jumps_rest += 1
        if sig > stats[row].sigma_V_rest_max:
            stats[row].sigma_V_rest_max = sig
    stats[row].V_t_f = V  # V after the latest step of [t0, t_f]: V(t_f) once it is over
    switching.jump_pending = 0


@inlined
def account_flow(switching, stats, V):
    """The change of V over the step just taken in [t0, t_f] without an impact: the flow
    between impacts of condition (c) of Prop. 1 [MB08, (30)-(33)]."""
    if switching.flow_pending == 0:
        return
    stats[switching.row].flow_V_sum += V - switching.V_prev
    stats[switching.row].V_t_f = V  # V after the latest step of [t0, t_f]: V(t_f) once it is over
    switching.flow_pending = 0


@callee
def set_depth(switching, stats, ctrl_params, V, V1):
    """The depth of (14) from V(tau0) [MB08, eq. (14)]: ``phi V^(1/3)(tau0)`` as printed
    (DEPTH_PRINTED), or clamped to [depth_min, depth_max] (DEPTH_V13_BOUNDED), or the
    authors' ``alpha sqrt(V1(tau0))`` clamped (DEPTH_ALPHA_SQRT_V1)."""
    if ctrl_params.depth_law == DEPTH_ALPHA_SQRT_V1:
        d = ctrl_params.alpha * np.sqrt(V1)
    else:
        d = ctrl_params.phi * V ** (1.0 / 3.0)
    if ctrl_params.depth_law != DEPTH_PRINTED:
        if d < ctrl_params.depth_min:
            d = ctrl_params.depth_min
        if d > ctrl_params.depth_max:
            d = ctrl_params.depth_max
    switching.depth = d
    switching.V_tau0 = V
    switching.V1_tau0 = V1
    stats[switching.row].V_tau0 = V
    stats[switching.row].depth = d
