"""The compiled environment step: action -> control period -> observation and reward terms.

One call per environment step (or per batch of steps): it clips and scales the action,
runs the closed loop for one control period (:data:`controllers.entries.CLOSED_LOOP`, the
one compiled closed loop of every driver, called by address), and writes the observation of
:func:`envs.core.observation_layout`, the reward terms, and the reward and the info's
torques and forces (``step_out``). It refuses a non-finite action before it changes
anything, so that the single env's Python side only copies the action in, and builds
``info`` (issue 13: the Python side was a third of a warm env step). The single environment
calls :func:`env_step_row` directly; the vector environment's kernels call it once per row,
so the two agree bitwise.
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

from controllers.entries import call_loop
from controllers.loop import TorqueMode
from controllers.packing import unpack_controller
from controllers.phases import Phase
from sim.integrator import STEP_OK
from sim.layout import buf_view, unpack
from sim.jit import expanded, inlined, kernel

N_PHASES = len(Phase)

# layout of the float parameters ``env_p`` (then the action scale, n entries)
P_T, P_TIME_WEIGHT, P_V_REF_T, P_W_EFFORT, P_W_IMPACTS, P_W_PEN, P_W_FORCE, P_FAIL_COST, \
    P_PERIOD, P_FORCE_OBS, P_V_FLOOR, P_DECAY, P_W_CONTACT, P_LIFT, P_GAP_TOL = range(15)
N_ENV_P = 15
# after the action scale (n entries), with w_contact > 0: the contact term's table, per
# environment step k and wall i, (f_task, on) with f_task the force that the task's
# schedule prescribes and on = 1 in the wall's scheduled constrained phase
# (envs.core.contact_table)
# layout of the integer parameters ``env_i``
I_MODE, I_N_SUB, I_EXPERT_OBS, I_OBS_INTEGRAL, I_OBS_PARAMS, I_MAX_STEPS, \
    I_V_SCHEDULE = range(7)
N_ENV_I = 7
# reward terms, in the order of envs.core.REWARD_TERMS
N_TERMS = 7
# layout of a row's step outputs ``step_out`` (then u_residual (n), the mean normal and
# tangential contact forces (m each): :func:`step_out_size`)
O_REWARD, O_OBS_FINITE = range(2)
N_STEP_OUT = 2
#: env_step_row's status for an action with a NaN or an infinity (nothing was stepped)
STATUS_BAD_ACTION = 200


def step_out_size(n: int, m: int) -> int:
    """Length of a row's ``step_out``: reward, observation finite, u_residual (n), force
    (m), force_t (m)."""
    return N_STEP_OUT + n + 2 * m


@kernel
def env_step_row(fb, ib, cf, ci, switching_arr, stats, action, env_p, env_i, steps,
                 int_error, params_obs, obs, terms, loop_out, step_out):
    """One environment step of one row: the action, one control period of the closed loop
    (:func:`controllers.entries.call_loop`, the expert law ``ci[3]``), the observation, the
    reward terms and ``step_out`` (:func:`step_out_size`: the reward, whether the
    observation is finite, and the info's torques and forces). ``loop_out`` (2,): scratch
    of the loop call. Returns (status, substeps done, clipped count); an action that is not
    finite returns :data:`STATUS_BAD_ACTION` before anything is changed."""
    plant, walls, theta, dtheta, scalars, step_work, report = unpack(fb, ib)
    (ctrl_model, ref, R, c, ctrl_params, ctrl_work, ctrl_model_work, ctrl_M, ctrl_L, ctrl_G,
     u_expert, u_apply, u_external, u_expert_mean, impulse_sum, acc, v_scratch,
     env_scalars, impulse_t_sum) = unpack_controller(cf, ci)
    n = plant.n
    m = walls.offset.shape[0]
    for i in range(n):
        if not np.isfinite(action[i]):
            return STATUS_BAD_ACTION, 0, 0
    # the action: clipped to [-1, 1], scaled, held over the period
    clipped = 0
    effort = 0.0
    for i in range(n):
        a = action[i]
        if a > 1.0:
            a = 1.0
            clipped += 1
        elif a < -1.0:
            a = -1.0
            clipped += 1
        effort += a * a
        u_external[i] = env_p[N_ENV_P + i] * a
    status = call_loop(fb, ib, cf, ci, switching_arr, stats, env_i[I_MODE], env_i[I_N_SUB],
                       np.int64(0), np.int64(0), buf_view(ib, 0, (0,)), loop_out)
    done = loop_out[0]
    steps[0] += 1
    T = env_p[P_T]
    if env_i[I_OBS_INTEGRAL] != 0:
        decay = env_p[P_DECAY]
        for i in range(n):
            int_error[i] = decay * int_error[i] + T * (ctrl_work.q[i] - ctrl_work.qd[i])
    write_observation(theta, dtheta, ctrl_work, impulse_sum, switching_arr[0].phase,
                      scalars[3], acc[3], int_error, params_obs, env_p, env_i, n, m, obs)
    # reward terms: lyapunov, effort, impacts, penetration, force, contact, failure
    # V_reference "schedule": V (13) against q^nc projected (acc[8]); "controller": against
    # the controller's q_d (acc[0]), which a policy that stalls a transition can freeze
    int_V = acc[8] if env_i[I_V_SCHEDULE] != 0 else acc[0]
    terms[0] = -env_p[P_TIME_WEIGHT] * np.log1p(int_V / env_p[P_V_REF_T])
    terms[1] = -env_p[P_W_EFFORT] * (effort / n)
    terms[2] = -env_p[P_W_IMPACTS] * acc[4]
    terms[3] = -env_p[P_W_PEN] * acc[5]
    terms[4] = -env_p[P_W_FORCE] * acc[6]
    terms[5] = 0.0
    if env_p[P_W_CONTACT] != 0.0:
        terms[5] = -env_p[P_W_CONTACT] * contact_error(env_p, impulse_sum, report.gap,
                                                       steps[0] - 1, T, n, m)
    terms[6] = 0.0
    if status != STEP_OK:
        left = env_i[I_MAX_STEPS] - steps[0]
        if left > 0:
            terms[6] = -env_p[P_FAIL_COST] * left
    write_step_out(terms, obs, u_external, u_expert_mean, impulse_sum, impulse_t_sum,
                   env_i[I_MODE] == TorqueMode.TORQUE, T, n, m, step_out)
    return status, done, clipped


@inlined
def contact_error(env_p, impulse_sum, gap, k, T, n, m):
    """Σ_i on_i (|f_i − f_task,i| + F_lift [g_i > g_tol]) [N] at environment step ``k``
    (from 0): f_i the mean normal force of the period on wall i, f_task and on from the
    table after the action scale (0 past the table's end), g_i the gap at the period's
    end, F_lift = ``env_p[P_LIFT]`` and g_tol = ``env_p[P_GAP_TOL]``."""
    base = N_ENV_P + n + 2 * m * k
    if k < 0 or base + 2 * m > env_p.shape[0]:
        return 0.0
    err = 0.0
    for i in range(m):
        if env_p[base + m + i] != 0.0:
            err += abs(impulse_sum[i] / T - env_p[base + i])
            if gap[i] > env_p[P_GAP_TOL]:
                err += env_p[P_LIFT]
    return err


@inlined
def write_step_out(terms, obs, u_external, u_expert_mean, impulse_sum, impulse_t_sum,
                   torque_mode, T, n, m, step_out):
    """The row's ``step_out``: the reward (the terms summed in order from 0, as numpy sums
    a row of 7), 1.0 if every observation entry is finite, the residual torque [N m] (the
    applied external torque; in the torque mode, its difference from the expert's mean
    torque), and the mean normal and tangential contact forces of the period [N]."""
    reward = 0.0
    for j in range(N_TERMS):
        reward += terms[j]
    step_out[O_REWARD] = reward
    finite = 1.0
    for j in range(obs.shape[0]):
        if not np.isfinite(obs[j]):
            finite = 0.0
    step_out[O_OBS_FINITE] = finite
    k = N_STEP_OUT
    for i in range(n):
        step_out[k + i] = u_external[i] - u_expert_mean[i] if torque_mode else u_external[i]
    k += n
    inv_T = 1.0 / T
    for i in range(m):
        step_out[k + i] = impulse_sum[i] * inv_T
        step_out[k + m + i] = impulse_t_sum[i] * inv_T


@inlined
def write_observation(theta, dtheta, ctrl_work, impulse_sum, phase, t, V, int_error,
                      params_obs, env_p, env_i, n, m, obs):
    """The observation of :func:`envs.core.observation_layout`, in its order."""
    k = 0
    for i in range(n):
        obs[k] = np.sin(theta[i])
        k += 1
    for i in range(n):
        obs[k] = np.cos(theta[i])
        k += 1
    for i in range(n):
        obs[k] = dtheta[i]
        k += 1
    for i in range(n):
        obs[k] = ctrl_work.q[i]
        k += 1
    for i in range(n):
        obs[k] = ctrl_work.dq[i]
        k += 1
    expert = env_i[I_EXPERT_OBS] != 0
    if expert:
        for i in range(n):
            obs[k] = ctrl_work.qd[i]
            k += 1
        for i in range(n):
            obs[k] = ctrl_work.dqd[i]
            k += 1
    for i in range(m):
        obs[k] = ctrl_work.q[i]
        k += 1
    for i in range(m):
        obs[k] = impulse_sum[i] * env_p[P_FORCE_OBS]
        k += 1
    if expert:
        for p in range(N_PHASES):
            obs[k] = 1.0 if p == phase else 0.0
            k += 1
    ang = 2.0 * np.pi * t / env_p[P_PERIOD]
    obs[k] = np.sin(ang)
    obs[k + 1] = np.cos(ang)
    k += 2
    if expert:
        v = V
        if not v >= 0.0:  # NaN cannot come from a finite state; keep the observation finite
            v = 0.0
        if v > 1e12:
            v = 1e12
        obs[k] = np.log10(v + env_p[P_V_FLOOR])
        k += 1
    if env_i[I_OBS_INTEGRAL] != 0:
        for i in range(n):
            obs[k] = int_error[i]
            k += 1
    if env_i[I_OBS_PARAMS] != 0:
        for i in range(params_obs.shape[0]):
            obs[k] = params_obs[i]
            k += 1


@kernel
def observe_row(fb, ib, cf, ci, switching_arr, env_p, env_i, int_error, params_obs, obs):
    """The observation of a row without stepping (after a reset)."""
    plant, walls, theta, dtheta, scalars, step_work, report = unpack(fb, ib)
    (ctrl_model, ref, R, c, ctrl_params, ctrl_work, ctrl_model_work, ctrl_M, ctrl_L, ctrl_G,
     u_expert, u_apply, u_external, u_expert_mean, impulse_sum, acc, v_scratch,
     env_scalars, impulse_t_sum) = unpack_controller(cf, ci)
    write_observation(theta, dtheta, ctrl_work, impulse_sum, switching_arr[0].phase,
                      scalars[3], acc[3], int_error, params_obs, env_p, env_i, plant.n,
                      walls.offset.shape[0], obs)


@kernel
def env_step_serial(FB, IB, CF, CI, ST, STATS, ACTION, env_p, env_i, STEPS, INT_ERROR,
                    PARAMS_OBS, OBS, TERMS, LOOP_OUT, STEP_OUT, skip, status, done, clipped):
    """Every row whose ``skip`` flag is 0, one after the other in the calling thread (no
    thread pool: the right choice on a loaded machine, or beside a learner)."""
    for b in range(FB.shape[0]):
        _step_row_b(b, FB, IB, CF, CI, ST, STATS, ACTION, env_p, env_i, STEPS, INT_ERROR,
                    PARAMS_OBS, OBS, TERMS, LOOP_OUT, STEP_OUT, skip, status, done, clipped)


@expanded
def _step_row_b(b, FB, IB, CF, CI, ST, STATS, ACTION, env_p, env_i, STEPS, INT_ERROR,
                PARAMS_OBS, OBS, TERMS, LOOP_OUT, STEP_OUT, skip, status, done, clipped):
    """Row ``b`` of a batch (nothing if its ``skip`` flag is set)."""
    if skip[b] != 0:
        status[b] = 0
        clipped[b] = 0
        return
    s, d, k = env_step_row(FB[b], IB[b], CF[b], CI[b], ST[b:b + 1], STATS[b], ACTION[b],
                           env_p[b], env_i, STEPS[b:b + 1], INT_ERROR[b], PARAMS_OBS[b],
                           OBS[b], TERMS[b], LOOP_OUT[b], STEP_OUT[b])
    status[b] = s
    done[b] = d
    clipped[b] = k


@njit(cache=True, parallel=True)
def env_step_batch(FB, IB, CF, CI, ST, STATS, ACTION, env_p, env_i, STEPS, INT_ERROR,
                   PARAMS_OBS, OBS, TERMS, LOOP_OUT, STEP_OUT, skip, status, done, clipped):
    """Every row whose ``skip`` flag is 0, in parallel (numba prange)."""
    for b in prange(FB.shape[0]):
        _step_row_b(b, FB, IB, CF, CI, ST, STATS, ACTION, env_p, env_i, STEPS, INT_ERROR,
                    PARAMS_OBS, OBS, TERMS, LOOP_OUT, STEP_OUT, skip, status, done, clipped)
