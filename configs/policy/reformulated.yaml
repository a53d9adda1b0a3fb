# The reformulated problem's policy (Section IV-E, eqs. 20-22): agent l sees the controls
# u^1..u^{l-1} already chosen at the stage; improved after prefixes that are the rollout's own
# controls, each random with probability prefix_exploration.
defaults:
  - default
  - _self_

reformulated: true
prefix_exploration: 0.5
