# @package _global_
# A complete two-iteration run of small sizes, for any problem: in seconds with
# problem=spiders_flies_small (4x4 grid, 2 spiders, 2 flies), for tests, CI and trying the command out.
# It sets no problem key, so that it serves a problem of your own as well.
rollout:
  samples: 2
  truncation: 4
eval:
  episodes: 200
  max_steps: 50
policy:
  hidden: [32]
  epochs: 20
  batch_size: 128
value:
  hidden: [32]
  epochs: 5
  batch_size: 128
  samples: 2
  truncation: 30
trainer:
  iterations: 2
  states: 1000
  trajectories: 200
  horizon: 20
  exploration: 0.1
  holdout: 0.05
  chunk: 500
  improve_samples: [2]
  improve_significance: [0.0]
  terminal_cost: true
  policy_episodes: 400
  keep_better: true
  seed: 0
  keep_last: 3
  threads: 1
  gif: true
