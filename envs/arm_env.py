"""The single Gymnasium environment: a planar arm tracking a circle across walls."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from envs.config import EnvConfig, make_config
from envs.core import EnvCore


class ComplementarityArmEnv(gym.Env):
    """A planar arm tracks a circle that crosses walls, with impacts (and, optionally,
    Coulomb friction that the controller does not know, or walls that are not where it
    thinks).

    ## Description
    The environment wraps the closed loop of Morărescu & Brogliato [MB08]: a planar n-link
    arm whose end effector must follow a circle X^nc(t) that leaves the admissible domain,
    so the arm must hit the walls (impacts under Newton restitution, Moreau–Jean time
    stepping), slide along them under force control, and take off again. The paper's
    switching tracking controller (the *expert*) runs at every simulator step inside the
    compiled loop; the agent acts once per control period (zero-order hold). Three ids,
    one per controller scenario (`controllers.scenarios`):

    | id | scenario | arm | walls |
    |---|---|---|---|
    | `Complementarity/TwoLinkFloor-v0` | `floor` | two-link [MB08 §8] | floor y ≥ 0 |
    | `Complementarity/TwoLinkCorner-v0` | `corner` | two-link | floor and x ≤ 0.7 |
    | `Complementarity/ThreeLinkCorner-v0` | `corner3` | three-link, φ held | floor, x ≤ 0.7 |

    ## Action Space
    `Box(-1, 1, (n,), float32)`, one entry per joint, held over the control period. Out of
    range values are clipped (counted in `info["action_clipped"]`); NaN, inf or a wrong
    shape raise `ValueError`, a batch-shaped (1, n) action included.

    | mode | torque applied at every simulator step [N m] |
    |---|---|
    | `residual` (default) | u = u_expert + residual_scale ⊙ a |
    | `torque` | u = torque_scale ⊙ a (the expert runs in the shadow: V, q_d, phase defined) |
    | `expert` | u = u_expert (the action is ignored) |

    Default scales (`envs.config.ACTION_SCALES`), from measured expert torques:

    | scenario | residual_scale [N m] | torque_scale [N m] |
    |---|---|---|
    | floor | (5.0, 2.5) | (22.0, 8.0) |
    | corner | (5.0, 2.5) | (27.0, 13.0) |
    | corner3 | (5.0, 3.0, 1.0) | (32.0, 21.0, 5.0) |
    | floor_elbow | (5.0, 3.0, 1.0) | (29.0, 10.0, 9.0) |

    The torque scales are about 1.5x the largest expert torque of each joint; the residual
    scales cover the gravity error of a +60 % payload with margin (`envs/config.py`).

    ## Observation Space
    `Box(-inf, inf, (d,), float32)`, finite always, concatenated in this order (n joints,
    m walls; `d` = 7n + 2m + 8 for the defaults). `expert_obs=False` drops the rows
    marked E (the expert's internal signals), for pure-RL baselines.

    | part | size | content |
    |---|---|---|
    | sin_theta, cos_theta | n, n | sin θ, cos θ of the joint angles |
    | dtheta | n | θ̇ [rad/s] |
    | q, dq | n, n | paper coordinates q = Q(θ) (the wall gaps first) and q̇ (model walls) |
    | q_d, dq_d (E) | n, n | the expert's desired q_d, q̇_d |
    | gap | m | wall gaps [m] of the controller's (nominal) walls, from θ |
    | force | m | mean contact force of the last period / 10 N |
    | phase (E) | 5 | one-hot FREE, APPROACH, IMPACTS, CONSTRAINED, TAKEOFF |
    | cycle_phase | 2 | sin, cos of 2π t / T (T = 10 s, the circle's period) |
    | log_V (E) | 1 | log10(V + 1e-8), V of (13) in J |
    | int_error | n | with `observe_integral`: leaky ∫(q − q_d) dt, time constant integral_tau |
    | params | 2 + n (+ m) (+ 2m) | `observe_params`: payload, e, masses (+ μ) (+ offsets, tilts) |
    | history | 2nk | `observe_history` = k: q − q_d, u_expert/scale; last k periods, newest first |

    Under `mismatch="geometry"` the true walls differ from the controller's: `q` and
    `gap` stay the controller's (joint encoders and its own wall model), `params` lists μ
    per wall with friction, then each wall's offset [m] and tilt [rad]; `force` is the
    measured contact force on the TRUE walls; `info["max_penetration"]` and the
    transition rows' `H`, `eps_t0`, `max_penetration` are statistics of the true gaps,
    never inputs of the controller (docs/geometry.md). The reward, a training signal
    rather than a sensor, judges each row on its TRUE walls: V_task in their paper
    coordinates and the contact term on their schedule (docs/geometry.md, "The reward
    judges the true walls"); the render draws them, and the controller's model dashed.
    The observed force is the normal one. Every step's `info` also holds the contact
    forces of the period per wall [N]: `force` (mean normal force), `force_t` (mean
    tangential force along the wall's tangent t = (−n_y, n_x), 0 on a frictionless wall)
    and `slip` (the stick/slip state at the end of the period, a `sim.Slip`: 0 none,
    1 stick, 2 slip along +t, 3 along −t).

    ## Rewards
    The sum of named terms, each in `info` (`reward_<name>`); a test checks the sum.

    | term | value per step | default weight |
    |---|---|---|
    | lyapunov | −w_lyapunov · (T_c / reward_time) · log1p(V̄_task / V_ref) | 1.0 |
    | effort | −w_effort · mean(a²) | 0.0 |
    | impacts | −w_impacts · (impacts in the period) | 0.0 |
    | penetration | −w_penetration · (max penetration in the period, mm) | 0.0 |
    | force | −w_force · mean excess of the contact force over its design [N] | 0.0 |
    | contact | −w_contact · (T_c / reward_time) · Σ_i on_i(t) e_i(t) / 10 N | 4.0 |
    | failure | on failure: the lyapunov term at V̄ = divergence_V, times the steps left | — |

    V̄_task is the mean over the control period T_c of the Lyapunov function (13) of [MB08],
    V = ½ sᵀ M_q s + γ1 γ2 q̃ᵀq̃, measured against the *task's schedule*: q̃ = q − q_task(t)
    and s = q̃̇ + γ2 q̃, with q_task(t) the reference q^nc(t) projected on the walls (its
    wall coordinates clamped at 0, with their velocity), the path that [MB08, §4 (i)-(ii)]
    asks the arm to follow. q_task depends on t alone, never on the controller's state,
    so no policy can move it. (The [MB08] controller's own V is measured against its
    designed q_d, which a policy can freeze: a tip held just off the wall keeps the
    transition open, q_d stays at the wall, and that V stays near 1e-4 J while the tip
    is 10 cm off the circle. `V_reference="controller"` restores that reward, for
    comparison only.) M_q is the *plant's* (true) mass matrix, so the reward ranks every
    policy on one yardstick whatever model the controller holds. The per-period
    integrals are in `info`: `int_V_task` (the reward's), `int_V` (V (13) against the
    controller's q_d with the plant's mass matrix, the paper's yardstick) and
    `int_V_controller` (the same with the controller's nominal mass matrix).
    V spans eight decades, so the term is logarithmic: log1p(x) ≈ x below V_ref (linear
    in V near the target, so any decrease of V is rewarded) and ≈ log x above it
    (start-up and failures do not swamp the rest). Dividing by reward_time = 0.1 s makes
    the return independent of T_c. The expert pays mostly during its transitions, where
    its designed approach (14)-(16) leaves the projected circle by design: with
    V_ref = 1e-3 J an expert episode (seed 3000) returns −105 on TwoLinkFloor, −231 on
    TwoLinkCorner and −258 on ThreeLinkCorner, of which the contact term is −0.1, −19.5
    and −20.1 (−10, −26, −87 with `V_reference="controller"` and `w_contact=0`). The
    failure term charges the rest of the episode at the
    divergence bound, so that failing early never pays, and a transition held open ends
    in the failure `transition_timeout`.
    The contact term measures the force task on the same schedule, with
    e_i = abs(f̄_i − f_task,i(t)) + F_lift [g_i > 1 mm]: f̄_i is the mean
    normal force of the period on wall i, and on_i(t) = 1 in the wall's scheduled
    constrained phase [t_contact, t_entry − ε] of the task metrics (`controllers.task`),
    where f_task,i(t) is the force the design prescribes there (β of (19)/(22),
    C1 (t_d − t) before a detachment, C2 (23)). It is the task cost's force error, per
    step: a tip lifted off the wall in that phase pays f_task, and a tip that slides
    along the wall on the circle without pushing, which V_task alone rewards, pays for
    the force it does not apply. Why it is on, and at 4: without it, a pure-RL agent that
    tracks the projected circle but misses the force by 35 N (TwoLinkCorner, task cost
    36 against the oracle's 16) returned −30 against the oracle's −219; over every
    committed agent and baseline (`python -m experiments.yardstick contact`, seeds
    3000–3003, `results/yardstick-contact-<id>.md`) the Kendall τ between the return and
    the task cost is 0.55 / 0.35 / 0.71 (TwoLinkCorner / TwoLinkFloor / ThreeLinkCorner)
    at weight 0 and 0.66 / 0.79 / 0.82 at 4 (the best of 0–8 on two ids), and the
    policies ranked above the oracle with a worse task cost go from 3 / 14 / 5 to
    1 / 1 / 2 (those left fail a binary criterion of the task, a held contact or the
    1.5× tracking bound, on one or two of four seeds, or tie the oracle within 0.4).
    `lift_force` = F_lift adds a fixed price to the force error while the tip is more
    than 1 mm off a wall that the schedule holds (g_i: the gap at the period's end, the
    task metrics' contact tolerance), the completion criterion's own test. Why: in a
    first training under the contact term alone, the return rose while validation
    episodes stopped completing their cycles, the tip lifted off a wall whose prescribed
    release force C1 (t_d − t) is small (docs/campaign-attempts.md). Why 10 N (twice β):
    on the committed agents (`python -m experiments.yardstick lift`,
    `results/yardstick-lift-<id>.md`) Kendall τ goes from 0.79 / 0.66 / 0.83 at 0 to
    0.82 / 0.67 / 0.83, and the policies ranked above the oracle with a worse task cost
    from 1 / 1 / 2 to 0 / 1 / 2 (TwoLinkFloor / TwoLinkCorner / ThreeLinkCorner); the
    experts never lift. 0 gives the term without the price.

    ## Starting State
    At reset (from `self.np_random`): with `randomize`, the true model's parameters are
    drawn first (under `mismatch="friction"`, each wall's μ uniformly in [0, 0.5]; without
    `randomize`, μ = 0.25 on every wall; the controller stays friction-blind, as [MB08];
    under `mismatch="geometry"`, each wall's offset along its normal uniformly in ±δ,
    δ = `wall_offset_range` = 0.01 m, and its tilt uniformly in ±α, α = `wall_tilt_range`
    = 3°, about the wall's point nearest the circle's centre; without `randomize`, every
    wall 1 cm closer and tilted by +3°; the controller keeps its nominal walls, the
    oracle is given the true ones; `mismatch=envs.config.GEOMETRY_ALL` adds the payload
    and the friction);
    then the end effector is placed at X^nc(0) plus an offset drawn uniformly in a disc
    of radius `init_offset` (reflected into the admissible side of the TRUE walls with a
    1 mm margin), at rest, in the elbow-down posture. `init="scenario"` starts from the
    scenario's own initial state instead (for `floor`, the authors' θ(0) = (0.9, −1.6)).
    `reset(options={"theta": ..., "dtheta": ...})` gives an explicit state.

    ## Episode End
    * Truncation after `cycles` periods of the target circle: cycles · 10 s / control_period
      steps, 2000 for the defaults. The ids register `max_episode_steps=2000`
      (`gym.spec(id).max_episode_steps`), so `gym.make`'s `TimeLimit` and the env truncate
      at the same step and `truncated=True` comes once. Fewer steps (e.g. `cycles=1` or a
      longer `control_period`): the env ends first, the TimeLimit is never reached. More
      steps: pass the same number to `gym.make(..., max_episode_steps=N)` (or `-1`), with
      `N = envs.episode_steps(id, **options)`; otherwise the TimeLimit truncates at 2000,
      as for any registered env, and the env warns at the next reset. `gym.make_vec` hands
      `max_episode_steps` to the native vector env, which applies it the same way. The
      failure term always counts the steps left to the env's own end.
    * Termination on failure, with `info["failure"]` naming it: `singularity` (|det Jq|
      below `singular_tol`, which includes the reach limit), `divergence` (V above
      `divergence_V`: the [MB08] experts' own V (13); with `expert="impedance"` or
      `"hybrid"` acting, V (13) against the schedule, since the shadow [MB08] law's q_d*
      does not drive the arm), `transition_timeout` (a transition, approach and impacts, still
      open at its deadline min(τ0 + transition_budget, planned detachment − ε), set at τ0
      from the design and the schedule: `ControllerConfig.transition_budget`, default
      2 (δ + descent) = 2.8 s; the [MB08] expert's transitions last 0.95–1.29 s),
      `lcp_failure`, `non_finite_state`, `non_finite_torque`, `mass_matrix_not_pd`.
      The state stays at its last finite value and the observation
      finite; no exception escapes `step` for a state the agent caused. A step after the
      end without `reset` raises `RuntimeError`.

    ## Arguments
    Every field of `envs.EnvConfig` is a keyword of `gym.make`; an unknown keyword raises
    `TypeError` naming the closest one.

    | argument | default | meaning |
    |---|---|---|
    | scenario | "floor" | controller scenario (set by the id) |
    | mode | "residual" | "residual", "torque" or "expert" |
    | expert | "mb08" | the expert law: "mb08", "mb08_adaptive", "impedance" or "hybrid" |
    | expert_config | None | that law's config, or a dict of its fields (None: the scenario's) |
    | control_period | 0.01 | agent's period T_c [s], a whole number of simulator steps |
    | h | None | simulator step [s] (None: the scenario's, 1e-4) |
    | cycles | 2 | episode length in periods of the target |
    | residual_scale | None | torque per unit action in residual mode [N m] (None: table) |
    | torque_scale | None | torque per unit action in torque mode [N m] (None: table) |
    | expert_obs | True | observe the expert's q_d, phase and V |
    | observe_params | False | observe the true model's parameters |
    | observe_integral | False | observe a leaky integral of q − q_d (memory for a hidden payload) |
    | integral_tau | 1.0 | time constant of that integral [s] |
    | observe_history | 0 | periods of (q − q_d, expert torque) observed (memory for a payload) |
    | mismatch | None | a preset (listed below the table), a MismatchConfig or None |
    | oracle | False | the controller is given the true model (and the true walls) |
    | randomize | False | draw the mismatch parameters at every reset |
    | init | "random" | "random" or "scenario" |
    | init_offset | 0.01 | radius of the random initial offset [m] |
    | V_ref | 0.001 | reference V of the lyapunov term [J] |
    | V_reference | "schedule" | V (13) of the reward against "schedule" or "controller" |
    | reward_time | 0.1 | the lyapunov term is charged per reward_time seconds [s] |
    | w_lyapunov | 1.0 | weight of the lyapunov term |
    | w_effort | 0.0 | weight of the effort term |
    | w_impacts | 0.0 | weight of the impacts term |
    | w_penetration | 0.0 | weight of the penetration term |
    | w_force | 0.0 | weight of the force term |
    | w_contact | 4.0 | weight of the contact term (the task's force, on its schedule) |
    | lift_force | 10.0 | F_lift [N], the contact term's price of a lifted tip |
    | divergence_V | 100.0 | V above which the episode fails [J] |
    | singular_tol | 0.02 | |det Jq| / (l_a l_b) below which the episode fails |
    | render_mode | None | None, "rgb_array" or "human" |
    | render_size | 480 | width and height of rendered frames [px] |

    Mismatch presets (`envs.config.MISMATCH_PRESETS`): "payload", "masses",
    "restitution", "all", "friction", "geometry".

    ## Version History
    * v0: initial release. 2026-12-24 (issue 29): the lyapunov term measures V against
      the task's schedule (`V_reference="schedule"`; before, against the controller's
      q_d, which a stalled transition froze) and a transition held open past its
      deadline ends the episode (`transition_timeout`). Returns of earlier versions are
      not comparable. With `expert="impedance"` or `"hybrid"`, `divergence` is judged on
      V (13) against the schedule instead of the shadow [MB08] law's V (issue 30).
      Later the same day (issue 29): the contact term, on by default (`w_contact=4`;
      0 gives the reward before it), with a price of a lifted tip (`lift_force=10`).
      2026-12-25 (issue 31): the mismatch preset
      `geometry` and the config `envs.config.GEOMETRY_ALL` (walls moved and tilted,
      hidden from the controller); the random initial state is reflected against the true walls (the
      nominal ones for every other preset: their episodes are unchanged).
    """

    metadata = {"render_modes": ["rgb_array", "human"], "render_fps": 25}

    def __init__(self, **kwargs):
        self.config: EnvConfig = make_config(f"{type(self).__name__}.__init__", **kwargs)
        self.core = EnvCore(self.config, num_envs=1, single=True)
        n = self.core.n
        self.action_space = spaces.Box(-1.0, 1.0, (n,), np.float32)
        self.observation_space = spaces.Box(-np.inf, np.inf, (self.core.obs_dim,), np.float32)
        self.render_mode = self.config.render_mode
        self._renderer = None
        self._window = None
        self._ended = True

    # -- gymnasium API -------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        self._warn_if_cut_by_time_limit()
        super().reset(seed=seed)
        self.core.rngs[0] = self.np_random
        self.core.reset_row(0, None, options)
        self._ended = False
        info = {"params": dict(self.core.params[0]), "t": 0.0,
                "phase": self.core.loop.phase(0).name}
        obs = self.core.observation()[0]
        if self.render_mode == "human":
            self.render()
        return obs, info

    def step(self, action):
        if self._ended:
            raise RuntimeError("step() called on an episode that has ended (terminated or "
                               "truncated) or was never started: call reset() first.")
        obs, reward, term, trunc = self.core.step_single(action)
        self._ended = term or trunc
        if self.render_mode == "human":
            self.render()
        return obs, reward, term, trunc, self.core.info(0)

    def _warn_if_cut_by_time_limit(self):
        """gym.make wraps the env in ``TimeLimit(max_episode_steps)``, the id's registered
        value unless the caller passes another. If ``cycles`` or ``control_period`` make
        the env's own episode longer, that TimeLimit ends it first. The env cannot see the
        wrapper, but it sees the symptom: a reset before its own end, exactly at the
        registered limit. Say so once."""
        steps, own = int(self.core.steps[0]), self.core.max_steps
        if self._ended or self.spec is None or getattr(self, "_warned_cut", False):
            return
        registered = getattr(gym.registry.get(self.spec.id), "max_episode_steps", None)
        if registered is None or steps != registered or steps >= own:
            return
        self._warned_cut = True
        cfg = self.config
        gym.logger.warn(
            f"{self.spec.id}: this episode was reset at step {steps}, the id's registered "
            f"max_episode_steps, before its own end at step {own} (cycles={cfg.cycles}, "
            f"control_period={cfg.control_period:g} s): gym.make's TimeLimit truncated it. "
            f"Pass max_episode_steps={own} to gym.make (envs.episode_steps(id, **options) "
            f"computes it) so that the two agree, or max_episode_steps=-1 to leave "
            f"truncation to the env.")

    def render(self):
        if self.render_mode is None:
            gym.logger.warn("render() called without a render_mode; pass render_mode="
                            "'rgb_array' or 'human' to gym.make.")
            return None
        frame = self.render_frame(0)
        if self.render_mode == "human":
            if self._window is None:
                from envs.rendering import HumanWindow
                self._window = HumanWindow(fps=self.metadata["render_fps"])
            self._window.show(frame)
            return None
        return frame

    def render_frame(self, row: int = 0) -> np.ndarray:
        core = self.core
        if self._renderer is None:
            from envs.rendering import ArmRenderer
            size = self.config.render_size
            self._renderer = ArmRenderer(core.scenario.arm, core.scenario.walls,
                                         core.scenario.reference, width=size, height=size)
        return render_row(core, self._renderer, row)

    def close(self):
        if self._window is not None:
            self._window.close()
            self._window = None
        super().close()


def desired_tip(ctl, qd) -> np.ndarray | None:
    """The end effector's position [m] that the paper coordinates ``qd`` ask for: from its
    frame ``q_pos = R p - c`` with every wall on the tip; with walls on other points, from
    the two coordinate rows on the tip (its gap and its position along the wall, issue
    32), else ``None`` (no desired point is drawn)."""
    if ctl.R is not None:
        return np.linalg.solve(ctl.R, qd[:2] + ctl.c)
    from controllers.coordinates import ROW_AX, ROW_AY, ROW_LINK, ROW_S

    rows, offs = ctl.coords.rows, ctl.coords.offsets
    tip = [r for r in range(ctl.n) if rows[r, ROW_LINK] == ctl.n - 1 and rows[r, ROW_S] == 1.0]
    if len(tip) != 2:
        return None
    A = rows[tip][:, [ROW_AX, ROW_AY]]
    return np.linalg.solve(A, np.asarray(qd)[tip] + offs[tip])


def render_row(core: EnvCore, renderer, row: int) -> np.ndarray:
    """A frame of row ``row``: its true walls (and the controller's model of them, dashed,
    where they differ), the arm, the target point X^nc(t), the desired point q_d
    and the contact forces of the last period (inside the friction cones of the row's true
    walls when they have friction)."""
    loop, ctl = core.loop, core.controller
    # the row's TRUE walls, and the controller's model of them (dashed) where they differ
    # (a geometry mismatch)
    renderer.set_walls(core.plant_walls[row], core.scenario.walls)
    t = float(loop.t[row])
    qd = loop.qd[row]
    desired_xy = desired_tip(ctl, qd)
    forces = loop.impulse_sum[row, :core.m] / core.T
    tangential = loop.impulse_t_sum[row, :core.m] / core.T
    if not (np.all(np.isfinite(forces)) and np.all(np.isfinite(tangential))):
        forces = np.zeros(core.m)
        tangential = np.zeros(core.m)
    mu = np.array(core.params[row].get("mu", (0.0,) * core.m), dtype=float)
    return renderer.render(loop.theta[row].copy(), target_point=ctl.reference.point(t),
                           desired_point=desired_xy, forces=forces,
                           tangential_forces=tangential, mu=mu,
                           phase_name=loop.phase(row).name, t=t)

