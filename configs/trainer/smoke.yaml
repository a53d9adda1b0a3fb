# @package _global_
# A complete two-iteration run of small sizes, for any problem: in seconds with
# problem=spiders_flies_small (4x4 grid, 2 spiders, 2 flies), for tests, CI and trying the command out.
# It sets no problem key, so that it serves a problem of your own as well. Only the keys it
# changes from trainer/default.yaml (and the rollout, eval, policy and value groups) are here.
defaults:
  - default
  - _self_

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
  chunk: 500
  improve_samples: [2]
  revisit: 0.0  # no second pass: seconds
  label_episodes: 200
  policy_episodes: 400
