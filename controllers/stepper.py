"""B closed loops stepped one control period at a time, with an external torque.

This is the narrow call behind the Gymnasium environments. :class:`ClosedLoopBatch` holds
B closed loops (B = 1 for a single environment) in packed buffers; the environments'
compiled step (:mod:`envs.kernels`) advances a row by one control period with
:data:`controllers.entries.CLOSED_LOOP`, the same compiled closed loop as every
closed-loop run, so batched results are bitwise those of single loops and of
:func:`controllers.closed_loop.run_closed_loop`. The plant and controller models can be
changed per row at reset (model mismatch, randomisation).
"""

from __future__ import annotations

import numpy as np

from controllers.closed_loop import TrackingController, check_plant, timeout_message
from controllers.entries import (STATUS_LOOP_UNAVAILABLE, load_closed_loop, prepare_closed_loop,
                                 prime_row, run_loop)
from controllers.loop import (
    STATUS_BAD_TORQUE,
    STATUS_DIVERGED,
    STATUS_SINGULAR,
    STATUS_TRANSITION_TIMEOUT,
    TorqueMode,
)
from controllers.packing import (
    PackedController,
    pack_controller,
    reset_work,
    set_model,
    set_task,
    set_task_frame,
)
from controllers.phases import STATE_DTYPE, Phase, new_state, new_stats
from sim.config import ArmConfig, SimConfig
from sim.errors import ConfigError
from sim.integrator import STEP_OK, STEP_STATUS_TEXT
from sim.lcp import prepare_lcp_entries
from sim.model import make_params
from sim.simulator import Simulator
from sim.jit import compile_notice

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
    STATUS_TRANSITION_TIMEOUT: "transition_timeout",
}
STATUS_TEXT = dict(STEP_STATUS_TEXT)
STATUS_TEXT.update({
    STATUS_BAD_TORQUE: "the expert controller produced a non-finite torque",
    STATUS_SINGULAR: "the arm reached a kinematic singularity or its reach limit "
                     "(|det Jq| below the singular tolerance)",
    STATUS_DIVERGED: ("the Lyapunov function V exceeded the divergence bound (the acting "
                      "law's: the [MB08] law's own V (13), a baseline's V (13) against the "
                      "schedule)"),
    STATUS_TRANSITION_TIMEOUT: "a transition (approach and impacts) was still open at its "
                               "deadline: the arm did not settle on the approached walls "
                               "in time for the scheduled constrained phase",
    STATUS_LOOP_UNAVAILABLE: "the compiled closed loop of this expert is not loaded in this "
                             "process (controllers.entries.load_closed_loop)",
})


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
    expert: the expert law (:data:`controllers.baselines.EXPERTS`, default ``"mb08"``);
    expert_config: its config (``None``: the default of that expert).
    """

    def __init__(self, controller: TrackingController, sim_config: SimConfig, *, n_sub: int,
                 n_envs: int = 1, singular_tol: float = 0.02, V_bound: float = 1e3,
                 max_transitions: int = 64, expert: str = "mb08", expert_config=None):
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
        self.controller = controller
        self.sim_config = sim_config
        self.n_sub = int(n_sub)
        self.B = int(n_envs)
        self.n, self.m = controller.n, controller.m
        env_scalars = (singular_scale(controller.arm), float(singular_tol), float(V_bound))
        self._nominal = make_params(controller.arm)
        self._task_controllers: dict = {}  # walls -> TrackingController (task_controller)
        self.expert = expert
        prepare_closed_loop(expert, self.n)  # cold cache: half of it in a background process,
        prepare_lcp_entries()        # then the LCP fallbacks, beside the closed loop
        self.pc: PackedController = pack_controller(controller, self._nominal, batch=self.B,
                                                    env_scalars=env_scalars, expert=expert,
                                                    expert_config=expert_config)
        self._loaded = False     # the closed loop: loaded (compiled) at the first reset
        self._no_trace = np.zeros(0, np.int64)
        self._loop_out = np.zeros(2, np.int64)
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
        self.slip = self._plant_view("slip")
        for name in ("q", "dq", "qd", "dqd", "u_expert_mean", "impulse_sum", "impulse_t_sum",
                     "acc", "lambda_target"):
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
                   controller_arm: ArmConfig | None = None, controller_walls=None):
        """The true model of loop ``row`` (default: the controller's nominal model) and the
        controller's model (default: nominal; pass the plant's for an oracle).

        ``controller_walls``: the walls the controller is given (default: its nominal
        ones); the row then runs the task of :meth:`task_controller` for them, a
        :class:`TrackingController` built for those walls (its frame R, c and crossing
        times, :func:`controllers.packing.set_task`), bitwise as if it had been packed so."""
        arm, walls = check_plant(self.controller, plant_arm, plant_walls)
        self.plants[row] = Simulator(arm, walls, self.sim_config)
        if controller_arm is None:
            set_model(self.pc, self._nominal, row)
        else:
            arm_c, _ = check_plant(self.controller, controller_arm, None)
            set_model(self.pc, make_params(arm_c), row)
        law_task = self.task_controller(controller_walls)
        set_task(self.pc, law_task, row)
        # V_task and the statistics judge the task on the TRUE walls (issue 31)
        set_task_frame(self.pc, law_task, self.task_controller(walls), row)

    def task_controller(self, walls=None) -> TrackingController:
        """The controller of this batch's task for ``walls`` (``None``: the nominal walls,
        ``self.controller`` itself): the same arm, reference and gains. Cached."""
        walls = None if walls is None else tuple(walls)
        if walls is None or walls == self.controller.walls:
            return self.controller
        cache = self._task_controllers
        if walls not in cache:
            check_plant(self.controller, None, walls)
            if len(cache) >= 256:
                cache.clear()
            ctl = self.controller
            cache[walls] = TrackingController(ctl.arm, walls, ctl.reference, ctl.config)
        return cache[walls]

    # -- reset / step ----------------------------------------------------------------------
    def load(self) -> None:
        """Load the compiled closed loop of this batch's expert (compile it on a cold
        cache; :func:`controllers.entries.load_closed_loop`). The first :meth:`reset` does
        this; calling it earlier moves the wait there."""
        if not self._loaded:
            load_closed_loop(self.expert, self.n)
            self._loaded = True

    def prime_args(self, row: int = 0) -> tuple:
        """The arguments of the reset's :func:`controllers.entries.prime_row` (also for
        :func:`sim.jit.compile_in_background`)."""
        return (self.FB[row], self.IB[row], self.pc.cf[row], self.pc.ci[row],
                self.ST[row:row + 1])

    def reset(self, row: int, theta, dtheta=None):
        """Restart loop ``row`` at ``(theta, dtheta)``, t = 0, with a fresh controller memory.
        Raises :class:`sim.errors.PenetrationError` for a penetrating state."""
        plant = self.plants[row]
        plant.reset(theta, dtheta)
        self.FB[row] = plant._fb
        self.IB[row] = plant._ib
        self.ST[row] = new_state()[0]
        self.STATS[row] = self._fresh_stats
        self.load()
        reset_work(self.pc, row)
        self.status[row] = 0
        self.done[row] = 0
        self.acc[row] = 0.0
        self.impulse_sum[row] = 0.0
        self.impulse_t_sum[row] = 0.0
        # the controller's view of the reset state (q, dq, q_d, dq_d, V), for the first
        # observation
        with compile_notice(prime_row, "the controller's view of the reset state"):
            primed = prime_row(*self.prime_args(row))
        if not primed:  # the switching state was set to a fresh one above
            raise RuntimeError(f"loop {row}: the reset's switching state is in phase "
                               f"{self.phase(row).name}, not free motion; this is a bug.")

    def advance(self, row: int, n_steps: int | None = None,
                mode: TorqueMode = TorqueMode.EXPERT) -> int:
        """Run loop ``row`` for ``n_steps`` simulator steps (default: one control period,
        ``n_sub``) with the torque ``mode`` (the external torque is the packed controller's
        ``u_external``), by the closed loop's compiled code. Returns the status (0: ok; see
        :meth:`failure_text`) and sets ``status[row]``, ``done[row]``. The environments step
        through their own kernel (:mod:`envs.kernels`); this is for scripts and tests."""
        n_steps = self.n_sub if n_steps is None else n_steps
        if int(n_steps) != n_steps or n_steps < 0:
            raise ConfigError(f"n_steps must be an integer >= 0, got {n_steps!r}.")
        self.load()
        with compile_notice(run_loop, "the closed loop's driver"):
            status = run_loop(self.FB[row], self.IB[row], self.pc.cf[row], self.pc.ci[row],
                              self.ST[row:row + 1], self.STATS[row], int(TorqueMode(mode)),
                              int(n_steps), 0, 0, self._no_trace, self._loop_out)
        self.status[row] = status
        self.done[row] = self._loop_out[0]
        return int(status)

    def failure_text(self, row: int = 0) -> str | None:
        """A sentence on why loop ``row`` failed in its last period (``None``: it did not)."""
        s = int(self.status[row])
        if s == STEP_OK:
            return None
        if s == STATUS_TRANSITION_TIMEOUT:
            names = tuple(w.name or f"wall{i}" for i, w in enumerate(self.controller.walls))
            return timeout_message(self.ST[row:row + 1], names, float(self.t[row]))
        return (f"{STATUS_TEXT.get(s, f'status {s}')} at t = {self.t[row]:.6g} s "
                f"(substep {int(self.done[row])} of the period, phase "
                f"{self.phase(row).name})")

    def transitions(self, row: int = 0) -> np.ndarray:
        """The transition table of loop ``row`` (rows used so far)."""
        k = min(int(self.ST["n_rows"][row]), self.STATS.shape[1])
        return self.STATS[row, :k]


__all__ = ["ClosedLoopBatch", "TorqueMode", "FAILURE_NAMES", "STATUS_SINGULAR",
           "STATUS_DIVERGED", "singular_scale", "STATE_DTYPE"]
