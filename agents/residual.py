"""Residual policy learning on top of the [MB08] expert, with Stable-Baselines3.

The environment's ``residual`` mode applies ``u = u_expert + scale * a``: the policy
learns only a correction. Following Silver et al. 2018 (*Residual Policy Learning*,
arXiv:1812.06298) and Johannink et al. 2019 (*Residual Reinforcement Learning for Robot
Control*, ICRA), the agent starts *as* the expert, so that learning can only improve on it
and the early episodes are the expert's, not a random policy's:

* **zero last layer**: the layer that outputs the action (the mean, for stochastic
  policies) has zero weights and bias, so the initial policy outputs exactly a = 0;
* **small exploration**: PPO starts with log σ = ``PPO_LOG_STD_INIT`` (σ ≈ 0.14 of the
  action scale); SAC's log σ layer starts at ``SAC_LOG_STD_INIT`` with a small initial
  entropy coefficient and a target entropy of −2 per action dimension (the default −1 asks
  for σ of order 0.4, a large residual); TD3's exploration noise is ``TD3_NOISE_STD``;
* **zero-residual warm-up**: before learning starts, SAC and TD3 collect with the current
  (zero) residual plus their small noise instead of SB3's uniform random actions, which
  would apply ±scale torques on top of the expert and fill the buffer with failures;
* the critic learns from these expert transitions first (the warm-up is the
  ``learning_starts`` steps), the "critic warm-up" of Johannink et al.

In ``torque`` mode (pure RL) none of this applies: the algorithm is SB3's default.
"""

from __future__ import annotations

import numpy as np
import torch as th
from stable_baselines3 import PPO, SAC, TD3
from stable_baselines3.common.noise import NormalActionNoise

PPO_LOG_STD_INIT = -2.0
SAC_LOG_STD_INIT = -2.5
SAC_ENT_COEF = "auto_0.005"
TD3_NOISE_STD = 0.05

DEFAULTS = {
    "ppo": {"n_steps": 256, "batch_size": 256, "n_epochs": 10, "gamma": 0.99,
            "gae_lambda": 0.95, "clip_range": 0.2, "ent_coef": 0.0,
            "policy_kwargs": {"net_arch": [64, 64]}},
    "sac": {"buffer_size": 300_000, "batch_size": 256, "learning_starts": 2_000,
            "gamma": 0.99, "tau": 0.005, "train_freq": 1, "gradient_steps": 1,
            "policy_kwargs": {"net_arch": [64, 64]}},
    "td3": {"buffer_size": 300_000, "batch_size": 256, "learning_starts": 2_000,
            "gamma": 0.99, "tau": 0.005, "train_freq": 1, "gradient_steps": 1,
            "policy_kwargs": {"net_arch": [64, 64]}},
}


class _ExpertWarmUp:
    """Mixin for off-policy algorithms: before ``learning_starts``, act with the current
    policy (zero residual at initialisation) plus the algorithm's small noise instead of
    uniform random actions."""

    def _sample_action(self, learning_starts, action_noise=None, n_envs=1):
        if self.num_timesteps < learning_starts:
            # pretend learning has started: SB3 then asks the policy (and adds the noise)
            return super()._sample_action(0, action_noise, n_envs)
        return super()._sample_action(learning_starts, action_noise, n_envs)


class ResidualSAC(_ExpertWarmUp, SAC):
    """SAC whose warm-up collects with the zero residual (see the module docstring)."""


class ResidualTD3(_ExpertWarmUp, TD3):
    """TD3 whose warm-up collects with the zero residual (see the module docstring)."""


ALGORITHMS = {"residual": {"ppo": PPO, "sac": ResidualSAC, "td3": ResidualTD3},
              "torque": {"ppo": PPO, "sac": SAC, "td3": TD3}}


def algorithm_kwargs(algo: str, mode: str, n_actions: int, overrides: dict) -> dict:
    """Keywords of the SB3 constructor for ``algo`` in ``mode`` (defaults, then the
    residual choices, then the user's overrides)."""
    kw = {k: (dict(v) if isinstance(v, dict) else v) for k, v in DEFAULTS[algo].items()}
    if mode == "residual":
        if algo == "ppo":
            kw["policy_kwargs"] = dict(kw["policy_kwargs"], log_std_init=PPO_LOG_STD_INIT)
        elif algo == "sac":
            kw["ent_coef"] = SAC_ENT_COEF
            kw["target_entropy"] = -2.0 * n_actions
        else:
            kw["action_noise"] = NormalActionNoise(np.zeros(n_actions),
                                                   TD3_NOISE_STD * np.ones(n_actions))
    elif algo == "td3":
        kw["action_noise"] = NormalActionNoise(np.zeros(n_actions), 0.1 * np.ones(n_actions))
    for key, value in overrides.items():
        if key == "policy_kwargs":
            kw["policy_kwargs"] = dict(kw["policy_kwargs"], **value)
        else:
            kw[key] = value
    return kw


@th.no_grad()
def zero_residual(model) -> None:
    """Zero the action-output layer of ``model``'s policy (and set the initial spread), so
    that the fresh policy outputs exactly a = 0 (the expert)."""
    policy = model.policy
    if isinstance(model, PPO):
        layers = [policy.action_net]
    elif isinstance(model, SAC):
        layers = [policy.actor.mu]
        policy.actor.log_std.weight.zero_()
        policy.actor.log_std.bias.fill_(SAC_LOG_STD_INIT)
    elif isinstance(model, TD3):
        layers = [_last_linear(policy.actor.mu), _last_linear(policy.actor_target.mu)]
    else:
        raise TypeError(f"no residual initialisation for {type(model).__name__}.")
    for layer in layers:
        layer.weight.zero_()
        layer.bias.zero_()


def _last_linear(seq):
    linear = [m for m in seq.modules() if isinstance(m, th.nn.Linear)]
    return linear[-1]
