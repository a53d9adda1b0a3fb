# The default problem (Example 1 with several flies): a 10x10 grid, 3 spiders, 6 flies that
# move at random; cost 1 per stage while a fly is alive. Initial cells are random.
defaults:
  - /schema/problem/spiders_flies@_here_
  - _self_

size: [10, 10]
spiders: 3
flies: 6
fly_motion: random
stage_cost: time
stay: null          # null: stay allowed on a grid, not on a line
spider_start: null  # null: uniform random cells
fly_start: null
