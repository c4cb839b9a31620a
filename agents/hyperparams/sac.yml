# rl-zoo3 hyperparameters for the complementarity-gym environments (SAC).
#   python -m rl_zoo3.train --gym-packages envs --env Complementarity/TwoLinkFloor-v0 \
#       --algo sac -conf agents/hyperparams/sac.yml
# The env options are those of train.py's residual runs under a hidden, per-episode payload.
# rl-zoo3 builds SB3's own SAC: the residual initialisation of agents/residual.py (zero
# last layer, zero-residual warm-up) is train.py's, not rl-zoo3's.
Complementarity/TwoLinkFloor-v0: &residual-payload
  n_timesteps: !!float 1e5
  policy: 'MlpPolicy'
  normalize: "{'norm_obs': True, 'norm_reward': False}"
  learning_rate: !!float 3e-4
  buffer_size: 300000
  batch_size: 256
  learning_starts: 2000
  gamma: 0.99
  tau: 0.005
  train_freq: 1
  gradient_steps: 1
  ent_coef: 'auto_0.005'
  policy_kwargs: "dict(net_arch=[64, 64], log_std_init=-2.5)"
  env_kwargs:
    mode: residual
    mismatch: payload
    randomize: true
    observe_integral: true

Complementarity/TwoLinkCorner-v0:
  <<: *residual-payload

Complementarity/ThreeLinkCorner-v0:
  <<: *residual-payload
