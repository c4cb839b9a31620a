"""The closed loop advanced one control period at a time, with an external torque.

This is the narrow call behind the Gymnasium environments: one compiled call runs the
``n_sub`` simulator steps of a control period. At every step the [MB08] controller computes
``u_expert`` from its own model of the arm; the plant (the simulator's, possibly different,
true model) receives

* ``TorqueMode.EXPERT``:   ``u = u_expert``;
* ``TorqueMode.RESIDUAL``: ``u = u_expert + u_external`` (a residual policy);
* ``TorqueMode.TORQUE``:   ``u = u_external`` (the expert runs in the shadow, so that its
  phase, q_d and V stay defined).

``u_external`` is held over the period (zero-order hold). The call accumulates what an
environment's observation and reward need: ∫V dt with the plant's and the controller's mass
matrices, impacts, penetration, impulses per wall, the excess of the contact force over the
design, and the conditioning of the paper coordinates. The environments' compiled step
(:mod:`envs.kernels`) calls :func:`_period` once per row, serially or in parallel, so
batched results are bitwise those of single loops.

:class:`ClosedLoopBatch` holds B closed loops (B = 1 for a single environment). Its plant
and controller models can be changed per row at reset (model mismatch, randomisation).
"""

from __future__ import annotations

from enum import IntEnum

import numba
import numpy as np
from numba import njit

from controllers.closed_loop import (
    STATUS_BAD_TORQUE,
    TrackingController,
    advance_substep,
    check_plant,
    control_substep,
)
from controllers.coordinates import paper_coordinates
from controllers.law import control_law, desired
from controllers.packing import (
    PackedController,
    pack_controller,
    reset_work,
    set_model,
    unpack_controller,
)
from controllers.phases import STATE_DTYPE, Phase, new_state, new_stats
from sim.config import ArmConfig, SimConfig
from sim.errors import ConfigError
from sim.integrator import STEP_OK, STEP_STATUS_TEXT
from sim.layout import unpack
from sim.linalg import lu_solve
from sim.model import kinematics, make_params, mass_matrix
from sim.simulator import Simulator

#: The paper coordinates are (nearly) singular: |det Jq| below the tolerance.
STATUS_SINGULAR = 101
#: V (plant's mass matrix) exceeded the divergence bound at the end of a period.
STATUS_DIVERGED = 102

#: Failure names of the statuses a period can end with (``None``: no failure).
FAILURE_NAMES = {
    STEP_OK: None,
    1: "lcp_failure",
    2: "non_finite_state",
    3: "mass_matrix_not_pd",
    4: "non_finite_torque",
    STATUS_BAD_TORQUE: "non_finite_torque",
    STATUS_SINGULAR: "singularity",
    STATUS_DIVERGED: "divergence",
}
STATUS_TEXT = dict(STEP_STATUS_TEXT)
STATUS_TEXT.update({
    STATUS_BAD_TORQUE: "the expert controller produced a non-finite torque",
    STATUS_SINGULAR: "the arm reached a kinematic singularity or its reach limit "
                     "(|det Jq| below the singular tolerance)",
    STATUS_DIVERGED: "the Lyapunov function V exceeded the divergence bound",
})


class TorqueMode(IntEnum):
    """How the external torque combines with the expert's (see the module docstring)."""

    EXPERT = 0
    RESIDUAL = 1
    TORQUE = 2


@njit(cache=True, inline="always")
def plant_lyapunov(cw, M, v, n, g1g2):
    """V (13) = ½ sᵀ M_q s + γ1 γ2 q̃ᵀ q̃ with the mass matrix ``M`` of the plant [MB08,
    (13)]: with M_q = Jq^{-T} M Jq^{-1}, ½ sᵀ M_q s = ½ vᵀ M v for v = Jq^{-1} s. Uses the
    law's s, q̃ and LU factors of Jq (``cw``); ``v`` (n,) is scratch."""
    lu_solve(cw.LU, cw.piv, cw.s, v, n)
    V1 = 0.0
    qq = 0.0
    for i in range(n):
        for j in range(n):
            V1 += 0.5 * v[i] * M[i, j] * v[j]
        qq += cw.qt[i] * cw.qt[i]
    return V1 + g1g2 * qq


