# @package _global_
# A complete two-iteration run on a 4x4 grid with 2 spiders and 2 flies, in seconds: for tests,
# CI and trying the command out.
problem:
  size: [4, 4]
  spiders: 2
  flies: 2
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
  seed: 0
  keep_last: 3
  threads: 1
  gif: true
