# One policy network an agent (marl_api.policies.networks.PolicyNetwork), input: the problem's
# features and one-hots of its heuristic's controls; distilled by cross-entropy on the multiagent
# rollout controls, masked logits.
defaults:
  - /schema/policy/policy@_here_
  - _self_

sharing: separate         # separate: an MLP an agent; shared: one MLP with an agent one-hot
reformulated: false       # agent l also sees u^1..u^{l-1} (Section IV-E)
prefix_exploration: 0.0   # reformulated only: chance that a prefix control is random
heuristic_input: true     # append one-hots of mu^0(x), the problem's heuristic
hidden: [64, 64]
lr: 0.004
weight_decay: 0.0
epochs: 40
batch_size: 1024