@njit(cache=True, _nrt=False)
def _period(params, walls, theta, dtheta, scal, ws, rep, ctrl_model, rp, R, c, cp, st_arr,
            stats, cw, cmw, cM, cL, cG, u_expert, u_apply, u_external, u_expert_mean,
            impulse_sum, acc, v_scratch, env_scalars, mode, n_sub):
    """One control period: ``n_sub`` steps of controller + plant. Returns (status, done)."""
    h = scal[1]
    n = params.n
    m = walls.offset.shape[0]
    st = st_arr[0]
    g1g2 = cp.gamma1 * cp.gamma2
    singular_scale = env_scalars[0]
    singular_tol = env_scalars[1]
    V_bound = env_scalars[2]
    acc[0] = 0.0
    acc[1] = 0.0
    acc[2] = 0.0
    acc[3] = 0.0
    acc[4] = 0.0
    acc[5] = 0.0
    acc[6] = 0.0
    acc[7] = np.inf
    for i in range(n):
        u_expert_mean[i] = 0.0
    for i in range(m):
        impulse_sum[i] = 0.0
    V_true = 0.0
    for k in range(n_sub):
        t = scal[3]
        phase_start = st.phase
        V, V1 = control_substep(ctrl_model, rp, R, c, cp, h, t, theta, dtheta, st, stats, cw,
                                cmw, cM, cL, cG, rep, u_expert)
        for i in range(n):
            if not np.isfinite(u_expert[i]):
                return STATUS_BAD_TORQUE, k
        det = 1.0
        for i in range(n):
            det *= cw.LU[i, i]
        ratio = abs(det) / singular_scale
        if ratio < acc[7]:
            acc[7] = ratio
        if ratio < singular_tol:
            return STATUS_SINGULAR, k
        for i in range(n):
            if mode == TorqueMode.RESIDUAL:
                u_apply[i] = u_expert[i] + u_external[i]
            elif mode == TorqueMode.TORQUE:
                u_apply[i] = u_external[i]
            else:
                u_apply[i] = u_expert[i]
            u_expert_mean[i] += u_expert[i]
        status = advance_substep(params, walls, scal, theta, dtheta, u_apply, ws, rep, rp, R,
                                 c, cp, st, stats, cw, V, V1)
        if status != STEP_OK:
            return status, k
        # V (13) with the plant's mass matrix, at the state the law saw: ws.M holds
        # M(theta_k) of the true model (mj_step computed it), cw.s and cw.LU the law's s, Jq
        V_true = plant_lyapunov(cw, ws.M, v_scratch, n, g1g2)
        acc[0] += V_true * h
        acc[1] += V * h
        if V_true > acc[2]:
            acc[2] = V_true
        force_phase = phase_start == Phase.CONSTRAINED or phase_start == Phase.TAKEOFF
        for i in range(m):
            impulse_sum[i] += rep.P[i]
            if rep.impact[i] != 0:
                acc[4] += 1.0
            elif force_phase and rep.P[i] > 0.0:
                x = rep.P[i] / h - cw.lam_design[i]
                if x > 0.0:
                    acc[6] += x * h
            pen = -rep.gap[i]
            if pen > acc[5]:
                acc[5] = pen
    acc[3] = V_true
    for i in range(n):
        u_expert_mean[i] /= n_sub
    # the controller's view of the end state (q, dq, q_d, dq_d at the period's end), for the
    # observation; the next period recomputes all of it
    kinematics(ctrl_model, theta, cmw)
    paper_coordinates(ctrl_model, cmw, theta, dtheta, R, c, cw.q, cw.dq, cw.Jq, cw.dJq, cw.Jd)
    desired(rp, R, c, n, scal[3], st, cp, cw)
    if not V_true <= V_bound:
        return STATUS_DIVERGED, n_sub
    return STEP_OK, n_sub


