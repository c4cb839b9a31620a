# A probe for issue 29 (docs/campaign-attempts.md): payload-r4.yml's residual on the
# nominal expert with twice the steps (2.8 M) and a 20-min guard, on TwoLinkFloor seeds 1
# and 2, whose 1.4 M-step runs leave 4 and 1 of 20 held-out episodes failed with their
# validation task cost still falling.
#   python -m agents.campaign --config agents/campaigns/payload-r4-long.yml --ids TwoLinkFloor
#       --groups residual --seeds 1 2 --train-jobs 2
name: payload-r4-long
description: >-
  Residual PPO on top of the [MB08] expert (5 seeds), on top of the adaptive [MB08]
  controller (5 seeds) and pure RL (3 seeds) on each id, with
  a payload in [0, 60 %] of the last link's mass drawn per episode and hidden from the
  agent; evaluated on 20 held-out episodes and 10 payload-0 episodes per trained agent.
ids: [Complementarity/TwoLinkFloor-v0, Complementarity/TwoLinkCorner-v0,
      Complementarity/ThreeLinkCorner-v0]
# env options of training and evaluation (mode comes from the group)
env: {mismatch: payload, randomize: true}
# TrainConfig fields (agents/config.py); hyperparams override agents/residual.py's DEFAULTS
train:
  algo: ppo
  # 443-541 s on one core for TwoLinkFloor with another run on the other core (2.6-3.2 k
  # steps/s); ThreeLinkCorner's take about 700 s, so the guard stops them near 1.2 M
  timesteps: 2800000
  max_minutes: 20        # twice payload.yml's guard: a probe of the budget, not a campaign
  # decayed linearly to 0 over the run: on TwoLinkCorner's residual_adaptive (5 seeds) the
  # seed whose final checkpoint had collapsed (37 J s per episode) ends at 0.0029 J s and
  # the IQM goes from 0.0046 to 0.0026 J s (docs/campaign-attempts.md)
  lr_schedule: linear
  n_envs: 8
  torch_threads: 1
  checkpoint_every: 50000
  memory: true           # observe the leaky integral of the tracking error
  # model selection (issue 29): the policy is scored on these seeds (deterministic, apart
  # from the training seeds 0-11 and the held-out 1000-1019 / 2000-2009) before the first
  # update, where the residual is exactly the expert, and every 100 k steps; the best on
  # the task cost (failed or incomplete episodes at 1000) is the run's agent. In the first
  # re-run 4 of 10 residual runs on TwoLinkCorner ended below their starting point (the
  # expert) on held-out seeds; in a first try of this selection on the mean return, the
  # validation return rose over 300 k steps while 2 of 4 validation episodes stopped
  # completing their cycles.
  # 12 seeds whose payloads (drawn per episode; on TwoLinkFloor) span the range, 0.008
  # (504) to 0.598 (501), 4 of them above 0.5; scored on the task cost with the campaign's tracking rule
  # (the oracle's RMS on each seed, run once per run)
  validation_seeds: [500, 501, 502, 503, 504, 505, 506, 507, 508, 509, 510, 511]
  validate_every: 100000
  validation_metric: task_oracle
  # the third re-run (issue 29): PPO's rewards are not normalised. With VecNormalize's
  # running return std and its clip at 10, the residual on the adaptive controller drifted
  # into failing its cycles from 0.4-0.5 M steps (TwoLinkCorner seeds 0, 3 of the second
  # re-run); without it the same runs completed every validation to 1.0 M steps, held-out
  # IQM task cost 8.59 and 10.25, 0 failed (docs/campaign-attempts.md, "Probe")
  normalize_reward: false
groups:
  residual: {mode: residual, seeds: [1, 2], label: residual PPO (2.8 M steps)}
eval:
  seeds: {start: 1000, count: 20}              # held out: training envs use seeds 0-11
  payload_zero_seeds: {start: 2000, count: 10}
  fit_seeds: [0, 1, 2, 3]                      # constant residual: fitted on training seeds
  fit_max_evals: 80
  n_jobs: 2
report: {reps: 2000, confidence: 0.95, seed: 0}
# runs and evaluation cache (not committed); the third re-run's reports and agents stay in
# results/payload-r3 (payload.yml)
out: campaigns/payload-r4-long
results: results/attempts/payload-r4-long
