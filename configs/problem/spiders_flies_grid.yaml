# The default problem (Example 1 with several flies): a 10x10 grid, 3 spiders, 6 flies that
# move at random; cost 1 per stage while a fly is alive. Initial cells are random. These are
# SpidersAndFlies' defaults (marl-train --cfg job shows them); the other presets list what they change.
defaults:
  - /schema/problem/spiders_flies@_here_
  - _self_