@njit(cache=True)
def _prime_row(fb, ib, cf, ci, st_arr):
    """The controller's view of a freshly reset state without stepping: q, dq, q_d, dq_d
    and V (plant's mass matrix) into ``acc[3]``, as the first period would see them."""
    params, walls, theta, dtheta, scal, ws, rep = unpack(fb, ib)
    (ctrl_model, rp, R, c, cp, cw, cmw, cM, cL, cG, u_expert, _u_apply, _u_ext, _u_mean,
     _imp, acc, v_scratch, _env) = unpack_controller(cf, ci)
    n = params.n
    control_law(ctrl_model, rp, R, c, cp, scal[3], theta, dtheta, st_arr[0], cw, cmw, cM, cL,
                cG, u_expert)
    kinematics(params, theta, ws.mw)
    mass_matrix(params, ws.mw, ws.M)
    acc[3] = plant_lyapunov(cw, ws.M, v_scratch, n, cp.gamma1 * cp.gamma2)


def singular_scale(arm: ArmConfig) -> float:
    """|det Jq| of the paper coordinates is ``scale * |sin|`` of the elbow of the two links
    that place the wrist: ``l1 l2`` for two links, ``l_{n-2} l_{n-1}`` for n >= 3 [m^2]."""
    lengths = arm.lengths
    if arm.n == 2:
        return float(lengths[0] * lengths[1])
    return float(lengths[-3] * lengths[-2])


