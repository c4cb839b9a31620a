# The campaign of issue 14: residual agents under a hidden payload, with enough seeds for
# intervals.  python -m agents.campaign --config agents/campaigns/payload.yml
name: payload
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
  timesteps: 1400000
  max_minutes: 10        # the issue's budget per run; a run stopped by it says time_limit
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
  validation_seeds: [500, 501, 502, 503]
  validate_every: 100000
  validation_metric: task
  # the third re-run (issue 29): PPO's rewards are not normalised. With VecNormalize's
  # running return std and its clip at 10, the residual on the adaptive controller drifted
  # into failing its cycles from 0.4-0.5 M steps (TwoLinkCorner seeds 0, 3 of the second
  # re-run); without it the same runs completed every validation to 1.0 M steps, held-out
  # IQM task cost 8.59 and 10.25, 0 failed (docs/campaign-attempts.md, "Probe")
  normalize_reward: false
groups:
  residual: {mode: residual, seeds: [0, 1, 2, 3, 4], label: residual PPO}
  torque: {mode: torque, seeds: [0, 1, 2], label: pure RL (PPO torque)}
  # the residual on the adaptive [MB08] controller (issue 15): the expert adapts its model,
  # the agent learns what is left. Its env steps cost 1.5x (6.9 k against 10.5 k env
  # steps/s with 8 envs: the regressor at every substep), so 1.0 M steps keep a run near
  # 10 min on one core.
  residual_adaptive:
    mode: residual
    seeds: [0, 1, 2, 3, 4]
    label: residual PPO on adaptive [MB08]
    env: {expert: mb08_adaptive}
    train: {timesteps: 1000000}
eval:
  seeds: {start: 1000, count: 20}              # held out: training envs use seeds 0-11
  payload_zero_seeds: {start: 2000, count: 10}
  fit_seeds: [0, 1, 2, 3]                      # constant residual: fitted on training seeds
  fit_max_evals: 80
  n_jobs: 2
report: {reps: 2000, confidence: 0.95, seed: 0}
# runs and evaluation cache (not committed), one per re-run: campaigns/payload holds the
# first's runs (another reward), campaigns/payload-r2 the second's (payload-r2.yml)
out: campaigns/payload-r3
# campaign-<id>.json/.md/png; --export-agents results/payload-r3/campaign-agents. The
# first re-run's reports and agents are results/campaign-<id>.* and results/campaign-agents,
# the second's results/payload-r2
results: results/payload-r3
