# A probe for issue 31 (docs/campaign-attempts.md): geometry-r2.yml with payload-r4.yml's
# model selection (12 validation seeds, validation_metric task_oracle: a validation episode
# above 1.5x the oracle's RMS on its seed fails, as a held-out one does), on the five
# residual_adaptive runs that failed held-out episodes in geometry-r2. Training is
# deterministic, so the same runs train again and only the selected checkpoint can differ.
#   python -m agents.campaign --config agents/campaigns/geometry-r3-probe.yml --ids TwoLinkCorner \
#       --groups residual_adaptive --seeds 2 3   (ThreeLinkCorner: --seeds 1 3 4)
name: geometry-r3-probe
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
  validation_seeds: [500, 501, 502, 503, 504, 505, 506, 507, 508, 509, 510, 511]
  validate_every: 100000
  validation_metric: task_oracle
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
out: campaigns/geometry-r3-probe
results: results/attempts/geometry-r3-probe
