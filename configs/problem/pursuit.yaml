# PettingZoo's SISL pursuit_v5 with its default parameters (marl_api/problems/pursuit.py): a 16x16
# grid with PettingZoo's central obstacle (obstacles: null), 8 pursuers, 30 evaders that move at
# random; an evader is caught when pursuers hold every open cell next to it (surround). The cost
# of a stage is minus the shared reward PettingZoo pays; an episode ends when every evader is
# caught or after max_cycles steps (set eval.max_steps=500 to play episodes to the end).
# base: surround (each pursuer heads for the nearest cell next to an evader that no earlier pursuer
# claimed: the greedy policy that catches under surround) or greedy (toward the nearest evader's
# cell, which catches only with surround: false, where n_catch pursuers on a cell catch).
# With env=pettingzoo the episodes run in PettingZoo itself. The values are the constructor's
# defaults (marl-train --cfg job +experiment=pursuit shows them).
defaults:
  - /schema/problem/pursuit@_here_
  - _self_
