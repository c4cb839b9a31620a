# rl-zoo3 hyperparameters for the complementarity-gym environments (PPO).
#   python -m rl_zoo3.train --gym-packages envs --env Complementarity/TwoLinkFloor-v0 \
#       --algo ppo -conf agents/hyperparams/ppo.yml
Complementarity/TwoLinkFloor-v0: &residual-payload
  n_timesteps: !!float 1e6
  policy: 'MlpPolicy'
  n_envs: 8
  normalize: true
  n_steps: 256
  batch_size: 256
  n_epochs: 10
  learning_rate: !!float 3e-4
  gamma: 0.99
  gae_lambda: 0.95
  clip_range: 0.2
  ent_coef: 0.0
  policy_kwargs: "dict(net_arch=[64, 64], log_std_init=-2.0)"
  env_kwargs:
    mode: residual
    mismatch: payload
    randomize: true
    observe_integral: true

Complementarity/TwoLinkCorner-v0:
  <<: *residual-payload

Complementarity/ThreeLinkCorner-v0:
  <<: *residual-payload
