"""The compiled closed loop: controller + plant, one simulator step at a time.

Every driver of the closed loop runs the same compiled body, :func:`closed_loop_steps`:
:func:`controllers.closed_loop.run_closed_loop` (``run_scenario``, the §8 reproduction,
the evaluation CLI) and the environments' step (:mod:`envs.kernels`, single and vector).
It is typed once (an ``inlined`` function: numba compiles it to LLVM IR only) and inlined
by LLVM into one C function per expert law and arm size (:mod:`controllers.entries`),
compiled once and called by address by every driver, so that no driver compiles the loop
again.

At every step the [MB08] controller computes ``u_expert`` from its own model of the arm; the
plant (the simulator's, possibly different, true model) receives

* ``TorqueMode.EXPERT``:   ``u = u_expert``;
* ``TorqueMode.RESIDUAL``: ``u = u_expert + u_external`` (a residual policy);
* ``TorqueMode.TORQUE``:   ``u = u_external`` (the expert runs in the shadow, so that its
  phase, q_d and V stay defined).

The expert is the [MB08] law, or a baseline of :mod:`controllers.baselines` (``ci[3]``):
then the [MB08] controller still runs first, in the shadow (its phase, q_d and V (13)
define the score of every expert), and the baseline's compiled law replaces ``u_expert``.
The baseline law is an argument of :func:`closed_loop_steps` (``expert_law``): the
[MB08] entry passes :func:`no_baseline`, which LLVM inlines away, so that the default
path neither compiles nor calls the baselines (their entry is compiled on first use; see
docs/compile.md).

``u_external`` is held over the call (zero-order hold). The call accumulates what an
environment's observation and reward need (``acc``, :data:`controllers.packing.ACC_FIELDS`)
and, when ``every > 0``, records a decimated :data:`Trace`.
"""

from __future__ import annotations

from collections import namedtuple
from enum import IntEnum

import numpy as np

from controllers.baselines import LAW_ADAPTIVE, LAW_MB08
from controllers.coordinates import paper_coordinates
from controllers.law import (
    reference_nc,
    account_flow,
    account_jump,
    apply_events,
    control_law,
    desired,
    detect_events,
    forget_reference,
    set_depth,
)
from controllers.packing import ES_FRAME_A, ES_FRAME_D, ES_FRAME_ON, ES_FRAME_S, unpack_controller
from controllers.phases import Phase, transition_overdue
from sim.integrator import STEP_OK, mj_step
from sim.layout import buf_view, unpack
from sim.linalg import lu_solve
from sim.model import kinematics, same_model, with_n
from sim.jit import expanded, inlined

#: Decimated trace of a run (arrays with one row per sample).
Trace = namedtuple("Trace", ["t", "phase", "V", "theta", "q", "qd", "qs", "gap", "lam",
                             "lam_d", "lam_design", "u", "impact"])

#: The expert controller produced a non-finite torque.
STATUS_BAD_TORQUE = 100
#: The paper coordinates are (nearly) singular: |det Jq| below the tolerance.
STATUS_SINGULAR = 101
#: V (plant's mass matrix) exceeded the divergence bound at the end of a call.
STATUS_DIVERGED = 102
#: A transition I_k was still open at its deadline (controllers.law.transition_deadline).
#: (103 is controllers.entries.STATUS_LOOP_UNAVAILABLE.)
STATUS_TRANSITION_TIMEOUT = 104


class TorqueMode(IntEnum):
    """How the external torque combines with the expert's (see the module docstring)."""

    EXPERT = 0
    RESIDUAL = 1
    TORQUE = 2


def new_trace(rows: int, n: int, m: int) -> Trace:
    """A trace of ``rows`` samples (``rows = 0``: none is recorded, the arrays keep the
    dtypes and dimensions that the compiled loop is typed for)."""
    z = np.zeros
    return Trace(z(rows), z(rows, np.int64), z(rows), z((rows, n)), z((rows, n)),
                 z((rows, n)), z((rows, n)), z((rows, m)), z((rows, m)), z((rows, m)),
                 z((rows, m)), z((rows, n)), z((rows, m), np.int64))


