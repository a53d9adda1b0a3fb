"""mu^{k+1} defers to the heuristic where its network is unsure (`trainer.defer_below`): each agent
plays mu^0's control where its most probable control's probability is below the threshold, in the
policy, its exported programs and a checkpoint; the trainer keeps a threshold only when its policy
is clearly better alone, and on a problem without discount finishing clearly more episodes is."""

from __future__ import annotations

import math

import pytest
import torch
from omegaconf import OmegaConf

from marl_api.evaluation import ControllerResult, clearly_better
from marl_api.policies.networks import NetworkPolicy, PolicyNetwork, policy_features
from marl_api.problems import SpidersAndFlies
from marl_api.training.deferral import chosen_deferral
from marl_api.training.export import export_program, programs
from marl_api.training.state import value_network

STAY = 0


def stationary():
    return SpidersAndFlies(size=(4, 4), spiders=2, flies=2, fly_motion="stationary")


def staying_network(problem, p_stay: float, reformulated: bool = False) -> PolicyNetwork:
    """Every agent's logits are the same everywhere: stay with probability `p_stay`, the other four
    grid moves sharing the rest."""
    network = PolicyNetwork(
        problem.num_agent_features,
        problem.num_agents,
        problem.num_controls,
        [8],
        reformulated=reformulated,
        heuristic_input=True,
    )
    with torch.no_grad():
        network.nets.weights[-1].zero_()
        network.nets.biases[-1].zero_()
        network.nets.biases[-1][..., STAY] = math.log(p_stay * (problem.num_controls - 1) / (1 - p_stay))
    return network


def test_a_network_plays_the_heuristics_control_where_it_is_unsure():
    problem = stationary()
    x = problem.sample_initial(256, torch.Generator().manual_seed(0))
    heuristic = problem.base_policy()(x)
    network = staying_network(problem, 0.6)
    policy = NetworkPolicy(problem, network)
    assert bool((policy(x) == STAY).all())  # never deferring: the argmax
    network.defer_below(0.5)  # 0.6 is sure enough
    assert bool((policy(x) == STAY).all())
    network.defer_below(0.7)
    assert torch.equal(policy(x), heuristic) and bool((heuristic != STAY).any())
    with pytest.raises(ValueError, match="confidence must lie in"):
        network.defer_below(1.5)
    in_turn = staying_network(problem, 0.6, reformulated=True)  # the agents choose one after another
    in_turn.defer_below(0.7)
    assert torch.equal(NetworkPolicy(problem, in_turn)(x), heuristic)


def test_the_exported_programs_defer_as_the_policy_does():
    problem = stationary()
    x = problem.sample_initial(64, torch.Generator().manual_seed(1))
    network = staying_network(problem, 0.6)
    network.defer_below(0.7)
    value = value_network(problem, OmegaConf.create({"hidden": [8]}))
    made = programs(problem, network, problem.base_policy(), value, x)
    features, valid = policy_features(problem, x, **network.inputs), problem.control_mask(x)
    policy = export_program(*made["policy"]).module()
    assert torch.equal(policy(features, valid), NetworkPolicy(problem, network)(x))
    for l in range(problem.num_agents):
        agent = export_program(*made[f"signaling_agent_{l}"]).module()
        assert torch.equal(agent(features[:, l], valid[:, l]).argmax(-1), problem.base_policy()(x)[:, l])


def test_a_network_saved_before_deferral_loads_never_deferring():
    problem = stationary()
    weights = staying_network(problem, 0.6).state_dict()
    del weights["confidence"]
    network = staying_network(problem, 0.9)
    network.defer_below(0.7)
    network.load_state_dict(weights)
    assert float(network.confidence) == 0.0


def test_a_threshold_is_kept_only_when_its_policy_is_clearly_better():
    """Agents sure to stay at probability 0.6 never catch a stationary fly; deferring below 0.7 plays
    the heuristic, which catches them all, and is kept; below 0.5 changes nothing and is not."""
    problem = stationary()
    settings = OmegaConf.create({"max_steps": 30})
    network = staying_network(problem, 0.6)
    report = chosen_deferral(problem, network, [0.5, 0.7, 0.9], 200, settings, torch.Generator().manual_seed(2))
    assert [t["confidence"] for t in report["tried"]] == [0.0, 0.5, 0.7, 0.9]
    assert [t["terminated"] for t in report["tried"]] == [0.0, 0.0, 1.0, 1.0]
    assert report["chosen"] == 0.7 and float(network.confidence) == pytest.approx(0.7)
    unchanged = staying_network(problem, 0.6)
    report = chosen_deferral(problem, unchanged, [0.5], 200, settings, torch.Generator().manual_seed(2))
    assert report["chosen"] == 0.0 and float(unchanged.confidence) == 0.0


def result(costs, finished) -> ControllerResult:
    return ControllerResult(torch.tensor(costs, dtype=torch.float64), torch.tensor(finished), 0.0, 0.0, 0.0)


def test_finishing_clearly_more_is_better_without_discount_whatever_the_capped_cost():
    n = 400
    finishes, loops = (
        result([5.0] * n, [True] * n),
        result([3.0 + (i % 2) for i in range(n)], [i % 4 > 0 for i in range(n)]),
    )
    assert clearly_better(finishes, loops, discount=1.0) and not clearly_better(loops, finishes, discount=1.0)
    assert clearly_better(loops, finishes, discount=0.9) and not clearly_better(finishes, loops, discount=0.9)
    same = result([3.0 + (i % 2) for i in range(n)], [True] * n)
    cheaper = result([2.0 + (i % 2) for i in range(n)], [True] * n)
    assert clearly_better(cheaper, same, discount=1.0) and not clearly_better(same, same, discount=1.0)
