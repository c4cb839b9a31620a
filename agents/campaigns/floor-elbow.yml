# The payload campaign's protocol (payload.yml, the third re-run of issue 29) on the id with
# two constraints on two links (issue 32): the floor under the tip and the elbow.
#   python -m agents.campaign --config agents/campaigns/floor-elbow.yml --train-jobs 2
# Not run yet (docs/multipoint.md): measured first, the experts alone on this id.
name: floor-elbow
description: >-
  Residual PPO on top of the [MB08] expert (5 seeds), on top of the adaptive [MB08]
  controller (5 seeds) and pure RL (3 seeds) on ThreeLinkFloorElbow, with a payload in
  [0, 60 %] of the last link's mass drawn per episode and hidden from the agent;
  evaluated on 20 held-out episodes and 10 payload-0 episodes per trained agent.
ids: [Complementarity/ThreeLinkFloorElbow-v0]
env: {mismatch: payload, randomize: true}
train:
  algo: ppo
  timesteps: 1400000
  max_minutes: 10        # the issue's budget per run; a run stopped by it says time_limit
  lr_schedule: linear
  n_envs: 8
  torch_threads: 1
  checkpoint_every: 50000
  memory: true
  validation_seeds: [500, 501, 502, 503]
  validate_every: 100000
  validation_metric: task
  normalize_reward: false
groups:
  residual: {mode: residual, seeds: [0, 1, 2, 3, 4], label: residual PPO}
  torque: {mode: torque, seeds: [0, 1, 2], label: pure RL (PPO torque)}
  residual_adaptive:
    mode: residual
    seeds: [0, 1, 2, 3, 4]
    label: residual PPO on adaptive [MB08]
    env: {expert: mb08_adaptive}
    train: {timesteps: 1000000}
eval:
  seeds: {start: 1000, count: 20}
  payload_zero_seeds: {start: 2000, count: 10}
  fit_seeds: [0, 1, 2, 3]
  fit_max_evals: 80
  n_jobs: 2
report: {reps: 2000, confidence: 0.95, seed: 0}
out: campaigns/floor-elbow
results: results/floor-elbow