@expanded
def empty_trace(cf, ci, n, m):
    """A :data:`Trace` of no rows, typed like :func:`new_trace`'s, as zero-length views of
    the controller's buffers (nothing is allocated): for the drivers that record none."""
    return Trace(buf_view(cf, 0, (0,)), buf_view(ci, 0, (0,)), buf_view(cf, 0, (0,)),
                 buf_view(cf, 0, (0, n)), buf_view(cf, 0, (0, n)), buf_view(cf, 0, (0, n)),
                 buf_view(cf, 0, (0, n)), buf_view(cf, 0, (0, m)), buf_view(cf, 0, (0, m)),
                 buf_view(cf, 0, (0, m)), buf_view(cf, 0, (0, m)), buf_view(cf, 0, (0, n)),
                 buf_view(ci, 0, (0, m)))


@expanded
def control_substep(ctrl_model, ref, R, c, ctrl_params, h, t, theta, dtheta, switching,
                    stats, ctrl_work, ctrl_model_work, ctrl_M, ctrl_L, ctrl_G, report, u):
    """The controller's half of a closed-loop step at time ``t``: the measured forces of
    the previous step, the law (torque ``u``, from the controller's model ``ctrl_model``),
    the jump of V and the depth of q_d* ([MB08, (13), (14)]). Returns ``(V, V1)``."""
    m = ref.t_exit.shape[0]
    for i in range(m):
        # no impulse (free motion): no division (0 / h is 0, the sign kept)
        ctrl_work.lam[i] = report.P[i] / h if report.P[i] != 0.0 else report.P[i]
        ctrl_work.lam_ok[i] = 1 if (report.contact[i] != 0 and report.impact[i] == 0) else 0
    V, V1 = control_law(ctrl_model, ref, R, c, ctrl_params, t, theta, dtheta, switching,
                        ctrl_work, ctrl_model_work, ctrl_M, ctrl_L, ctrl_G, u)
    account_jump(switching, stats, V)
    account_flow(switching, stats, V)
    if switching.phase == Phase.APPROACH and not np.isfinite(switching.depth):
        set_depth(switching, stats, ctrl_params, V, V1)
    return V, V1


@expanded
def advance_substep(plant, walls, scalars, theta, dtheta, u, step_work, report, ref, R, c,
                    ctrl_params, switching, stats, ctrl_work, V, V1, shared):
    """The plant's half: one Moreau–Jean step of the true model ``plant`` under ``u``, then
    the events of that step and the phase machine. ``shared``: the law has computed the
    plant's kinematics, M and G at this state (:func:`closed_loop_steps`). Returns the
    step's ``STEP_*`` status."""
    h = scalars[1]
    status = mj_step(plant, walls, h, scalars[2], theta, dtheta, u, step_work, report, shared)
    if status != STEP_OK:
        return status
    t_new = scalars[3] + h
    scalars[3] = t_new
    events, ready = detect_events(ref, R, c, plant.n, t_new, switching, ctrl_params,
                                  ctrl_work, report)
    apply_events(ref, R, c, plant.n, t_new, switching, stats, ctrl_params, ctrl_work, report,
                 events, ready, V, V1)
    switching.V_prev = V
    return STEP_OK


@inlined
def plant_lyapunov(ctrl_work, M, v, n, g1g2):
    """V (13) = ½ sᵀ M_q s + γ1 γ2 q̃ᵀ q̃ with the mass matrix ``M`` of the plant [MB08,
    (13)]: with M_q = Jq^{-T} M Jq^{-1}, ½ sᵀ M_q s = ½ vᵀ M v for v = Jq^{-1} s. Uses the
    law's s, q̃ and LU factors of Jq (``ctrl_work``); ``v`` (n,) is scratch."""
    lu_solve(ctrl_work.LU, ctrl_work.piv, ctrl_work.s, v, n)
    V1 = 0.0
    q_tilde_sq = 0.0
    for i in range(n):
        for j in range(n):
            V1 += 0.5 * v[i] * M[i, j] * v[j]
        q_tilde_sq += ctrl_work.qt[i] * ctrl_work.qt[i]
    return V1 + g1g2 * q_tilde_sq


