"""The batched core shared by the single and the vector environments.

:class:`EnvCore` owns B closed loops (:class:`controllers.stepper.ClosedLoopBatch`) and
everything an environment adds to them: the per-row random generators and parameter draws
at reset, the action scaling and clipping, the observation, the reward terms and the
per-step information. The single environment is a core with B = 1, the vector environment
one with B = N: both run the same code on the same rows, so their results are bitwise equal
for the same seeds.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numba
import numpy as np

from controllers.closed_loop import TrackingController, transition_row
from controllers.entries import prime_row
from controllers.phases import Phase
from controllers.scenarios import SCENARIOS
from controllers.stepper import FAILURE_NAMES, ClosedLoopBatch, TorqueMode
from controllers.task import TaskSchedule, TaskTolerances
from envs import kernels as K
from envs.config import EnvConfig
from sim.errors import ConfigError, ShapeError
from sim.jit import compile_in_background, compile_notice

#: Contact forces are observed divided by this [N] (the design forces are 1.5-5 N).
FORCE_OBS_SCALE = 10.0
#: log10(V + V_OBS_FLOOR) is observed, V in J (V spans 1e-8 .. 1 J in expert runs).
V_OBS_FLOOR = 1e-8
#: Margin kept from every wall by the random initial state [m].
INIT_MARGIN = 1e-3
#: Penetration is charged per millimetre.
PENETRATION_UNIT = 1e-3

_PHASES = tuple(Phase)
_PHASE_NAMES = tuple(p.name for p in Phase)
#: The reward's named terms, in the order of the compiled step's ``terms`` (envs.kernels);
#: ``info["reward_<name>"]`` holds each.
REWARD_TERMS = ("lyapunov", "effort", "impacts", "penetration", "force", "contact",
                "failure")
#: the info keys of the reward terms, in their order
_REWARD_KEYS = tuple(f"reward_{name}" for name in REWARD_TERMS)
#: Status of a row whose observation was not finite (never expected; see EnvCore.step).
STATUS_BAD_OBSERVATION = -1


def contact_table(controller, period_s: float, steps: int) -> np.ndarray:
    """The contact term's table as the kernel reads it: per environment step, the
    schedule's force f_task (m) then its mask (m), flattened
    (:meth:`controllers.task.TaskSchedule.contact_table`)."""
    f_task, on = TaskSchedule(controller).contact_table(period_s, steps)
    return np.concatenate([f_task, on], axis=1).ravel()


def observation_layout(config: EnvConfig) -> list[tuple[str, int, str]]:
    """``[(name, size, description), ...]`` of the observation, in order."""
    sc = SCENARIOS[config.scenario]
    n, m = sc.arm.n, len(sc.walls)
    rows = [
        ("sin_theta", n, "sin of the joint angles θ"),
        ("cos_theta", n, "cos of the joint angles θ"),
        ("dtheta", n, "joint velocities θ̇ [rad/s]"),
        ("q", n, "paper coordinates q = Q(θ), wall gaps first [m, rad]"),
        ("dq", n, "q̇ [m/s, rad/s]"),
    ]
    if config.expert_obs:
        rows += [("q_d", n, "the expert's desired q_d [m, rad]"),
                 ("dq_d", n, "the expert's desired q̇_d [m/s, rad/s]")]
    rows += [("gap", m, "wall gaps (the first m entries of q) [m]"),
             ("force", m, f"mean contact force of the last period / {FORCE_OBS_SCALE:g} N")]
    if config.expert_obs:
        rows.append(("phase", len(_PHASES), "the expert's phase, one-hot "
                     f"({', '.join(p.name for p in _PHASES)})"))
    rows.append(("cycle_phase", 2, "sin, cos of 2π t / T of the target circle"))
    if config.expert_obs:
        rows.append(("log_V", 1, f"log10(V + {V_OBS_FLOOR:g}), V (13) in J"))
    if config.observe_integral:
        rows.append(("int_error", n, "leaky integral of q - q_d (time constant "
                     "integral_tau) [m s, rad s]"))
    if config.observe_params:
        mm = config.mismatch_config
        size, what = 2 + n, "true payload fraction, restitution e, mass factors"
        if mm is not None and mm.has_friction:
            size, what = size + m, what + ", then the Coulomb coefficient μ of each wall"
        if mm is not None and mm.has_geometry:
            size, what = size + 2 * m, what + (", then each wall's offset [m] and each "
                                               "wall's tilt [rad]")
        rows.append(("params", size, what))
    if config.observe_history:
        k = config.observe_history
        # last: the compiled kernels write the columns before it (EnvCore._push_history)
        rows.append(("history", 2 * n * k, f"the last {k} control periods, newest first: "
                     "q - q_d at the period's end [m, rad], then the expert's mean torque "
                     "over it / the action scale (zeros before the first period)"))
    return rows


class EnvCore:
    """B environment rows over one batch of closed loops."""

    def __init__(self, config: EnvConfig, num_envs: int = 1, threads: int | None = None, *,
                 single: bool = False, max_episode_steps: int | None = None):
        """``single``: the rows are one ``gym.Env``, whose action has shape (n,) (a vector
        env's has shape (B, n), even for B = 1). ``max_episode_steps``: Gymnasium's limit,
        which truncates an episode before its own end (``cycles`` periods) when smaller."""
        if threads is not None and not (isinstance(threads, (int, np.integer))
                                        and not isinstance(threads, bool)
                                        and 1 <= threads <= numba.config.NUMBA_NUM_THREADS):
            raise ConfigError(f"threads must be None or an integer in [1, "
                              f"{numba.config.NUMBA_NUM_THREADS}] (numba's thread pool), got "
                              f"{threads!r}.")
        self.config = cfg = config
        sc = SCENARIOS[cfg.scenario]
        self.scenario = sc
        self.controller = TrackingController(sc.arm, sc.walls, sc.reference, sc.controller)
        self.sim_config = replace(sc.sim, h=cfg.sim_h)
        self.B = int(num_envs)
        self.n, self.m = sc.arm.n, len(sc.walls)
        self.period = sc.reference.period
        self.T = cfg.control_period
        self.max_steps = cfg.max_steps
        # truncation: the env's own end, or Gymnasium's max_episode_steps if that comes first
        # (the failure term still charges up to the env's own end, as in a single env under
        # gym.make's TimeLimit)
        self.truncate_at = self.max_steps if max_episode_steps is None \
            else min(self.max_steps, int(max_episode_steps))
        max_rows = int(cfg.cycles * (self.m + 1) * 2 + 8)
        self.loop = ClosedLoopBatch(self.controller, self.sim_config, n_sub=cfg.n_sub,
                                    n_envs=self.B, singular_tol=cfg.singular_tol,
                                    V_bound=cfg.divergence_V, max_transitions=max_rows,
                                    expert=cfg.expert,
                                    expert_config=(cfg.expert_config
                                                   if cfg.expert_config is not None
                                                   else sc.expert_config(cfg.expert)))
        # the row, serial and thread-pool kernels; the closed loop they call by address is
        # the expert's (loaded by ClosedLoopBatch)
        self._kernels = (K.env_step_row, K.env_step_serial, K.env_step_batch)
        self.mode = {"residual": TorqueMode.RESIDUAL, "torque": TorqueMode.TORQUE,
                     "expert": TorqueMode.EXPERT}[cfg.mode]
        self.scale = np.array(cfg.action_scale, dtype=float)
        self.layout = observation_layout(cfg)
        self.obs_dim = sum(size for _, size, _ in self.layout)
        self.wall_names = tuple(w.name or f"wall{i}" for i, w in enumerate(sc.walls))
        self.mismatch = cfg.mismatch_config
        self._nominal_e = tuple(w.e for w in sc.walls)
        # per-row state
        self.rngs: list[np.random.Generator | None] = [None] * self.B
        self.steps = np.zeros(self.B, np.int64)
        self.needs_reset = np.ones(self.B, bool)
        self.clipped_total = np.zeros(self.B, np.int64)
        self.next_row = np.zeros(self.B, np.int64)
        self.int_error = np.zeros((self.B, self.n))
        self._friction = self.mismatch is not None and self.mismatch.has_friction
        self._geometry = self.mismatch is not None and self.mismatch.has_geometry
        self.params_obs = np.zeros((self.B, 2 + self.n + (self.m if self._friction else 0)
                                    + (2 * self.m if self._geometry else 0)))
        self.params = [self._nominal_params() for _ in range(self.B)]
        #: the true walls of each row (the plant's), for the reset and the statistics
        self.plant_walls = [sc.walls] * self.B
        self.threads = threads
        # the lyapunov term is charged per reward_time seconds: returns do not depend on the
        # control period
        time_weight = cfg.w_lyapunov * cfg.control_period / cfg.reward_time
        # the contact term's table after the action scale (envs.kernels): only when the
        # term is on, so the default env's parameters are what they were
        table = contact_table(self.controller, self.T, self.max_steps) \
            if cfg.w_contact != 0.0 else np.zeros(0)
        env_p = np.zeros(K.N_ENV_P + self.n + table.size)
        env_p[K.P_T] = self.T
        env_p[K.P_TIME_WEIGHT] = time_weight
        env_p[K.P_V_REF_T] = cfg.V_ref * self.T
        env_p[K.P_W_EFFORT] = cfg.w_effort
        env_p[K.P_W_IMPACTS] = cfg.w_impacts
        env_p[K.P_W_PEN] = cfg.w_penetration / PENETRATION_UNIT
        env_p[K.P_W_FORCE] = cfg.w_force / self.T
        env_p[K.P_FAIL_COST] = time_weight * math.log1p(cfg.divergence_V / cfg.V_ref)
        env_p[K.P_PERIOD] = self.period
        env_p[K.P_FORCE_OBS] = 1.0 / (self.T * FORCE_OBS_SCALE)
        env_p[K.P_V_FLOOR] = V_OBS_FLOOR
        env_p[K.P_DECAY] = math.exp(-self.T / cfg.integral_tau)
        env_p[K.P_W_CONTACT] = cfg.w_contact * cfg.control_period / (cfg.reward_time
                                                                       * FORCE_OBS_SCALE)
        env_p[K.P_LIFT] = cfg.lift_force
        env_p[K.P_GAP_TOL] = TaskTolerances().contact_gap
        env_p[K.N_ENV_P:K.N_ENV_P + self.n] = cfg.action_scale
        env_p[K.N_ENV_P + self.n:] = table
        #: per row (issue 31): a geometric mismatch gives each row its own contact table,
        #: the schedule of its TRUE walls (:meth:`_set_task_of_row`)
        self.env_p = np.tile(env_p, (self.B, 1))
        env_i = np.zeros(K.N_ENV_I, np.int64)
        env_i[K.I_MODE] = int(self.mode)
        env_i[K.I_N_SUB] = cfg.n_sub
        env_i[K.I_EXPERT_OBS] = int(cfg.expert_obs)
        env_i[K.I_OBS_INTEGRAL] = int(cfg.observe_integral)
        env_i[K.I_OBS_PARAMS] = int(cfg.observe_params)
        env_i[K.I_MAX_STEPS] = self.max_steps
        env_i[K.I_V_SCHEDULE] = int(cfg.V_reference == "schedule")
        self.env_i = env_i
        self.obs = np.zeros((self.B, self.obs_dim))
        # observe_history: (B, k, 2n), newest period first; the kernels write the columns
        # before it, this object the history's (see _push_history)
        self.history = np.zeros((self.B, cfg.observe_history, 2 * self.n))
        self._history_col = self._layout_offset("history")
        self.terms = np.zeros((self.B, K.N_TERMS))
        self.actions = np.zeros((self.B, self.n))
        self.action_shape = (self.n,) if single else (self.B, self.n)
        self.skip = np.zeros(self.B, np.int64)
        self.status = np.zeros(self.B, np.int64)
        self.done = np.zeros(self.B, np.int64)
        self.clipped = np.zeros(self.B, np.int64)
        self.loop_out = np.zeros((self.B, 2), np.int64)
        # per row: the reward, whether the observation is finite, u_residual, the forces
        # (envs.kernels.step_out_size); the info's arrays are slices of it
        self.step_out = np.zeros((self.B, K.step_out_size(self.n, self.m)))
        n0, m0 = K.N_STEP_OUT, K.N_STEP_OUT + self.n
        self._out_slices = (("u_residual", slice(n0, m0)),
                            ("force", slice(m0, m0 + self.m)),
                            ("force_t", slice(m0 + self.m, m0 + 2 * self.m)))
        loop = self.loop
        self._action0, self._obs0, self._out0 = self.actions[0], self.obs[0], self.step_out[0]
        self._row0 = (loop.FB[0], loop.IB[0], loop.pc.cf[0], loop.pc.ci[0], loop.ST[0:1],
                      loop.STATS[0], self.actions[0], self.env_p[0], self.env_i, self.steps[0:1],
                      self.int_error[0], self.params_obs[0], self.obs[0], self.terms[0],
                      self.loop_out[0], self.step_out[0])
        # on a cold numba cache: the env's own kernels compile in a child process while
        # this one compiles the closed loop (at the first reset); see docs/compile.md
        self._background = compile_in_background(self._first_calls())

    def _layout_offset(self, name: str) -> int | None:
        """First observation column of the layout part ``name`` (None: not observed)."""
        col = 0
        for part, size, _ in self.layout:
            if part == name:
                return col
            col += size
        return None

    def _push_history(self, rows) -> None:
        """After a control period of ``rows`` (a slice or index array): shift their history
        by one period and put the period just run first (q − q_d at its end, the expert's
        mean torque over it / the action scale), then copy it into ``obs``."""
        n, loop, hist = self.n, self.loop, self.history
        hist[rows, 1:] = hist[rows, :-1]
        hist[rows, 0, :n] = loop.q[rows] - loop.qd[rows]
        hist[rows, 0, n:] = loop.u_expert_mean[rows] / self.scale
        block = hist[rows]
        self.obs[rows, self._history_col:] = block.reshape(block.shape[0], hist[0].size)

    def _first_calls(self) -> list:
        """The compiled calls of a first reset and step, with their arguments."""
        loop = self.loop
        calls = [(prime_row, loop.prime_args(0)),
                 (K.observe_row, self._observe_args(0))]
        if self.B == 1:
            calls.append((K.env_step_row, self._row0))
        else:
            batch = self._kernels[1] if self.threads == 1 else self._kernels[2]
            calls.append((batch, (*self._step_args(), self.skip, self.status, self.done,
                                  self.clipped)))
        return calls

    def _step_args(self) -> tuple:
        loop = self.loop
        return (loop.FB, loop.IB, loop.pc.cf, loop.pc.ci, loop.ST, loop.STATS, self.actions,
                self.env_p, self.env_i, self.steps, self.int_error, self.params_obs,
                self.obs, self.terms, self.loop_out, self.step_out)

    def _observe_args(self, b: int) -> tuple:
        loop = self.loop
        return (loop.FB[b], loop.IB[b], loop.pc.cf[b], loop.pc.ci[b], loop.ST[b:b + 1],
                self.env_p[b], self.env_i, self.int_error[b], self.params_obs[b], self.obs[b])

    def _await_background(self) -> None:
        """Load the closed loop, then wait for the background compile of the env's kernels
        (if one runs), so that their first calls load the cached code."""
        if self._background is not None:
            self.loop.load()
            self._background.wait("the environment's kernels")
            self._background = None

    # -- reset -------------------------------------------------------------------------
    def _nominal_params(self) -> dict:
        out = {"payload": 0.0, "payload_mass": 0.0, "mass_scale": (1.0,) * self.n,
               "restitution": self._nominal_e, "mu": (0.0,) * self.m,
               "oracle": self.config.oracle}
        if self._geometry:
            out["wall_offset"] = out["wall_tilt"] = (0.0,) * self.m
        return out

    def _draw_params(self, rng) -> dict:
        """The true model's parameters: the preset's, or drawn from ``rng`` (randomize)."""
        mm, n = self.mismatch, self.n
        if mm is None:
            return self._nominal_params()
        if self.config.randomize:
            payload = float(rng.uniform(*mm.payload_range)) if mm.has_payload else 0.0
            scale = (tuple(float(x) for x in 1.0 + rng.uniform(-mm.mass_range, mm.mass_range,
                                                                n))
                     if mm.mass_scale else ())
            e = float(rng.uniform(*mm.restitution_range)) if mm.restitution is not None \
                else None
            # drawn after the others, so the other presets' draws are unchanged
            mu = (tuple(float(x) for x in rng.uniform(*mm.mu_range, self.m))
                  if mm.has_friction else None)
            # the geometry last (issue 31): the offsets, then the tilts, one per wall
            offset = tilt = None
            if mm.wall_offset is not None:
                r = mm.wall_offset_range
                offset = tuple(float(x) for x in rng.uniform(-r, r, self.m))
            if mm.wall_tilt is not None:
                r = mm.wall_tilt_range
                tilt = tuple(float(x) for x in rng.uniform(-r, r, self.m))
        else:
            payload, scale, e, mu = mm.payload, mm.mass_scale[:n], mm.restitution, mm.mu
            offset, tilt = mm.wall_offset, mm.wall_tilt
        sc = self.scenario
        arm, walls = mm.plant(sc.arm, sc.walls, payload=payload, mass_scale=scale,
                              restitution=e, mu=mu, wall_offset=offset, wall_tilt=tilt,
                              pivot=sc.reference.center)
        out = {"payload": payload, "payload_mass": payload * sc.arm.masses[-1],
               "mass_scale": scale if scale else (1.0,) * n,
               "restitution": tuple(w.e for w in walls), "mu": tuple(w.mu for w in walls),
               "oracle": self.config.oracle,
               "_arm": arm, "_walls": walls}
        if self._geometry:
            out["wall_offset"] = mm.per_wall("wall_offset", offset, self.m) or (0.0,) * self.m
            out["wall_tilt"] = mm.per_wall("wall_tilt", tilt, self.m) or (0.0,) * self.m
        return out

    def _initial_theta(self, rng, walls) -> np.ndarray:
        """On the reference at t = 0, offset uniformly in a disc of radius ``init_offset``
        (reflected into the admissible side of the TRUE ``walls``, the plant's, with a 1 mm
        margin), at rest."""
        ctl, sc = self.controller, self.scenario
        if self.config.init == "scenario":
            if sc.theta0 is not None:
                return np.array(sc.theta0, float)
            return ctl.initial_state_on_reference(sc.offset)
        r = self.config.init_offset * math.sqrt(rng.uniform())
        a = 2.0 * math.pi * rng.uniform()
        p0 = np.array(sc.reference.point(0.0))
        p = p0 + r * np.array([math.cos(a), math.sin(a)])
        for w in walls:
            g = w.gap_of_point(p)
            if g < INIT_MARGIN:
                p = p + 2.0 * (INIT_MARGIN - g) * np.array(w.normal)
        return ctl.initial_state_on_reference(p - p0)

    def task_controller(self, b: int = 0) -> TrackingController:
        """The task of row ``b`` as the truth has it: a :class:`TrackingController` of the
        scenario's task for the row's TRUE walls (the nominal controller itself when they
        are the nominal ones). For statistics and the task metrics only; the row's
        controller reads its own walls (the oracle's are these)."""
        return self.loop.task_controller(self.plant_walls[b])

    def reset_row(self, b: int, seed: int | None = None, options: dict | None = None):
        """Reset row ``b``; ``seed`` re-seeds its generator. ``options``: ``theta``,
        ``dtheta`` (an explicit initial state)."""
        if seed is not None or self.rngs[b] is None:
            self.rngs[b] = np.random.default_rng(seed)
        rng = self.rngs[b]
        options = dict(options or {})
        unknown = set(options) - {"theta", "dtheta"}
        if unknown:
            raise ConfigError(f"unknown reset option(s) {sorted(unknown)}; valid: 'theta', "
                              f"'dtheta'.")
        params = self._draw_params(rng)
        arm, walls = params.pop("_arm", None), params.pop("_walls", None)
        if arm is not None:
            oracle = self.config.oracle
            # the oracle is given the true walls only when they differ (a geometry
            # mismatch): the other presets' oracle rows are packed as they were
            self.loop.set_models(b, arm, walls, controller_arm=arm if oracle else None,
                                 controller_walls=walls if oracle and self._geometry
                                 else None)
        self.plant_walls[b] = self.scenario.walls if walls is None else walls
        if self._geometry and self.config.w_contact != 0.0:
            # the contact term judges the row on the schedule of its TRUE walls (issue 31)
            self.env_p[b, K.N_ENV_P + self.n:] = contact_table(self.task_controller(b),
                                                               self.T, self.max_steps)
        theta = options.get("theta")
        theta = self._initial_theta(rng, self.plant_walls[b]) if theta is None else theta
        if self._background is not None:
            self._await_background()
        self.loop.reset(b, theta, options.get("dtheta"))
        self.params[b] = params
        self.params_obs[b, 0] = params["payload"]
        self.params_obs[b, 1] = params["restitution"][0]
        self.params_obs[b, 2:2 + self.n] = params["mass_scale"]
        col = 2 + self.n
        if self._friction:
            self.params_obs[b, col:col + self.m] = params["mu"]
            col += self.m
        if self._geometry:
            self.params_obs[b, col:col + self.m] = params["wall_offset"]
            self.params_obs[b, col + self.m:col + 2 * self.m] = params["wall_tilt"]
        self.steps[b] = 0
        self.needs_reset[b] = False
        self.clipped_total[b] = 0
        self.next_row[b] = 0
        self.int_error[b] = 0.0
        self.history[b] = 0.0
        self.step_out[b] = 0.0
        self.step_out[b, K.O_OBS_FINITE] = 1.0
        if self._history_col is not None:
            self.obs[b, self._history_col:] = 0.0

    # -- step ------------------------------------------------------------------------------
    def check_action(self, action) -> np.ndarray:
        """(B, n) float64 actions: shape and finiteness are refused with ``ValueError``.

        A single env takes exactly shape (n,): a batch-shaped (1, n) action is refused, not
        flattened (it is almost always a policy that kept its batch axis), as MuJoCo's
        ``do_simulation`` refuses a wrong shape."""
        a = np.asarray(action, dtype=np.float64)
        if a.shape != self.action_shape:
            single = self.action_shape == (self.n,)
            what = "per joint" if single else "per joint and environment"
            hint = ""
            if single and a.size == self.n:
                hint = (" A single environment takes one action, not a batch: drop the batch "
                        "axis (action[0]), or use gym.make_vec for several environments.")
            raise ShapeError(f"action must have shape {self.action_shape} (one value in "
                             f"[-1, 1] {what}), got shape {a.shape}.{hint}")
        a = a.reshape(self.actions.shape)
        if not np.isfinite(a).all():
            bad = np.argwhere(~np.isfinite(a))[0].tolist()
            raise ValueError(f"action must be finite, got {a[tuple(bad)]} at index "
                             f"{bad if len(self.action_shape) > 1 else bad[1:]}. NaN or inf "
                             f"actions are refused; check the policy's output.")
        return a

    def step(self, actions, active=None):
        """One control period of the rows in ``active`` (all by default). Writes
        ``self.obs`` (B, d), ``self.terms`` (B, 6), ``self.step_out``, ``self.status``,
        ``self.clipped``; returns ``(obs float32, reward, terminated, truncated)``."""
        self.actions[:] = self.check_action(actions)
        loop = self.loop
        if self._background is not None:
            self._await_background()
        if active is None:
            self.skip[:] = 0
        else:
            np.logical_not(active, out=self.skip, casting="unsafe")
        if self.B == 1 and active is None:
            self._step_row0()
        else:
            batch = self._kernels[1] if self.threads == 1 else self._kernels[2]
            args = (*self._step_args(), self.skip, self.status, self.done, self.clipped)
            with compile_notice(batch, "the vector environment's step"):
                if self.threads in (None, 1):
                    batch(*args)
                else:
                    prev = numba.get_num_threads()
                    numba.set_num_threads(self.threads)
                    try:
                        batch(*args)
                    finally:
                        numba.set_num_threads(prev)
        loop.status[:] = self.status
        loop.done[:] = self.done
        self.clipped_total += self.clipped
        if self._history_col is not None:
            self._push_history(slice(None) if active is None else np.flatnonzero(active))
        obs = self.obs.astype(np.float32)
        finite = (self.step_out[:, K.O_OBS_FINITE] != 0.0) | (self.skip != 0)
        if self._history_col is not None:
            finite &= np.isfinite(obs).all(axis=1)
        if not finite.all():  # cannot come from a finite state; never let it out
            self.status[~finite & (self.status == 0)] = STATUS_BAD_OBSERVATION
            obs = np.nan_to_num(obs, nan=0.0, posinf=1e6, neginf=-1e6)
        reward = self.step_out[:, K.O_REWARD].copy()
        terminated = self.status != 0
        truncated = (self.steps >= self.truncate_at) & ~terminated
        if active is not None:
            terminated &= active
            truncated &= active
        self.needs_reset |= terminated | truncated
        return obs, reward, terminated, truncated

    def step_single(self, action) -> tuple:
        """The single environment's step (``B == 1``): :meth:`step` with Python scalars,
        ``(obs float32 (d,), reward, terminated, truncated)``, without its batch
        bookkeeping. The same kernel, the same results."""
        if self._history_col is not None:
            obs, reward, term, trunc = self.step(action)
            return obs[0], float(reward[0]), bool(term[0]), bool(trunc[0])
        if (type(action) is not np.ndarray or action.shape != self.action_shape
                or action.dtype.kind != "f"):
            action = self.check_action(action)[0]  # refuses a wrong shape with a message
        self._action0[:] = action
        if self._background is not None:
            self._await_background()
        s = self._step_row0()
        if s == K.STATUS_BAD_ACTION:  # nothing was stepped: say what is wrong
            self.check_action(action)
            raise AssertionError("unreachable: check_action accepted a non-finite action")
        self.loop.status[0] = s
        self.loop.done[0] = self.done[0]
        self.clipped_total[0] += self.clipped[0]
        obs = self._obs0.astype(np.float32)
        out = self._out0
        if out[K.O_OBS_FINITE] == 0.0:  # cannot come from a finite state; never let it out
            if s == 0:
                s = self.status[0] = self.loop.status[0] = STATUS_BAD_OBSERVATION
            obs = np.nan_to_num(obs, nan=0.0, posinf=1e6, neginf=-1e6)
        terminated = s != 0
        truncated = not terminated and int(self.steps[0]) >= self.truncate_at
        if terminated or truncated:
            self.needs_reset[0] = True
        return obs, float(out[K.O_REWARD]), terminated, truncated

    def _step_row0(self) -> int:
        """Row 0's kernel on its 1-D views (no batch kernel); returns the status."""
        row_step = self._kernels[0]
        if row_step.overloads:
            s, d, k = row_step(*self._row0)
        else:
            with compile_notice(row_step, "the environment's step (controller + plant)"):
                s, d, k = row_step(*self._row0)
        if s == K.STATUS_BAD_ACTION:
            return s
        self.status[0], self.done[0], self.clipped[0] = s, d, k
        return s

    #: ``info`` keys read from the period's accumulators (:data:`controllers.packing.ACC`):
    #: (key, index in ``acc``, type)
    _ACC_INFO = (("V", 3, float), ("int_V", 0, float), ("int_V_controller", 1, float),
                 ("int_V_task", 8, float), ("impacts", 4, int), ("max_penetration", 5, float))

    def info(self, b: int | None = None, live=None) -> dict:
        """The info of the last step: of row ``b`` (an int: Python scalars and (n,) arrays,
        the single env's), or of every row (``b=None``: arrays with a leading row axis, the
        vector env's; ``live`` masks the rows whose info is valid, default all). Both forms
        come from the same table of keys, so the single env's info is the vector env's
        row ``b``."""
        loop = self.loop
        one = b is not None
        sel = b if one else slice(None)
        terms, acc = self.terms[sel], loop.acc[sel]
        if one:
            a = acc.tolist()
            info = dict(zip(_REWARD_KEYS, terms.tolist()))
            for key, j, kind in self._ACC_INFO:
                info[key] = kind(a[j])
            info["action_clipped"] = int(self.clipped[b])
            info["clipped_total"] = int(self.clipped_total[b])
            info["t"] = float(loop.scalars[b, 3])
            info["steps"] = int(self.steps[b])
        else:
            terms, acc = terms.copy(), acc.copy()  # the columns below are views of these
            info = {key: terms[:, j] for j, key in enumerate(_REWARD_KEYS)}
            for key, j, kind in self._ACC_INFO:
                info[key] = acc[:, j].astype(np.int64) if kind is int else acc[:, j]
            info["action_clipped"] = self.clipped.copy()
            info["clipped_total"] = self.clipped_total.copy()
            info["t"] = loop.scalars[:, 3].copy()
            info["steps"] = self.steps.copy()
        # the torques [N m] and the contact forces of the period [N] (envs.kernels
        # write_step_out): the mean normal force and the mean tangential force along each
        # wall's tangent t = (-n_y, n_x) (0 on a frictionless wall), and the stick/slip
        # state (sim.Slip) at the end of the period
        info["u_expert"] = loop.u_expert_mean[sel].copy()
        out = self.step_out[sel].copy()
        for key, cols in self._out_slices:
            info[key] = out[cols] if one else out[:, cols]
        info["slip"] = loop.slip[sel].copy()
        if one:
            info.update(self._row_objects([b])[0])
            return info
        rows = np.flatnonzero(live).tolist() if live is not None else list(range(self.B))
        cols = {key: np.empty(self.B, dtype=object) for key in self._ROW_OBJECTS}  # None
        for r, objects in zip(rows, self._row_objects(rows)):
            for key, value in objects.items():
                cols[key][r] = value
        info.update(cols)
        return info

    _ROW_OBJECTS = ("phase", "failure", "failure_message", "transition", "params")

    def _row_objects(self, rows) -> list:
        """The Python objects of the info of each row in ``rows`` (a list of ints): one dict
        of the keys of :attr:`_ROW_OBJECTS` per row."""
        ST = self.loop.ST
        if len(rows) == 1:  # the single env: scalar reads (a fancy index costs more)
            r = rows[0]
            columns = ((int(ST["phase"][r]),), (int(self.status[r]),), (int(ST["row"][r]),),
                       (int(self.next_row[r]),))
        else:
            columns = (ST["phase"][rows].tolist(), self.status[rows].tolist(),
                       ST["row"][rows].tolist(), self.next_row[rows].tolist())
        out = []
        for r, phase, s, row, next_row in zip(rows, *columns):
            out.append({"phase": _PHASE_NAMES[phase],
                        "failure": None if s == 0 else self._failure_name(s),
                        "failure_message": None if s == 0 else self._failure_message(r, s),
                        "transition": (None if row < next_row
                                       else self._finished_transition(r)),
                        "params": dict(self.params[r])})
        return out

    def _failure_name(self, s: int):
        if s == STATUS_BAD_OBSERVATION:
            return "non_finite_observation"
        return FAILURE_NAMES.get(s, f"status_{s}")

    def _failure_message(self, b: int, s: int) -> str:
        if s == STATUS_BAD_OBSERVATION:
            return "the observation was not finite"
        return self.loop.failure_text(b)

    def _finished_transition(self, b: int):
        """The transition I_k (a dict of its table row) whose accumulation of impacts ended
        (t_f) during row ``b``'s last step, else ``None``."""
        r = int(self.loop.ST["row"][b])
        if r < self.next_row[b]:
            return None
        rec = self.loop.STATS[b, min(r, self.loop.STATS.shape[1] - 1)]
        if not math.isfinite(rec["t_f"]):
            return None
        row = transition_row(rec, self.wall_names)
        row["cycle"] = int(rec["cycle"])
        self.next_row[b] = r + 1
        return row

    def observation(self) -> np.ndarray:
        """(B, d) float32 observation of every row, without stepping (after a reset)."""
        if self._background is not None:
            self._await_background()
        for b in range(self.B):
            K.observe_row(*self._observe_args(b))
        return self.obs.astype(np.float32)
