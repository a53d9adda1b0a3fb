# One policy network an agent (marl_api.policies.networks.PolicyNetwork), agent l's input its own
# view of the state (problem.agent_features); distilled from the multiagent rollout's Q-factors
# (marl_api.training.distil): cross-entropy of the masked logits against softmax(-Q / (temperature c)),
# c the problem's unit of cost (marl_api.training.sample.cost_unit).
defaults:
  - /schema/policy/policy@_here_
  - _self_

sharing: separate         # separate: an MLP an agent; shared: one MLP with an agent one-hot
reformulated: false       # agent l also sees u^1..u^{l-1} (Section IV-E)
prefix_exploration: 0.0   # reformulated only: chance that a prefix control is random
view: auto                # agent: problem.agent_features(x), agent l's own view; state: problem.features(x); entities: the library's view of problem.entities(x); auto: agent where the problem writes agent_features, else entities where it describes entities, else agent
heuristic_input: true     # append one-hots of mu^0(x), the problem's heuristic (the network learns where rollout departs from it)
nearest: 8                # entities view: agent l reads its own row and the 8 entities nearest to it (null: all of them)
hidden: [64, 64]
loss: soft_q              # soft_q; cross_entropy on the rollout controls; q_regression on their Q-factors
temperature: 0.25         # soft_q's, in the problem's unit of cost (the mean stage cost of mu^k at the sampled states)
lr: 0.004
weight_decay: 0.0
epochs: 40
batch_size: 1024
