# The value network J~_k (marl_api.policies.networks.ValueNetwork) on the problem's features,
# fitted by least squares to Monte Carlo costs-to-go of mu^k.
defaults:
  - /schema/value/value@_here_
  - _self_

hidden: [64, 64]
lr: 0.001
weight_decay: 0.0
epochs: 10
batch_size: 256
samples: 4        # trajectories averaged per cost-to-go target
truncation: 100   # stages after the first simulated (the targets are costs over 101 stages)
