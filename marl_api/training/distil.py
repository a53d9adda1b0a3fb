"""Phase 4 of an iteration (Fig. 7): distil the rollout controls into the policy network.

`loss="soft_q"` (the default): cross-entropy of the masked logits against `softmax(-Q / T)`, the
Boltzmann distribution of each agent's Monte Carlo Q-factors at temperature T, which carries the
margins between controls. `loss="cross_entropy"`: cross-entropy of the masked logits (controls
outside U^l(x) get probability 0) against the rollout control of every agent, averaged over
agents. Both in minibatches.
`loss="q_regression"`: least squares of each agent's logits, centred over its valid controls,
against its negated Monte Carlo Q-factors `-Q(x, u^l)` centred the same way, so that the argmax
of the logits estimates the argmin of the Q-factors: regression averages the samples' noise out,
where the argmin of noisy estimates favours the noisiest candidates. The network warm-starts from
mu^k's.
On the reformulated input agent l reads the prefix controls its target was computed after. The
trained network is mu^{k+1}, and the signaling policy of autonomous rollout with base mu^k.
"""

from __future__ import annotations

from typing import NamedTuple

import torch

from marl_api.policies.networks import masked


class Targets(NamedTuple):
    """What a policy network is distilled on, at B states: the agents' inputs `features[B, m, F]`,
    their allowed controls `mask[B, m, q]`, the rollout controls `controls[B, m]`, the prefixes each
    was chosen after `previous[B, m]` (the controls themselves but on the reformulated input), and
    the Q-factors `q_table[B, m, q]` in the problem's unit of cost (None for `cross_entropy`)."""

    features: torch.Tensor
    mask: torch.Tensor
    controls: torch.Tensor
    previous: torch.Tensor
    q_table: torch.Tensor | None = None


def centred(values: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """`values[B, m, q]` less their mean over each agent's valid controls; 0 outside them."""
    values = values.masked_fill(~mask, 0.0)
    mean = values.sum(-1, keepdim=True) / mask.sum(-1, keepdim=True).clamp(min=1)
    return (values - mean).masked_fill(~mask, 0.0)


def q_regression_loss(logits: torch.Tensor, q_table: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Mean squared error of the centred logits against the centred `-q_table`, over the valid
    controls."""
    error = centred(logits, mask) - centred(-q_table.to(logits.dtype), mask)
    return error.square().sum() / mask.sum().clamp(min=1)


def soft_targets(q_table: torch.Tensor, mask: torch.Tensor, temperature: float, labels: torch.Tensor) -> torch.Tensor:
    """`softmax(-Q / temperature)` over the valid controls, with the mass of every control whose
    Q-factor equals the rollout control's exactly moved onto the rollout control: equal estimates
    carry no preference, the rollout breaks such a tie toward the base's control (eq. 8's
    minimisation keeps it), and a network that splits it picks either control from one state to
    the next, which on a deterministic problem makes it walk back and forth."""
    target = torch.softmax((-q_table / temperature).masked_fill(~mask, float("-inf")), -1)
    tied = (q_table == q_table.gather(-1, labels.unsqueeze(-1))) & mask
    moved = (target * tied).sum(-1, keepdim=True)
    return target.masked_fill(tied, 0.0).scatter_add(-1, labels.unsqueeze(-1), moved)


def soft_q_loss(
    logits: torch.Tensor, q_table: torch.Tensor, mask: torch.Tensor, temperature: float, labels: torch.Tensor
) -> torch.Tensor:
    """Cross-entropy of the masked logits against the Boltzmann distribution of the Q-factors
    (`soft_targets`)."""
    target = soft_targets(q_table, mask, temperature, labels).to(logits.dtype)
    log_p = torch.log_softmax(masked(logits, mask), -1).masked_fill(~mask, 0.0)
    return -(target * log_p).sum(-1).mean()


def distil(network, optimizer, targets: Targets, settings, generator: torch.Generator, progress) -> float:
    """Train `network` on `targets` with the settings of the `policy` group (its `epochs`,
    `batch_size`, `loss` and `temperature`); the last epoch's mean loss."""
    features, mask, controls, previous, q_table = targets
    loss_sum = torch.zeros((), device=features.device)
    for _ in progress(range(settings.epochs), desc="distil"):
        loss_sum = torch.zeros((), device=features.device)
        order = torch.randperm(len(features), generator=generator, device="cpu").to(features.device)
        for rows in order.split(settings.batch_size):
            logits = network(features[rows], previous[rows])
            if settings.loss == "q_regression":
                value = q_regression_loss(logits, q_table[rows], mask[rows])
            elif settings.loss == "soft_q":
                value = soft_q_loss(logits, q_table[rows], mask[rows], settings.temperature, controls[rows])
            else:
                value = torch.nn.functional.cross_entropy(
                    masked(logits, mask[rows]).flatten(0, 1), controls[rows].flatten()
                )
            optimizer.zero_grad()
            value.backward()
            optimizer.step()
            loss_sum += value.detach() * len(rows)
    return float(loss_sum) / len(features)


def chosen(network, features: torch.Tensor, mask: torch.Tensor, previous: torch.Tensor) -> torch.Tensor:
    """`long[B, m]`: each agent's masked argmax of `network`."""
    with torch.no_grad():
        return masked(network(features, previous), mask).argmax(-1)


def accuracy(
    network, features: torch.Tensor, mask: torch.Tensor, targets: torch.Tensor, previous: torch.Tensor
) -> list[float]:
    """Per agent, the fraction of states at which the masked argmax is the rollout control."""
    return (chosen(network, features, mask, previous) == targets).double().mean(0).tolist()


def departures(
    network, features: torch.Tensor, mask: torch.Tensor, targets: torch.Tensor, previous: torch.Tensor, base_controls
) -> dict:
    """How mu^{k+1} (`network`) predicts where the rollout controls `targets[B, m]` depart from
    mu^k's `base_controls[B, m]`, over all agent decisions: `labels`, the fraction whose rollout
    control is not mu^k's; `policy`, the fraction where mu^{k+1}'s is not; `right`, of mu^{k+1}'s
    departures the fraction that are the rollout control; `found`, of the rollout's departures the
    fraction mu^{k+1} makes (each null where there are none). As a signaling policy (eq. 24)
    mu^{k+1} stands for the earlier agents' rollout controls; mu^k, as its own signal, is right
    wherever they do not depart, so mu^{k+1} predicts them better only when most of its departures
    are right."""
    picked = chosen(network, features, mask, previous)
    rollout, policy = targets != base_controls, picked != base_controls
    hits = (rollout & (picked == targets)).sum().item()

    def share(part: int, whole: int) -> float | None:
        return part / whole if whole else None

    made, needed = int(policy.sum()), int(rollout.sum())
    return {
        "labels": rollout.double().mean().item(),
        "policy": policy.double().mean().item(),
        "right": share(hits, made),
        "found": share(hits, needed),
    }
