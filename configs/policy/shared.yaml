# One policy network for all agents, the agent given as a one-hot input.
defaults:
  - default
  - _self_

sharing: shared
