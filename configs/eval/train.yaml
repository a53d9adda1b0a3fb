# marl-train's evaluation: every iteration's controllers on the same 1000 episodes (seed 0).
defaults:
  - default
  - _self_

episodes: 1000
