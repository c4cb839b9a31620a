"""Stable-Baselines3 adapter of the native vector environment.

SB3 does not take Gymnasium ``VectorEnv``s: it wants its own ``VecEnv``, which resets a
finished sub-environment in the same step and hands its last observation over in
``info["terminal_observation"]``. :class:`SB3VecEnv` is that, over
:class:`envs.ComplementarityVectorEnv` in ``SAME_STEP`` autoreset mode, so the N closed
loops still advance in one compiled call::

    from stable_baselines3 import SAC
    from agents import make_sb3_vec_env
    model = SAC("MlpPolicy", make_sb3_vec_env("Complementarity/TwoLinkFloor-v0", n_envs=8))
"""

from __future__ import annotations

from collections.abc import Sequence

import gymnasium as gym
import numpy as np
from gymnasium.vector import AutoresetMode
from stable_baselines3.common.vec_env import VecEnv, VecMonitor

import envs  # registers the ids
from envs.vector import ComplementarityVectorEnv

#: info keys copied into SB3's per-environment info dicts (scalars and small arrays).
INFO_KEYS = ("reward_lyapunov", "reward_effort", "reward_impacts", "reward_penetration",
             "reward_force", "reward_failure", "V", "int_V", "impacts", "max_penetration",
             "action_clipped", "t", "phase", "failure", "transition", "params")


class SB3VecEnv(VecEnv):
    """An SB3 ``VecEnv`` over a :class:`envs.ComplementarityVectorEnv` (``SAME_STEP``)."""

    def __init__(self, venv: ComplementarityVectorEnv):
        venv = venv.unwrapped if hasattr(venv, "unwrapped") else venv
        if not isinstance(venv, ComplementarityVectorEnv):
            raise TypeError(f"SB3VecEnv wraps an envs.ComplementarityVectorEnv, got "
                            f"{type(venv).__name__}.")
        if venv.autoreset_mode != AutoresetMode.SAME_STEP:
            raise ValueError(f"SB3 resets finished environments in the same step: build the "
                             f"vector env with autoreset_mode='SameStep', got "
                             f"{venv.autoreset_mode.value!r}.")
        self.venv = venv
        self.render_mode = venv.render_mode
        super().__init__(venv.num_envs, venv.single_observation_space,
                         venv.single_action_space)
        self._actions = None

    def reset(self):
        seeds = self._seeds if any(s is not None for s in self._seeds) else None
        obs, info = self.venv.reset(seed=seeds)
        self.reset_infos = [{"params": p} for p in info["params"]]
        self._reset_seeds()
        self._reset_options()
        return obs

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = actions

    def step_wait(self):
        obs, rew, term, trunc, info = self.venv.step(self._actions)
        infos = [{k: info[k][b] for k in INFO_KEYS if k in info} for b in range(self.num_envs)]
        dones = term | trunc
        for b in np.flatnonzero(dones):
            infos[b]["terminal_observation"] = info["final_obs"][b]
            infos[b]["TimeLimit.truncated"] = bool(trunc[b] and not term[b])
        return obs, rew.astype(np.float32), dones, infos

    def close(self) -> None:
        self.venv.close()

    def get_images(self) -> Sequence[np.ndarray | None]:
        frames = self.venv.render()
        return list(frames) if frames is not None else [None] * self.num_envs

    # the rows share one configuration: attributes and methods are the vector env's
    def get_attr(self, attr_name: str, indices=None) -> list:
        return [getattr(self.venv, attr_name) for _ in self._get_indices(indices)]

    def set_attr(self, attr_name: str, value, indices=None) -> None:
        setattr(self.venv, attr_name, value)

    def env_method(self, method_name: str, *method_args, indices=None, **method_kwargs):
        result = getattr(self.venv, method_name)(*method_args, **method_kwargs)
        return [result for _ in self._get_indices(indices)]

    def env_is_wrapped(self, wrapper_class, indices=None) -> list[bool]:
        return [False for _ in self._get_indices(indices)]


def make_sb3_vec_env(env_id: str, n_envs: int = 8, *, seed: int | None = None,
                     monitor: bool = True, threads: int | None = 1, **env_kwargs):
    """N environments of ``env_id`` as one SB3 ``VecEnv`` (one compiled call per step),
    wrapped in ``VecMonitor`` (episode returns and lengths for SB3's logger) by default.
    ``env_kwargs`` are the environment's options (``mode=``, ``mismatch=``, ...).

    ``threads=1`` (default) steps the rows in the calling thread: beside SB3's learner on
    a 2-core machine, a thread pool for the envs oversubscribes the cores (measured under
    load: 8 envs on 2 numba threads ran 1.1 k steps/s against 20 k on one)."""
    # max_episode_steps: the env's own episode, whatever cycles and control_period are
    venv = gym.make_vec(env_id, num_envs=int(n_envs), autoreset_mode=AutoresetMode.SAME_STEP,
                        threads=threads, **env_kwargs,
                        max_episode_steps=envs.episode_steps(env_id, **env_kwargs))
    vec = SB3VecEnv(venv)
    if seed is not None:
        vec.seed(seed)
    return VecMonitor(vec) if monitor else vec
