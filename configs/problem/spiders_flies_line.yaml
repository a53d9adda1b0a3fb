# The paper's Example 2 (Fig. 5): a line of 12 cells, 2 spiders that move left or right by one,
# 2 flies that stay put; cost 1 per stage until both flies are caught.
# Start: flies at 1 and 10, spiders at 6 and 7 (fly 1 < spider 1 <= spider 2 < fly 2). Both
# spiders are nearer fly 2, so the base policy sends both right and then both back left
# (cost 11), while the optimal policy, which multiagent rollout finds, splits them (cost 5).
defaults:
  - /schema/problem/spiders_flies@_here_
  - _self_

size: [12]
spiders: 2
flies: 2
fly_motion: stationary
stay: false
spider_start: [[6], [7]]
fly_start: [[1], [10]]
