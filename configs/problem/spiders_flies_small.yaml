# A 4x4 grid, 2 spiders, 2 flies that move at random: the smallest grid problem, for trying a
# command in seconds (marl-train problem=spiders_flies_small trainer=smoke).
defaults:
  - /schema/problem/spiders_flies@_here_
  - _self_

size: [4, 4]
spiders: 2
flies: 2
