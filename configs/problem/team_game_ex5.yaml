# The paper's Example 5: one state, 2 agents with controls {0, 1}; cost 2 if u1 != u2, 1 if both
# are 0, 0 if both are 1. (1, 1) is optimal; the base policy (0, 0) is agent-by-agent optimal, so
# multiagent rollout keeps it (cost 1) while standard rollout and the optimal policy cost 0.
defaults:
  - /schema/problem/team_game@_here_
  - _self_

costs: [[1, 2], [2, 0]]
base: [0, 0]
