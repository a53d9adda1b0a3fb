"""The distillation losses (phase 4 of an iteration): from many noisy Monte Carlo Q-factor tables
of one state, the argmin labels' most frequent winner is a noisy, worse control (the minimum of
noisy estimates is biased low), while regression on the Q-factors and the cross-entropy against
their Boltzmann distribution at a temperature above the noise learn the control of least mean."""

from types import SimpleNamespace

import pytest
import torch

from marl_api.policies.networks import PolicyNetwork
from marl_api.training.distil import Targets, accuracy, centred, departures, distil, soft_targets
from marl_api.training.outputs import departures_line

STATES, Q = 4000, 5


def noisy_tables(generator):
    """One state seen `STATES` times: control 0 costs exactly 1.0, controls 1..4 cost 1.1 on
    average with noise 0.3 (each sample independent)."""
    mean = torch.tensor([1.0, 1.1, 1.1, 1.1, 1.1], dtype=torch.float64)
    noise = torch.randn(STATES, 1, Q, generator=generator, dtype=torch.float64) * 0.3
    noise[..., 0] = 0.0
    return mean + noise


def learned_control(loss: str, temperature: float = 1.0) -> int:
    generator = torch.Generator().manual_seed(0)
    q_table = noisy_tables(generator)
    torch.manual_seed(0)
    network = PolicyNetwork(3, 1, Q, [8])
    features = torch.ones(STATES, 1, 3)
    mask = torch.ones(STATES, 1, Q, dtype=torch.bool)
    labels = q_table.argmin(-1)
    optimizer = torch.optim.Adam(network.parameters(), lr=0.01)
    settings = SimpleNamespace(epochs=10, batch_size=256, loss=loss, temperature=temperature)
    distil(
        network, optimizer, Targets(features, mask, labels, labels, q_table), settings, generator, lambda it, **_: it
    )
    with torch.no_grad():
        return int(network(features[:1]).argmax(-1))


def test_the_argmin_labels_favour_the_noisy_controls():
    labels = noisy_tables(torch.Generator().manual_seed(0)).argmin(-1).flatten()
    counts = torch.bincount(labels, minlength=Q)
    assert counts[0] < counts[1:].max()  # control 0 is the best but not the most frequent winner
    assert learned_control("cross_entropy") != 0


@pytest.mark.parametrize("loss", ["q_regression", "soft_q"])
def test_regression_and_soft_targets_learn_the_control_of_least_mean(loss):
    assert learned_control(loss) == 0


def test_centring_ignores_the_invalid_controls():
    values = torch.tensor([[[1.0, 2.0, float("inf"), 3.0]]])
    mask = torch.tensor([[[True, True, False, True]]])
    assert centred(values, mask).tolist() == [[[-1.0, 0.0, 0.0, 1.0]]]


def test_accuracy_counts_the_masked_argmax_per_agent():
    network = PolicyNetwork(2, 2, 3, [4])
    features, mask = torch.randn(10, 2, 2), torch.ones(10, 2, 3, dtype=torch.bool)
    with torch.no_grad():
        chosen = network(features).argmax(-1)
    assert accuracy(network, features, mask, chosen, chosen) == [1.0, 1.0]


def test_soft_targets_give_an_exact_tie_to_the_rollout_control():
    """Controls 0 and 2 tie exactly (a deterministic problem, or two moves into the same wall);
    the rollout kept control 2, the base's: the target puts their whole mass on 2. Without a
    tie the target is the Boltzmann distribution, to the bit."""
    q = torch.tensor([[[1.0, 3.0, 1.0, 2.0]]], dtype=torch.float64)
    mask = torch.tensor([[[True, True, True, False]]])
    target = soft_targets(q, mask, 0.5, torch.tensor([[2]]))
    boltzmann = torch.softmax((-q / 0.5).masked_fill(~mask, float("-inf")), -1)
    assert target[0, 0, 0] == 0.0 and target[0, 0, 3] == 0.0
    assert target[0, 0, 2] == pytest.approx(float(boltzmann[0, 0, 0] + boltzmann[0, 0, 2]))
    assert target[0, 0, 1] == boltzmann[0, 0, 1] and float(target.sum()) == pytest.approx(1.0)
    q[0, 0, 0] = 1.5
    untied = soft_targets(q, mask, 0.5, torch.tensor([[2]]))
    assert torch.equal(untied, torch.softmax((-q / 0.5).masked_fill(~mask, float("-inf")), -1))


def test_departures_count_where_the_signal_and_the_rollout_leave_the_base():
    """Four states, one agent, the base's control 0 everywhere: the rollout departs at states 1
    and 2, the network at 1, 2 and 3, and only its departure at 1 is the rollout's control."""
    picks = torch.tensor([0, 1, 1, 2])
    logits = torch.nn.functional.one_hot(picks, 3).float().unsqueeze(1)  # [4, 1, 3]

    def network(features, previous):
        return logits

    mask = torch.ones(4, 1, 3, dtype=torch.bool)
    rollout, base = torch.tensor([[0], [1], [2], [0]]), torch.zeros(4, 1, dtype=torch.long)
    got = departures(network, torch.zeros(4, 1, 1), mask, rollout, rollout, base)
    assert got == {"labels": 0.5, "policy": 0.75, "right": pytest.approx(1 / 3), "found": 0.5}
    agreeing = departures(network, torch.zeros(4, 1, 1), mask, base, base, base)
    assert agreeing["labels"] == 0.0 and agreeing["found"] is None and agreeing["right"] == 0.0
    line = departures_line(got)
    assert "departs in 50.0% of decisions, mu^(k+1) in 75.0%" in line and "33.3% are the rollout's" in line
    assert "n/a" in departures_line(agreeing)
