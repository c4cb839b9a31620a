# The second run of issue 31's campaign: geometry.yml with the adaptive [MB08] law made
# robust to a mislocated held wall (docs/geometry.md, "Why the adaptive law fails on the
# corners"): on the held-out seeds 1000-1019 under geometry it fails 0 of 20 on
# TwoLinkCorner and ThreeLinkCorner, against 14 and 15 of 20 with the plain law. Only the
# group and the baseline on mb08_adaptive differ from geometry.yml, so only that group is
# run; the residual on mb08 and pure RL are geometry.yml's (results/geometry/).
#   python -m agents.campaign --config agents/campaigns/geometry-r2.yml --ids TwoLinkCorner \
#       --groups residual_adaptive --export-agents results/geometry-r2/campaign-agents
name: geometry-r2
description: >-
  Residual PPO on top of the [MB08] expert (5 seeds), on top of the adaptive [MB08]
  controller (5 seeds) and pure RL (3 seeds) on each id, with every wall's offset drawn
  per episode in ±1 cm and its tilt in ±3 degrees, hidden from the controller and the
  agent (docs/geometry.md); evaluated on 20 held-out episodes and 10 episodes with the
  exact walls per trained agent.
ids: [Complementarity/TwoLinkFloor-v0, Complementarity/TwoLinkCorner-v0,
      Complementarity/ThreeLinkCorner-v0]
# env options of training and evaluation (mode comes from the group)
env: {mismatch: geometry, randomize: true}
# TrainConfig fields (agents/config.py), as the payload campaign's (payload.yml), where
# they are explained
train:
  algo: ppo
  timesteps: 1400000
  max_minutes: 10        # the issue's budget is 12 min per run
  lr_schedule: linear
  n_envs: 8
  torch_threads: 1
  checkpoint_every: 50000
  # the leaky integral of q - q_d: the wall-normal part of the error on a contact is the
  # wall's offset in the controller's frame (docs/geometry.md). The first attempt; the
  # others the issue lists (observe_history, RecurrentPPO) go in their own groups or
  # files, with their figures in docs/campaign-attempts.md
  memory: true
  validation_seeds: [500, 501, 502, 503]
  validate_every: 100000
groups:
  residual: {mode: residual, seeds: [0, 1, 2, 3, 4], label: residual PPO}
  torque: {mode: torque, seeds: [0, 1, 2], label: pure RL (PPO torque)}
  # the adaptive law's env steps cost 1.5x (payload.yml): 1.0 M steps
  residual_adaptive:
    mode: residual
    seeds: [0, 1, 2, 3, 4]
    label: residual PPO on adaptive [MB08]
    env: {expert: mb08_adaptive}
    train: {timesteps: 1000000}
eval:
  seeds: {start: 1000, count: 20}              # held out: training envs use seeds 0-11
  # the campaign's "payload zero" episodes are the nominal plant: here the exact walls
  # (the issue's "no harm with exact walls")
  payload_zero_seeds: {start: 2000, count: 10}
  fit_seeds: [0, 1, 2, 3]
  fit_max_evals: 80
  n_jobs: 2
report: {reps: 2000, confidence: 0.95, seed: 0}
# every mb08_adaptive env of the campaign (its baseline row and residual_adaptive)
adaptive: {zero_held_normals: true, leakage: 0.1}
out: campaigns/geometry-r2
results: results/geometry-r2
