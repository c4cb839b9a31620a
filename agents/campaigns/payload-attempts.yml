# Attempts on top of payload.yml (issue 14), each a group, measured in
# docs/campaign-first-run.md. Same env, seeds and evaluation as payload.yml, so with the
# same --out the baselines' evaluations are shared. The budget is the one the first
# measured runs had (1.8 M steps, 12 min guard), so that they compare.
#  residual_vref: the lyapunov reward's V_ref lowered from 1e-3 to 1e-4 J, so that
#    log1p(V/V_ref) stays logarithmic down to the oracle's level (V of order 1e-4 J on
#    TwoLinkFloor): aimed at the geometric-mean and payload-0 targets.
#  residual_epochs5: PPO's n_epochs 10 -> 5, half the gradient steps per rollout: aimed at
#    the wall-clock target (the updates took 36 % of a run).
#  residual_history: the last 8 control periods of (q - q_d, expert torque) observed
#    (env observe_history), on top of the leaky integral, so that the policy can tell the
#    payload from the arm's response: aimed at the geometric-mean and payload-0 targets.
#    With payload.yml's budget (1.4 M steps), to compare with its committed residual runs.
#  residual_adaptive_linlr: payload.yml's residual_adaptive with the learning rate decayed
#    linearly to 0 (train lr_schedule): aimed at the late collapse of TwoLinkCorner's seed 3
#    (37 J s per episode at the final checkpoint, its training return swinging from -65 to
#    -226 over the last 150 k steps).
name: payload-attempts
ids: [Complementarity/TwoLinkFloor-v0, Complementarity/TwoLinkCorner-v0,
      Complementarity/ThreeLinkCorner-v0]
env: {mismatch: payload, randomize: true}
train:
  algo: ppo
  timesteps: 1800000
  max_minutes: 12
  n_envs: 8
  torch_threads: 1
  checkpoint_every: 50000
  memory: true
groups:
  residual_vref: {mode: residual, seeds: [0, 1, 2, 3, 4], label: "residual PPO, V_ref = 1e-4 J",
                  env: {V_ref: 1.0e-4}}
  residual_epochs5: {mode: residual, seeds: [0, 1, 2, 3, 4], label: "residual PPO, 5 epochs",
                     train: {hyperparams: {n_epochs: 5}}}
  residual_history: {mode: residual, seeds: [0, 1, 2, 3, 4],
                     label: "residual PPO, 8-period history",
                     env: {observe_history: 8}, train: {timesteps: 1400000}}
  residual_adaptive_linlr: {mode: residual, seeds: [3, 0, 1, 2, 4],
                            label: "residual PPO on adaptive [MB08], linear lr",
                            env: {expert: mb08_adaptive},
                            train: {timesteps: 1000000, lr_schedule: linear}}
eval:
  seeds: {start: 1000, count: 20}
  payload_zero_seeds: {start: 2000, count: 10}
  fit_seeds: [0, 1, 2, 3]
  fit_max_evals: 80
  n_jobs: 2
report: {reps: 2000, confidence: 0.95, seed: 0}
out: campaigns/payload
results: results/attempts
