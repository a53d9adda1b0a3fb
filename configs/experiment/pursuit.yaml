# @package _global_
# Training on PettingZoo's SISL pursuit with its default parameters (16x16 grid, 8 pursuers, 30
# random evaders, surround captures, 500 cycles), from the surround base policy:
#   marl-train +experiment=pursuit
# Episodes are long (up to 500 stages, 8 agents), so the run samples fewer states than the
# default and evaluates on 30 episodes played to the end. The networks see the surround
# heuristic's controls beside the state (policy.heuristic_input), so that they learn the
# rollout's corrections to it.
defaults:
  - override /problem: pursuit

rollout:
  samples: 4
  truncation: 10
eval:
  episodes: 30
  max_steps: 500
policy:
  heuristic_input: true
  loss: cross_entropy
value:
  samples: 2
  truncation: 100
trainer:
  iterations: 1
  states: 6000
  trajectories: 60
  horizon: 500
  chunk: 500
  improve_samples: [4]
  improve_significance: [2.0]
  policy_episodes: 300  # the policies alone on 300 episodes of 500 stages
