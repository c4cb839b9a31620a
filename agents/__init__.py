"""Residual agents over the [MB08] expert, with Stable-Baselines3.

This package is the only one that imports stable-baselines3 and torch, and it does so
lazily: ``import agents`` works without them, and the functions below raise an
``ImportError`` with the install command when they are missing.
"""

from __future__ import annotations

_INSTALL_HINT = ("the agents need stable-baselines3 and torch: install them with "
                 "python3 -m pip install -e \".[rl]\"")


def _require_sb3():
    try:
        import stable_baselines3  # noqa: F401
        import torch  # noqa: F401
    except ImportError as exc:
        raise ImportError(f"{_INSTALL_HINT} ({exc}).") from exc


def make_sb3_vec_env(env_id: str, n_envs: int = 8, **kwargs):
    """N environments of ``env_id`` as one Stable-Baselines3 ``VecEnv`` over the native
    vector env (see :func:`agents.sb3_vec_env.make_sb3_vec_env`)."""
    _require_sb3()
    from agents.sb3_vec_env import make_sb3_vec_env as make

    return make(env_id, n_envs, **kwargs)


__all__ = ["make_sb3_vec_env"]
