"""Phase 4 of an iteration (Fig. 7): distil the rollout controls into the policy network.

Cross-entropy of the masked logits (controls outside U^l(x) get probability 0) against the rollout
control of every agent, summed over agents, in minibatches; the network warm-starts from mu^k's.
On the reformulated input agent l reads the prefix controls its target was computed after. The
trained network is mu^{k+1}, and the signaling policy of autonomous rollout with base mu^k.
"""
from __future__ import annotations

import torch

from marl_api.policies.networks import masked


def distil(network, optimizer, features: torch.Tensor, mask: torch.Tensor, targets: torch.Tensor,
           previous: torch.Tensor, epochs: int, batch_size: int, generator: torch.Generator, progress) -> float:
    """Train `network` on (features, rollout controls); the last epoch's mean loss per agent."""
    loss_sum = torch.zeros(())
    for _ in progress(range(epochs), desc="distil"):
        loss_sum = torch.zeros(())
        order = torch.randperm(len(features), generator=generator)
        for rows in order.split(batch_size):
            logits = masked(network(features[rows], previous[rows]), mask[rows])
            loss = torch.nn.functional.cross_entropy(logits.flatten(0, 1), targets[rows].flatten())
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
            loss_sum += loss.detach() * len(rows)
    return float(loss_sum) / len(features)


def accuracy(network, features: torch.Tensor, mask: torch.Tensor, targets: torch.Tensor,
             previous: torch.Tensor) -> list[float]:
    """Per agent, the fraction of states at which the masked argmax is the rollout control."""
    with torch.no_grad():
        chosen = masked(network(features, previous), mask).argmax(-1)
    return (chosen == targets).double().mean(0).tolist()
