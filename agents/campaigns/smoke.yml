# A few-minute end-to-end check of the campaign machinery (not a result):
#   python -m agents.campaign --config agents/campaigns/smoke.yml --out /tmp/smoke \
#       --results /tmp/smoke/results
name: smoke
ids: [Complementarity/TwoLinkFloor-v0]
env: {mismatch: payload, randomize: true}
train: {algo: ppo, timesteps: 60000, n_envs: 8, torch_threads: 1, checkpoint_every: 8192}
groups:
  residual: {mode: residual, seeds: [0, 1], label: residual PPO}
  torque: {mode: torque, seeds: [0], label: pure RL (PPO torque)}
eval:
  seeds: {start: 1000, count: 6}
  payload_zero_seeds: {start: 2000, count: 3}
  fit_seeds: [0, 1]
  fit_max_evals: 12
  n_jobs: 1
report: {reps: 500, confidence: 0.95, seed: 0}
out: campaigns/smoke
results: campaigns/smoke/results
