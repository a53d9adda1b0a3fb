# A small multi-robot repair graph (the paper's reference [64]): 4 sites, edges 0-1, 1-2, 1-3,
# 2-3 (site 0 is a dead end, so the robots' control sets depend on where they are), 2 robots,
# damage levels 0..2 that rise with probability 0.3 a stage where no robot is, discount 0.9.
# The problem never terminates: rollout on it needs a truncation (rollout.truncation=20).
# Small enough for exact DP (1,296 states at most), so `optimal` works here.
defaults:
  - /schema/problem/repair@_here_
  - _self_

sites: 4
edges: [[0, 1], [1, 2], [1, 3], [2, 3]]
levels: 2
deterioration: 0.3
