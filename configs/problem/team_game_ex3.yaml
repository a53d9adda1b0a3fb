# The paper's Example 3: one state, 2 agents with controls {0, 1}; cost 0 if u1 != u2, 1 if both
# are 0, 2 if both are 1; base policy (0, 0). Base costs 1, multiagent rollout 0, autonomous
# rollout with the base policy as signaling policy 2.
defaults:
  - /schema/problem/team_game@_here_
  - _self_

costs: [[1, 0], [0, 2]]
base: [0, 0]
