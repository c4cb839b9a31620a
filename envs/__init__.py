"""Gymnasium environments of complementarity-gym.

Importing this package registers the ids (Gymnasium 1.x imports no entry points by
itself)::

    import gymnasium as gym
    import envs                                             # registers the ids
    env = gym.make("Complementarity/TwoLinkFloor-v0", mode="residual")
    # or, from a fresh interpreter, let gym.make import the package first:
    env = gym.make("envs:Complementarity/TwoLinkFloor-v0")
    vec = gym.make_vec("Complementarity/TwoLinkFloor-v0", num_envs=8)  # native batch

``gym.pprint_registry()`` lists them under the ``Complementarity`` namespace.
"""

from __future__ import annotations

# ruff: noqa: E402
import difflib as _difflib
from pathlib import Path as _Path

from sim._cache import purge_stale as _purge_stale

# envs/kernels.py inlines the kernels of controllers/ and sim/: an edit there must
# invalidate our numba cache too
_root = _Path(__file__).parent
_purge_stale(_root, depends_on=[_root.parent / "sim", _root.parent / "controllers"])

import gymnasium as gym

from envs.arm_env import ComplementarityArmEnv
from envs.config import (
    ACTION_SCALES,
    MISMATCH_PRESETS,
    EnvConfig,
    MismatchConfig,
    make_config,
)
from envs.vector import ComplementarityVectorEnv

#: id -> controller scenario.
ENV_IDS = {
    "Complementarity/TwoLinkFloor-v0": "floor",
    "Complementarity/TwoLinkCorner-v0": "corner",
    "Complementarity/ThreeLinkCorner-v0": "corner3",
    # issue 32: the floor under the tip and the elbow, two constraints on two links
    "Complementarity/ThreeLinkFloorElbow-v0": "floor_elbow",
}


def episode_steps(env_id: str, **options) -> int:
    """Environment steps per episode of ``env_id`` with these ``gym.make`` options:
    ``cycles`` periods of the target circle, ``cycles * 10 s / control_period`` (2000 for
    the defaults, the ids' registered ``max_episode_steps``). Pass it to ``gym.make`` or
    ``gym.make_vec`` as ``max_episode_steps`` when ``cycles`` or ``control_period`` change,
    so that Gymnasium's ``TimeLimit`` and the env end the episode at the same step::

        kw = dict(cycles=5)
        env = gym.make(env_id, max_episode_steps=envs.episode_steps(env_id, **kw), **kw)
    """
    env_id = str(env_id).rpartition(":")[2]     # "envs:Complementarity/..." as gym.make
    if env_id not in ENV_IDS:
        close = _difflib.get_close_matches(str(env_id), list(ENV_IDS), n=1)
        hint = f" Did you mean {close[0]!r}?" if close else ""
        raise ValueError(f"unknown environment id {env_id!r}; the ids are "
                         f"{list(ENV_IDS)}.{hint}")
    return make_config("episode_steps", scenario=ENV_IDS[env_id], **options).max_steps


def _register():
    for env_id, scenario in ENV_IDS.items():
        if env_id in gym.registry:
            continue
        gym.register(
            id=env_id,
            entry_point="envs.arm_env:ComplementarityArmEnv",
            vector_entry_point="envs.vector:ComplementarityVectorEnv",
            kwargs={"scenario": scenario},
            # the env truncates by itself after `cycles` periods; gym.make's TimeLimit must
            # agree (see the "Episode End" section of ComplementarityArmEnv)
            max_episode_steps=episode_steps(env_id),
            disable_env_checker=False,
        )


_register()

__all__ = ["ComplementarityArmEnv", "ComplementarityVectorEnv", "EnvConfig", "MismatchConfig",
           "MISMATCH_PRESETS", "ACTION_SCALES", "ENV_IDS", "make_config", "episode_steps"]
