# A 10x10 grid, 3 spiders, 6 flies that stay put; a stage costs 1 while a fly lives plus the
# number of spiders that move (`moves`), so the spiders should share the flies out and rest when
# they are not needed. Initial cells are random.
defaults:
  - /schema/problem/spiders_flies@_here_
  - _self_

fly_motion: stationary
stage_cost: moves
