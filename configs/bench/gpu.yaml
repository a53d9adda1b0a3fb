# Sizes for a GPU (marl-bench bench=gpu device=cuda): batches large enough to fill one; the rest as
# in the default sizes. ${pick:FULL,QUICK} as there.
defaults:
  - default
  - _self_

simulate:
  states: ${pick:131072,4096}    # x 16 samples = 2,097,152 trajectories in one batch
  max_batch: 2097152
  reference_states: ${pick:16,16}
  repeats: ${pick:5,2}

memory:
  states: ${pick:4096,64}
  max_batch: ${pick:[16384,65536,262144,1048576],[2048,8192]}
  fixed_max_batch: ${pick:65536,2048}