@inlined
def task_velocity_error(ctrl_work, ref, R, c, n, m, t, g2, v, frame):
    """The tracking error against the task's schedule at ``t`` (the law's state q, q̇):
    e = q − q_task, s_task = ė + γ2 e, with q_task = q^nc(t) projected on the admissible
    set, the wall coordinates (the first m) clamped at 0 with their velocity ([MB08, §4
    (i)-(ii)]: the desired path is X^nc inside and its projection on the walls outside).
    Writes ``v = Jq^{-1} s_task`` (n,) (for ½ s_taskᵀ M_q s_task = ½ vᵀ M v, as
    :func:`plant_lyapunov`) and returns eᵀe. Reads nothing of the controller's state
    (phase, q_d, q_d*): no torque can freeze it.

    ``frame``: the row's ``env_scalars``; when its task frame is on
    (:func:`controllers.packing.set_task_frame`, a geometric mismatch), q, q^nc and the
    clamp are taken in the paper coordinates of the TRUE walls, ``A q_pos + d``, and
    ``v = Jq^{-1} diag(S, I) s_task``; otherwise the law's own frame, as before."""
    reference_nc(ref, R, c, n, t, ctrl_work)
    if frame[ES_FRAME_ON] == 0.0:
        e_sq = 0.0
        for i in range(n):
            q_task = ctrl_work.qnc[i]
            dq_task = ctrl_work.dqnc[i]
            if i < m and q_task < 0.0:
                q_task = 0.0
                dq_task = 0.0
            e = ctrl_work.q[i] - q_task
            e_sq += e * e
            ctrl_work.tmp[i] = (ctrl_work.dq[i] - dq_task) + g2 * e  # s_task (scratch)
        lu_solve(ctrl_work.LU, ctrl_work.piv, ctrl_work.tmp, v, n)
        return e_sq
    a00 = frame[ES_FRAME_A]
    a01 = frame[ES_FRAME_A + 1]
    a10 = frame[ES_FRAME_A + 2]
    a11 = frame[ES_FRAME_A + 3]
    d0 = frame[ES_FRAME_D]
    d1 = frame[ES_FRAME_D + 1]
    e_sq = 0.0
    for i in range(n):
        if i < 2:
            ar0 = a00 if i == 0 else a10
            ar1 = a01 if i == 0 else a11
            di = d0 if i == 0 else d1
            q_i = ar0 * ctrl_work.q[0] + ar1 * ctrl_work.q[1] + di
            dq_i = ar0 * ctrl_work.dq[0] + ar1 * ctrl_work.dq[1]
            q_task = ar0 * ctrl_work.qnc[0] + ar1 * ctrl_work.qnc[1] + di
            dq_task = ar0 * ctrl_work.dqnc[0] + ar1 * ctrl_work.dqnc[1]
        else:
            q_i = ctrl_work.q[i]
            dq_i = ctrl_work.dq[i]
            q_task = ctrl_work.qnc[i]
            dq_task = ctrl_work.dqnc[i]
        if i < m and q_task < 0.0:
            q_task = 0.0
            dq_task = 0.0
        e = q_i - q_task
        e_sq += e * e
        ctrl_work.tmp[i] = (dq_i - dq_task) + g2 * e
    s0 = ctrl_work.tmp[0]
    s1 = ctrl_work.tmp[1]
    ctrl_work.tmp[0] = frame[ES_FRAME_S] * s0 + frame[ES_FRAME_S + 1] * s1
    ctrl_work.tmp[1] = frame[ES_FRAME_S + 2] * s0 + frame[ES_FRAME_S + 3] * s1
    lu_solve(ctrl_work.LU, ctrl_work.piv, ctrl_work.tmp, v, n)
    return e_sq


@inlined
def task_lyapunov(v, M, n, e_sq, g1g2):
    """V_task = ½ vᵀ M v + γ1 γ2 eᵀe, V (13) against the schedule (``v = Jq^{-1} s_task``
    from :func:`task_velocity_error`, ``M`` the plant's mass matrix) [J]."""
    V1 = 0.0
    for i in range(n):
        for j in range(n):
            V1 += 0.5 * v[i] * M[i, j] * v[j]
    return V1 + g1g2 * e_sq


@inlined
def no_baseline(cf, ci, switching_arr, theta, dtheta, contact, h, t, u):
    """The ``expert_law`` of the [MB08]-only drivers: nothing (the [MB08] torque stays)."""
    return


