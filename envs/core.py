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

import numpy as np

from controllers.closed_loop import TrackingController, transition_row
from controllers.phases import Phase
from controllers.scenarios import SCENARIOS
from controllers.stepper import FAILURE_NAMES, ClosedLoopBatch, TorqueMode
from envs.config import EnvConfig
from sim.errors import ConfigError, ShapeError

#: Contact forces are observed divided by this [N] (the design forces are 1.5-5 N).
FORCE_OBS_SCALE = 10.0
#: log10(V + V_OBS_FLOOR) is observed, V in J (V spans 1e-8 .. 1 J in expert runs).
V_OBS_FLOOR = 1e-8
#: Margin kept from every wall by the random initial state [m].
INIT_MARGIN = 1e-3
#: Penetration is charged per millimetre.
PENETRATION_UNIT = 1e-3

_PHASES = tuple(Phase)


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
        rows.append(("params", 2 + n, "true payload fraction, restitution e, mass factors"))
    return rows


class EnvCore:
    """B environment rows over one batch of closed loops."""

    def __init__(self, config: EnvConfig, num_envs: int = 1, threads: int | None = None):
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
        max_rows = int(cfg.cycles * (self.m + 1) * 2 + 8)
        self.loop = ClosedLoopBatch(self.controller, self.sim_config, n_sub=cfg.n_sub,
                                    n_envs=self.B, singular_tol=cfg.singular_tol,
                                    V_bound=cfg.divergence_V, max_transitions=max_rows,
                                    threads=threads)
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
        self.params_obs = np.zeros((self.B, 2 + self.n))
        self.params = [self._nominal_params() for _ in range(self.B)]
        self.u_external = np.zeros((self.B, self.n))
        self._rows = np.arange(self.B)
        # the lyapunov term is charged per reward_time seconds: returns do not depend on the
        # control period
        self._time_weight = cfg.w_lyapunov * cfg.control_period / cfg.reward_time
        self._failure_cost = self._time_weight * math.log1p(cfg.divergence_V / cfg.V_ref)

    # -- reset -------------------------------------------------------------------------
    def _nominal_params(self) -> dict:
        return {"payload": 0.0, "payload_mass": 0.0, "mass_scale": (1.0,) * self.n,
                "restitution": self._nominal_e, "oracle": self.config.oracle}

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
        else:
            payload, scale, e = mm.payload, mm.mass_scale[:n], mm.restitution
        arm, walls = mm.plant(self.scenario.arm, self.scenario.walls, payload=payload,
                              mass_scale=scale, restitution=e)
        return {"payload": payload, "payload_mass": payload * self.scenario.arm.masses[-1],
                "mass_scale": scale if scale else (1.0,) * n,
                "restitution": tuple(w.e for w in walls), "oracle": self.config.oracle,
                "_arm": arm, "_walls": walls}

    def _initial_theta(self, rng) -> np.ndarray:
        """On the reference at t = 0, offset uniformly in a disc of radius ``init_offset``
        (reflected into the admissible side with a 1 mm margin), at rest."""
        ctl, sc = self.controller, self.scenario
        if self.config.init == "scenario":
            if sc.theta0 is not None:
                return np.array(sc.theta0, float)
            return ctl.initial_state_on_reference(sc.offset)
        r = self.config.init_offset * math.sqrt(rng.uniform())
        a = 2.0 * math.pi * rng.uniform()
        p0 = np.array(sc.reference.point(0.0))
        p = p0 + r * np.array([math.cos(a), math.sin(a)])
        for w in sc.walls:
            g = w.gap_of_point(p)
            if g < INIT_MARGIN:
                p = p + 2.0 * (INIT_MARGIN - g) * np.array(w.normal)
        return ctl.initial_state_on_reference(p - p0)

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
            self.loop.set_models(b, arm, walls,
                                 controller_arm=arm if self.config.oracle else None)
        theta = options.get("theta")
        theta = self._initial_theta(rng) if theta is None else theta
        self.loop.reset(b, theta, options.get("dtheta"))
        self.params[b] = params
        self.params_obs[b, 0] = params["payload"]
        self.params_obs[b, 1] = params["restitution"][0]
        self.params_obs[b, 2:] = params["mass_scale"]
        self.steps[b] = 0
        self.needs_reset[b] = False
        self.clipped_total[b] = 0
        self.next_row[b] = 0
        self.int_error[b] = 0.0

    # -- step ------------------------------------------------------------------------------
    def check_action(self, action) -> np.ndarray:
        """(B, n) float64 actions: shape and finiteness are refused with ``ValueError``."""
        a = np.asarray(action, dtype=np.float64)
        want = (self.B, self.n)
        if a.shape != want:
            if self.B == 1 and a.shape == (self.n,):
                a = a.reshape(want)
            else:
                shape = (self.n,) if self.B == 1 else want
                raise ShapeError(f"action must have shape {shape} (one value in [-1, 1] per "
                                 f"joint), got shape {a.shape}.")
        if not np.all(np.isfinite(a)):
            bad = np.argwhere(~np.isfinite(a))[0].tolist()
            raise ValueError(f"action must be finite, got {a[tuple(bad)]} at index "
                             f"{bad if self.B > 1 else bad[1:]}. NaN or inf actions are "
                             f"refused; check the policy's output.")
        return a

    def step(self, actions, active=None):
        """One control period of the rows in ``active`` (all by default). Returns
        ``obs (B, d), reward (B,), terminated (B,), truncated (B,), info`` where info holds
        (B, ...) arrays and per-row lists."""
        a = self.check_action(actions)
        clipped = np.count_nonzero((a < -1.0) | (a > 1.0), axis=1)
        a = np.clip(a, -1.0, 1.0)
        skip = np.zeros(self.B, np.int64) if active is None else (~active).astype(np.int64)
        np.multiply(a, self.scale, out=self.u_external)
        status = self.loop.step(self.u_external, self.mode, skip).copy()
        if active is not None:
            status[~active] = 0
        loop = self.loop
        self.steps += 1 if active is None else active
        self.clipped_total += clipped
        acc = loop.acc
        T = self.T
        cfg = self.config
        if cfg.observe_integral:
            err = loop.q - loop.qd
            decay = math.exp(-T / cfg.integral_tau)
            self.int_error *= decay
            self.int_error += T * err
        # reward terms
        r_V = -self._time_weight * np.log1p(acc[:, 0] / (cfg.V_ref * T))
        r_effort = -cfg.w_effort * np.mean(a * a, axis=1)
        r_impacts = -cfg.w_impacts * acc[:, 4]
        r_pen = -cfg.w_penetration * acc[:, 5] / PENETRATION_UNIT
        r_force = -cfg.w_force * acc[:, 6] / T
        failed = status != 0
        remaining = np.maximum(self.max_steps - self.steps, 0)
        r_fail = np.where(failed, -self._failure_cost * remaining, 0.0)
        reward = r_V + r_effort + r_impacts + r_pen + r_force + r_fail
        obs = self.observation()
        if not np.all(np.isfinite(obs)):  # cannot happen from a finite state; never let it out
            bad = ~np.all(np.isfinite(obs), axis=1)
            status[bad & ~failed] = -1
            obs = np.nan_to_num(obs, nan=0.0, posinf=1e6, neginf=-1e6)
            failed = status != 0
        terminated = failed
        truncated = (self.steps >= self.max_steps) & ~terminated
        if active is not None:
            terminated &= active
            truncated &= active
        self.needs_reset |= terminated | truncated
        u_exp = loop.u_expert_mean.copy()
        if self.mode == TorqueMode.TORQUE:
            u_res = self.u_external - u_exp
        else:
            u_res = self.u_external.copy()
        info = {
            "reward_lyapunov": r_V, "reward_effort": r_effort, "reward_impacts": r_impacts,
            "reward_penetration": r_pen, "reward_force": r_force, "reward_failure": r_fail,
            "V": acc[:, 3].copy(), "int_V": acc[:, 0].copy(), "int_V_controller":
            acc[:, 1].copy(), "impacts": acc[:, 4].astype(np.int64),
            "max_penetration": acc[:, 5].copy(), "u_expert": u_exp, "u_residual": u_res,
            "action_clipped": clipped, "t": loop.t.copy(),
            "phase": [_PHASES[int(p)].name for p in loop.ST["phase"]],
            "failure": [self._failure_name(int(s)) for s in status],
            "failure_message": [None if s == 0 else self._failure_message(b, int(s))
                                for b, s in enumerate(status)],
            "transition": self._finished_transitions(),
        }
        return obs, reward, terminated, truncated, info

    def _failure_name(self, s: int):
        if s == -1:
            return "non_finite_observation"
        return FAILURE_NAMES.get(s, f"status_{s}")

    def _failure_message(self, b: int, s: int) -> str:
        if s == -1:
            return "the observation was not finite"
        return self.loop.failure_text(b)

    def _finished_transitions(self) -> list:
        """Per row: the transition I_k (a dict of its table row) whose accumulation of
        impacts ended (t_f) during this step, else ``None``."""
        out = [None] * self.B
        ST, STATS = self.loop.ST, self.loop.STATS
        rows = ST["row"]
        for b in np.flatnonzero(rows >= self.next_row):
            r = int(rows[b])
            rec = STATS[b, min(r, STATS.shape[1] - 1)]
            if math.isfinite(rec["t_f"]):
                row = transition_row(rec, self.wall_names)
                row["cycle"] = int(rec["cycle"])
                out[b] = row
                self.next_row[b] = r + 1
        return out

    def observation(self) -> np.ndarray:
        """(B, d) float32 observation of every row (see :func:`observation_layout`)."""
        loop, cfg = self.loop, self.config
        th = loop.theta
        parts = [np.sin(th), np.cos(th), loop.dtheta, loop.q, loop.dq]
        if cfg.expert_obs:
            parts += [loop.qd, loop.dqd]
        parts += [loop.q[:, :self.m], loop.impulse_sum[:, :self.m] / (self.T * FORCE_OBS_SCALE)]
        if cfg.expert_obs:
            parts.append(np.eye(len(_PHASES))[loop.ST["phase"]])
        ang = (2.0 * math.pi / self.period) * loop.t
        parts += [np.sin(ang)[:, None], np.cos(ang)[:, None]]
        if cfg.expert_obs:
            V = np.clip(loop.acc[:, 3], 0.0, 1e12)
            parts.append(np.log10(V + V_OBS_FLOOR)[:, None])
        if cfg.observe_integral:
            parts.append(self.int_error)
        if cfg.observe_params:
            parts.append(self.params_obs)
        return np.concatenate(parts, axis=1).astype(np.float32)
