# @package _global_
# Training on PettingZoo's SISL pursuit with its default parameters (16x16 grid, 8 pursuers, 30
# random evaders, surround captures, 500 cycles), from the surround base policy:
#   marl-train +experiment=pursuit
# Only sizes, samples, truncations, how often the rollouts are evaluated and the torch threads
# differ from the defaults: episodes are long (up to 500 stages, 8 agents), so the run samples
# fewer states, evaluates on 16 episodes played to the end (the label check plays its rollout
# on them too), the rollout controllers at the last iteration only (on a network base each takes
# minutes), and compares the policies alone on 300 at every one; the entity network's products
# are large enough to use both cores.
# The networks read the library's entity view (policy.view=auto: pursuit describes its pursuers
# and evaders and writes no agent view).
defaults:
  - override /problem: pursuit

rollout:
  samples: 4
  truncation: 10
eval:
  episodes: 16
  max_steps: 500
value:
  samples: 2
  truncation: 100
trainer:
  iterations: 3
  states: 6000
  trajectories: 60
  horizon: 500
  chunk: 500
  improve_samples: [4]
  policy_episodes: 300
  rollout_every: 3
  threads: 2