@inlined
def closed_loop_steps(fb, ib, cf, ci, switching_arr, stats, mode, n_sub, every, trace,
                      expert_law, n_links):
    """``n_sub`` steps of controller + plant. Returns ``(status, steps done, trace rows)``.

    ``fb, ib``: the plant's packed buffers (:mod:`sim.layout`: the true model, the state,
    the step's work and report); ``cf, ci``: the controller's (:mod:`controllers.packing`:
    its model, the task, the gains, its work arrays, the torques, the accumulators ``acc``
    and ``env_scalars``: the singular scale [m²], the singular tolerance (0: no check) and
    the divergence bound on V [J]). ``switching_arr``: the switching state (one record),
    ``stats``: the transition table (a transition still open at its deadline,
    :func:`controllers.law.transition_deadline`, returns :data:`STATUS_TRANSITION_TIMEOUT`
    after the step that reached it, where the [MB08] phase machine is the acting law's:
    ``ci[3]`` the [MB08] or the adaptive law; every step adds V (13) against the task's
    schedule, :func:`task_lyapunov` with the plant's mass matrix, to ``acc[8]``).
    ``mode``: a :class:`TorqueMode`; the external torque
    is the controller buffer's ``u_external``. ``every > 0`` records every ``every``-th
    step into ``trace`` (as many rows as it has); the impacts of the steps in between are
    kept on the last recorded row. ``expert_law``: :func:`no_baseline`, or
    :func:`controllers.baselines.baseline_torque` (a compiled function, resolved when the
    driver is compiled), called after the [MB08] law at every substep (it reads the law
    from ``ci[3]`` and leaves the [MB08] torque for the [MB08] law). ``n_links``: the arm's
    number of links, the buffer's (``ib[0]``) or a constant of the C function compiled for
    one arm size (:func:`sim.model.with_n`; the caller guarantees that it is ``ib[0]``).
    """
    plant, walls, theta, dtheta, scalars, step_work, report = unpack(fb, ib)
    (ctrl_model, ref, R, c, ctrl_params, ctrl_work, ctrl_model_work, ctrl_M, ctrl_L, ctrl_G,
     u_expert, u_apply, u_external, u_expert_mean, impulse_sum, acc, v_scratch,
     env_scalars, impulse_t_sum) = unpack_controller(cf, ci)
    plant = with_n(plant, n_links)
    ctrl_model = with_n(ctrl_model, n_links)
    h = scalars[1]
    n = plant.n
    m = walls.offset.shape[0]
    switching = switching_arr[0]
    forget_reference(ctrl_work)
    g1g2 = ctrl_params.gamma1 * ctrl_params.gamma2
    singular_scale = env_scalars[0]
    singular_tol = env_scalars[1]
    V_bound = env_scalars[2]
    V_task = 0.0
    for j in range(7):
        acc[j] = 0.0
    acc[7] = np.inf
    acc[8] = 0.0
    for i in range(n):
        u_expert_mean[i] = 0.0
    for i in range(m):
        impulse_sum[i] = 0.0
        impulse_t_sum[i] = 0.0
    rows = trace.t.shape[0]
    r = 0
    V_plant = 0.0
    # The controller's model is the plant's (no mismatch, or the oracle) and no baseline
    # reads the law's model arrays afterwards: the law computes the kinematics, M and G
    # of the state into the plant's work arrays, and the step does not compute them again
    # (bitwise the same: the same kernels on the same values). Otherwise each has its own.
    shared = ci[3] == LAW_MB08 and same_model(plant, ctrl_model)
    deadline_applies = ci[3] == LAW_MB08 or ci[3] == LAW_ADAPTIVE
    law_model_work = step_work.mw if shared else ctrl_model_work
    law_M = step_work.M if shared else ctrl_M
    law_G = step_work.G if shared else ctrl_G
    for k in range(n_sub):
        t = scalars[3]
        phase_start = switching.phase
        V, V1 = control_substep(ctrl_model, ref, R, c, ctrl_params, h, t, theta, dtheta,
                                switching, stats, ctrl_work, law_model_work, law_M, ctrl_L,
                                law_G, report, u_expert)
        # a baseline's torque, the [MB08] controller in its shadow (no_baseline: nothing;
        # no branch here, so that the [MB08]-only loop is the loop it was)
        expert_law(cf, ci, switching_arr, theta, dtheta, report.contact, h, t, u_expert)
        for i in range(n):
            if not np.isfinite(u_expert[i]):
                return STATUS_BAD_TORQUE, k, r
        det_Jq = 1.0
        for i in range(n):
            det_Jq *= ctrl_work.LU[i, i]
        ratio = abs(det_Jq) / singular_scale
        if ratio < acc[7]:
            acc[7] = ratio
        if ratio < singular_tol:
            return STATUS_SINGULAR, k, r
        # the error against the schedule at the state the law saw (before the step moves
        # the reference's instant on): V_task of the reward, completed with the plant's M
        task_e_sq = task_velocity_error(ctrl_work, ref, R, c, n, m, t, ctrl_params.gamma2,
                                        v_scratch, env_scalars)
        for i in range(n):
            if mode == TorqueMode.RESIDUAL:
                u_apply[i] = u_expert[i] + u_external[i]
            elif mode == TorqueMode.TORQUE:
                u_apply[i] = u_external[i]
            else:
                u_apply[i] = u_expert[i]
            u_expert_mean[i] += u_expert[i]
        record = every > 0 and k % every == 0 and r < rows
        if record:
            trace.t[r] = t
            trace.phase[r] = switching.phase
            trace.V[r] = V
            for i in range(n):
                trace.theta[r, i] = theta[i]
                trace.q[r, i] = ctrl_work.q[i]
                trace.qd[r, i] = ctrl_work.qd[i]
                trace.qs[r, i] = ctrl_work.q_d_star[i]
                trace.u[r, i] = u_apply[i]
        status = advance_substep(plant, walls, scalars, theta, dtheta, u_apply, step_work,
                                 report, ref, R, c, ctrl_params, switching, stats, ctrl_work,
                                 V, V1, shared)
        if status != STEP_OK:
            return status, k, r
        # V (13) with the plant's mass matrix, at the state the law saw: step_work.M holds
        # M(theta_k) of the true model (mj_step computed it), ctrl_work.s and .LU the law's.
        # With the models shared it is the law's V: the same M, s, LU and arithmetic.
        V_task = task_lyapunov(v_scratch, step_work.M, n, task_e_sq, g1g2)
        acc[8] += V_task * h
        if shared:
            V_plant = V
        else:
            V_plant = plant_lyapunov(ctrl_work, step_work.M, v_scratch, n, g1g2)
        acc[0] += V_plant * h
        acc[1] += V * h
        if V_plant > acc[2]:
            acc[2] = V_plant
        force_phase = phase_start == Phase.CONSTRAINED or phase_start == Phase.TAKEOFF
        for i in range(m):
            impulse_sum[i] += report.P[i]
            impulse_t_sum[i] += report.P_t[i]
            if report.impact[i] != 0:
                acc[4] += 1.0
            elif force_phase and report.P[i] > 0.0:
                excess = report.P[i] / h - ctrl_work.lambda_target[i]
                if excess > 0.0:
                    acc[6] += excess * h
            penetration = -report.gap[i]
            if penetration > acc[5]:
                acc[5] = penetration
        if record:
            for i in range(m):
                trace.gap[r, i] = report.gap[i]
                trace.lam[r, i] = report.P[i] / h
                trace.lam_d[r, i] = ctrl_work.lam_d[i]
                trace.lam_design[r, i] = ctrl_work.lambda_target[i]
                trace.impact[r, i] = report.impact[i]
            r += 1
        elif every > 0 and r > 0:
            for i in range(m):  # keep impacts visible in a decimated trace
                if report.impact[i] != 0:
                    trace.impact[r - 1, i] = 1
        # a transition held open past its deadline: the step is done and accounted. Only
        # where the [MB08] phase machine is the acting law's own (the [MB08] law, or the
        # adaptive one): a baseline (impedance, hybrid) runs its own contact logic, and the
        # shadow's phases only observe it (its episodes are judged by controllers.task)
        if deadline_applies and transition_overdue(switching.phase, scalars[3],
                                                   switching.t_deadline):
            return STATUS_TRANSITION_TIMEOUT, k + 1, r
    acc[3] = V_plant
    # divergence is judged on the law that acts: the [MB08] laws on their own V (13), a
    # baseline (impedance, hybrid) on V (13) against the schedule, since the shadow [MB08]
    # law's q_d* follows a phase machine that does not drive the arm
    V_judged = V_plant if deadline_applies else V_task
    if n_sub > 0:
        for i in range(n):
            u_expert_mean[i] /= n_sub
    # the controller's view of the end state (q, dq, q_d, dq_d), for an observation; the
    # next call recomputes all of it
    kinematics(ctrl_model, theta, ctrl_model_work)
    paper_coordinates(ctrl_model, ctrl_model_work, theta, dtheta, R, c, ctrl_work.q,
                      ctrl_work.dq, ctrl_work.Jq, ctrl_work.dJq, ctrl_work.Jd)
    desired(ref, R, c, n, scalars[3], switching, ctrl_params, ctrl_work)
    if not V_judged <= V_bound:
        return STATUS_DIVERGED, n_sub, r
    return STEP_OK, n_sub, r


__all__ = ["Trace", "TorqueMode", "new_trace", "empty_trace", "closed_loop_steps",
           "control_substep", "advance_substep", "plant_lyapunov", "no_baseline",
           "STATUS_BAD_TORQUE", "STATUS_SINGULAR", "STATUS_DIVERGED",
           "STATUS_TRANSITION_TIMEOUT"]
