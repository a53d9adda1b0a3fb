# Paired evaluation settings (marl_api.evaluation.evaluate).
defaults:
  - /schema/eval/eval@_here_
  - _self_

episodes: 100     # initial states drawn from the problem (with seed)
seed: 0           # seeds the initial states and keys the disturbance streams
max_steps: 200    # an episode stops after this many stages
reference: null   # paired differences against this controller; null: base, else the first