class ClosedLoopBatch:
    """B closed loops (plant + [MB08] controller) stepped one control period at a time.

    Parameters
    ----------
    controller: the task and the controller's nominal model (``controller.arm``).
    sim_config: the simulator's scheme (time step h).
    n_sub: simulator steps per control period.
    n_envs: B, the number of independent loops.
    singular_tol: a period fails when |det Jq| / :func:`singular_scale` drops below this
        (the sine of the elbow angle, for two links).
    V_bound: a period fails when V exceeds this [J].
    max_transitions: rows of the per-loop transition table.
    threads: numba threads for B > 1 (``None``: numba's default).
    """

    def __init__(self, controller: TrackingController, sim_config: SimConfig, *, n_sub: int,
                 n_envs: int = 1, singular_tol: float = 0.02, V_bound: float = 1e3,
                 max_transitions: int = 64, threads: int | None = None):
        if not isinstance(controller, TrackingController):
            raise ConfigError(f"controller must be a TrackingController, got "
                              f"{type(controller).__name__}.")
        if not isinstance(sim_config, SimConfig):
            raise ConfigError(f"sim_config must be a SimConfig, got "
                              f"{type(sim_config).__name__}.")
        if int(n_sub) != n_sub or n_sub < 1:
            raise ConfigError(f"n_sub must be an integer >= 1, got {n_sub!r}.")
        if int(n_envs) != n_envs or n_envs < 1:
            raise ConfigError(f"n_envs must be an integer >= 1, got {n_envs!r}.")
        if threads is not None and not (int(threads) == threads
                                        and 1 <= threads <= numba.config.NUMBA_NUM_THREADS):
            raise ConfigError(f"threads must be an integer in [1, "
                              f"{numba.config.NUMBA_NUM_THREADS}] (numba's thread pool), got "
                              f"{threads!r}.")
        self.controller = controller
        self.sim_config = sim_config
        self.n_sub = int(n_sub)
        self.B = int(n_envs)
        self.threads = None if threads is None else int(threads)
        self.n, self.m = controller.n, controller.m
        env_scalars = (singular_scale(controller.arm), float(singular_tol), float(V_bound))
        self._nominal = make_params(controller.arm)
        self.pc: PackedController = pack_controller(controller, self._nominal, batch=self.B,
                                                    env_scalars=env_scalars)
        self.plants = [Simulator(controller.arm, controller.walls, sim_config)
                       for _ in range(self.B)]
        self.FB = np.tile(self.plants[0]._fb, (self.B, 1))
        self.IB = np.tile(self.plants[0]._ib, (self.B, 1))
        self._shapes = self.plants[0]._shapes
        self.ST = np.concatenate([new_state() for _ in range(self.B)])
        self.STATS = np.stack([new_stats(int(max_transitions)) for _ in range(self.B)])
        self._fresh_stats = new_stats(int(max_transitions))
        self.status = np.zeros(self.B, np.int64)
        self.done = np.zeros(self.B, np.int64)
        # named views, (B, ...) for the batch
        self.theta = self._plant_view("theta")
        self.dtheta = self._plant_view("dtheta")
        self.P = self._plant_view("P")
        self.contact = self._plant_view("contact")
        self.scalars = self._plant_view("scalars")
        for name in ("q", "dq", "qd", "dqd", "u_expert_mean", "impulse_sum", "acc",
                     "lam_design"):
            setattr(self, name, self._ctrl_view(name))

    def _plant_view(self, name):
        which, off, shape = self._shapes[name]
        buf = self.FB if which == "f" else self.IB
        return buf[:, off:off + int(np.prod(shape))].reshape((self.B, *shape))

    def _ctrl_view(self, name):
        which, off, shape = self.pc.shapes[name]
        buf = self.pc.cf if which == "f" else self.pc.ci
        return buf[:, off:off + int(np.prod(shape))].reshape((self.B, *shape))

    @property
    def t(self) -> np.ndarray:
        """Time of each loop [s] (B,)."""
        return self.scalars[:, 3]

    def phase(self, row: int = 0) -> Phase:
        return Phase(int(self.ST["phase"][row]))

    # -- models ---------------------------------------------------------------------------
    def set_models(self, row: int, plant_arm: ArmConfig | None = None, plant_walls=None,
                   controller_arm: ArmConfig | None = None):
        """The true model of loop ``row`` (default: the controller's nominal model) and the
        controller's model (default: nominal; pass the plant's for an oracle)."""
        arm, walls = check_plant(self.controller, plant_arm, plant_walls)
        self.plants[row] = Simulator(arm, walls, self.sim_config)
        if controller_arm is None:
            set_model(self.pc, self._nominal, row)
        else:
            arm_c, _ = check_plant(self.controller, controller_arm, None)
            set_model(self.pc, make_params(arm_c), row)

    # -- reset / step ----------------------------------------------------------------------
    def reset(self, row: int, theta, dtheta=None):
        """Restart loop ``row`` at ``(theta, dtheta)``, t = 0, with a fresh controller memory.
        Raises :class:`sim.errors.PenetrationError` for a penetrating state."""
        plant = self.plants[row]
        plant.reset(theta, dtheta)
        self.FB[row] = plant._fb
        self.IB[row] = plant._ib
        self.ST[row] = new_state()[0]
        self.STATS[row] = self._fresh_stats
        reset_work(self.pc, row)
        self.status[row] = 0
        self.done[row] = 0
        self.acc[row] = 0.0
        self.impulse_sum[row] = 0.0
        _prime_row(self.FB[row], self.IB[row], self.pc.cf[row], self.pc.ci[row],
                   self.ST[row:row + 1])

    def failure_text(self, row: int = 0) -> str | None:
        """A sentence on why loop ``row`` failed in its last period (``None``: it did not)."""
        s = int(self.status[row])
        if s == STEP_OK:
            return None
        return (f"{STATUS_TEXT.get(s, f'status {s}')} at t = {self.t[row]:.6g} s "
                f"(substep {int(self.done[row])} of the period, phase "
                f"{self.phase(row).name})")

    def transitions(self, row: int = 0) -> np.ndarray:
        """The transition table of loop ``row`` (rows used so far)."""
        k = min(int(self.ST["n_rows"][row]), self.STATS.shape[1])
        return self.STATS[row, :k]


__all__ = ["ClosedLoopBatch", "TorqueMode", "FAILURE_NAMES", "STATUS_SINGULAR",
           "STATUS_DIVERGED", "singular_scale", "STATE_DTYPE"]
