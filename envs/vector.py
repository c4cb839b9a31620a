"""The native vector environment: N closed loops stepped by one compiled, parallel call.

``gym.make_vec(id, num_envs=N)`` builds it (it is the ids' ``vector_entry_point``). Its
rows run exactly the code of :class:`envs.ComplementarityArmEnv` on the same data, so N
rows seeded ``seed, seed + 1, ...`` are bitwise N single environments seeded alike.

Autoreset follows Gymnasium 1.x (``metadata["autoreset_mode"]``):

* ``NEXT_STEP`` (default): a row that ended at step t is reset by the call t + 1, which
  ignores its action and returns its first observation with reward 0 and
  ``terminated = truncated = False``;
* ``SAME_STEP``: a row that ends is reset in the same call; the returned observation is
  the new episode's first, the last one is in ``info["final_obs"]`` and the last info in
  ``info["final_info"]`` (this is what the SB3 adapter uses);
* ``DISABLED``: the caller resets rows with ``reset(options={"reset_mask": mask})``.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode
from gymnasium.vector.utils import batch_space

from envs.arm_env import render_row
from envs.config import EnvConfig, make_config
from envs.core import EnvCore


def _seeds(seed, num_envs: int) -> list:
    if seed is None:
        return [None] * num_envs
    if isinstance(seed, (int, np.integer)):
        return [int(seed) + i for i in range(num_envs)]
    seeds = list(seed)
    if len(seeds) != num_envs:
        raise ValueError(f"seed must be an int, None or one seed per environment "
                         f"({num_envs}), got {len(seeds)} seeds.")
    return seeds


class ComplementarityVectorEnv(gym.vector.VectorEnv):
    """N environments of :class:`envs.ComplementarityArmEnv` in one batch.

    Parameters: ``num_envs``; ``threads`` (numba threads of the batched call, ``None``:
    numba's default, all cores); ``autoreset_mode`` (an ``AutoresetMode`` or its value);
    ``max_episode_steps`` (``gym.make_vec`` passes the id's registered value, 2000, or the
    caller's: an episode is truncated there if that comes before its own end of ``cycles``
    periods, as ``gym.make``'s ``TimeLimit`` truncates a single env; ``None`` or ``-1``:
    no such limit); every other keyword is an :class:`envs.EnvConfig` field, as for the
    single env.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 25,
                "autoreset_mode": AutoresetMode.NEXT_STEP}

    def __init__(self, num_envs: int = 1, *, threads: int | None = None,
                 autoreset_mode: AutoresetMode | str = AutoresetMode.NEXT_STEP,
                 max_episode_steps: int | None = None, **kwargs):
        if isinstance(num_envs, bool) or not isinstance(num_envs, (int, np.integer)) \
                or num_envs < 1:
            raise ValueError(f"num_envs must be an integer >= 1, got {num_envs!r}.")
        if kwargs.get("render_mode") == "human":
            raise ValueError("the vector environment renders 'rgb_array' frames only (one "
                             "per row); use a single environment for render_mode='human'.")
        if max_episode_steps is not None and (
                isinstance(max_episode_steps, bool)
                or not isinstance(max_episode_steps, (int, np.integer))
                or not (max_episode_steps >= 1 or max_episode_steps == -1)):
            raise ValueError(f"max_episode_steps must be an integer >= 1, or -1 or None for "
                             f"no limit, got {max_episode_steps!r}.")
        if max_episode_steps == -1:
            max_episode_steps = None
        self.config: EnvConfig = make_config(f"{type(self).__name__}.__init__", **kwargs)
        self.core = EnvCore(self.config, num_envs=int(num_envs), threads=threads,
                            max_episode_steps=max_episode_steps)
        own = self.core.max_steps
        registered = EnvConfig(scenario=self.config.scenario).max_steps
        if max_episode_steps is not None and max_episode_steps == registered < own:
            gym.logger.warn(
                f"max_episode_steps={max_episode_steps} (the ids' registered value, which "
                f"gym.make_vec passes unless told otherwise) truncates episodes before their "
                f"own end at step {own} (cycles={self.config.cycles}, control_period="
                f"{self.config.control_period:g} s). Pass max_episode_steps={own} to "
                f"gym.make_vec (envs.episode_steps(id, **options) computes it) so that the "
                f"two agree.")
        self.num_envs = int(num_envs)
        try:
            mode = AutoresetMode(autoreset_mode)
        except ValueError:
            raise ValueError(f"autoreset_mode must be one of "
                             f"{[m.value for m in AutoresetMode]}, got {autoreset_mode!r}."
                             ) from None
        self.metadata = dict(self.metadata, autoreset_mode=mode)
        self.autoreset_mode = mode
        n = self.core.n
        self.single_action_space = spaces.Box(-1.0, 1.0, (n,), np.float32)
        self.single_observation_space = spaces.Box(-np.inf, np.inf, (self.core.obs_dim,),
                                                   np.float32)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.render_mode = self.config.render_mode
        self._pending = np.zeros(self.num_envs, bool)   # NEXT_STEP: reset at the next call
        self._started = False
        self._renderer = None

    # -- reset ---------------------------------------------------------------------------
    def reset(self, *, seed=None, options: dict | None = None):
        options = dict(options or {})
        mask = options.pop("reset_mask", None)
        mask = np.ones(self.num_envs, bool) if mask is None else np.asarray(mask, bool)
        if mask.shape != (self.num_envs,):
            raise ValueError(f"reset_mask must have shape ({self.num_envs},), got "
                             f"{mask.shape}.")
        seeds = _seeds(seed, self.num_envs)
        for b in np.flatnonzero(mask):
            self._reset_row(int(b), seeds[b], options)
        self._started = True
        obs = self.core.observation()
        params = np.array([dict(p) for p in self.core.params] + [None], dtype=object)[:-1]
        info = {"params": params, "_params": mask.copy()}
        return obs, info

    def _reset_row(self, b: int, seed, options=None):
        rng = None
        if seed is not None or self.core.rngs[b] is None:
            rng, _ = gym.utils.seeding.np_random(seed)
            self.core.rngs[b] = rng
        self.core.reset_row(b, None, options)
        self._pending[b] = False

    # -- step ------------------------------------------------------------------------------
    def step(self, actions):
        if not self._started:
            raise RuntimeError("step() called before reset(): call reset() first.")
        core = self.core
        mode = self.autoreset_mode
        if mode == AutoresetMode.DISABLED and core.needs_reset.any():
            rows = np.flatnonzero(core.needs_reset).tolist()
            raise RuntimeError(f"rows {rows} have ended and autoreset is disabled: reset "
                               f"them with reset(options={{'reset_mask': mask}}).")
        pending = None
        if mode == AutoresetMode.NEXT_STEP and self._pending.any():
            pending = self._pending.copy()
            for b in np.flatnonzero(pending):
                self._reset_row(int(b), None)
            obs, rew, term, trunc = core.step(actions, active=~pending)
            obs[pending] = core.observation()[pending]
            rew[pending] = 0.0
        else:
            obs, rew, term, trunc = core.step(actions)
        ended = term | trunc
        if mode == AutoresetMode.NEXT_STEP:
            self._pending = ended.copy()
        info = self._batched_info(pending)
        if mode == AutoresetMode.SAME_STEP and ended.any():
            final_obs = np.full(self.num_envs, None, dtype=object)
            final_info = np.full(self.num_envs, None, dtype=object)
            for b in np.flatnonzero(ended):
                final_obs[b] = obs[b].copy()
                final_info[b] = {k: v[b] for k, v in info.items() if not k.startswith("_")}
                self._reset_row(int(b), None)
            obs = core.observation()
            info["final_obs"], info["_final_obs"] = final_obs, ended.copy()
            info["final_info"], info["_final_info"] = final_info, ended.copy()
        return obs, rew, term, trunc, info

    def _batched_info(self, pending) -> dict:
        """Gymnasium's vector info: :meth:`EnvCore.info` of every row, with ``_key`` masks
        (rows reset in this call by NEXT_STEP autoreset are masked out; ``failure`` and
        ``failure_message`` are masked to the failed rows, ``transition`` to the rows where
        one ended)."""
        live = np.ones(self.num_envs, bool) if pending is None else ~pending
        info = self.core.info(live=live)
        out = {}
        for key, val in info.items():
            out[key] = val
            out["_" + key] = live
        failed = (self.core.status != 0) & live
        out["_failure"], out["_failure_message"] = failed, failed.copy()
        out["_transition"] = np.not_equal(info["transition"], None).astype(bool)
        return out

    # -- render / close ----------------------------------------------------------------------
    def render(self):
        if self.render_mode != "rgb_array":
            gym.logger.warn("render() needs render_mode='rgb_array' for the vector env.")
            return None
        if self._renderer is None:
            from envs.rendering import ArmRenderer
            sc, size = self.core.scenario, self.config.render_size
            self._renderer = ArmRenderer(sc.arm, sc.walls, sc.reference, width=size,
                                         height=size)
        return tuple(render_row(self.core, self._renderer, b) for b in range(self.num_envs))

    def close_extras(self, **kwargs):
        self._renderer = None
