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
}


def _register():
    for env_id, scenario in ENV_IDS.items():
        if env_id in gym.registry:
            continue
        gym.register(
            id=env_id,
            entry_point="envs.arm_env:ComplementarityArmEnv",
            vector_entry_point="envs.vector:ComplementarityVectorEnv",
            kwargs={"scenario": scenario},
            disable_env_checker=False,
        )


_register()

__all__ = ["ComplementarityArmEnv", "ComplementarityVectorEnv", "EnvConfig", "MismatchConfig",
           "MISMATCH_PRESETS", "ACTION_SCALES", "ENV_IDS", "make_config"]
