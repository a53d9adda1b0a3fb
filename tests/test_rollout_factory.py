"""`rollout_controller`, the one factory behind `marl-eval`, the trainer's evaluation, checkpoint
loading and the Ray agents: its settings mean what the controllers' own arguments mean."""

import types

import pytest
import torch

from marl_api.problems import SpidersAndFlies
from marl_api.rollout import AutonomousRollout, MultiagentRollout, StandardRollout
from marl_api.rollout.factory import rollout_controller

SETTINGS = {
    "samples": 3,
    "truncation": 4,
    "max_batch": 512,
    "significance": 1.0,
    "max_candidates": 128,
    "order": (2, 0, 1),
    "passes": 2,
    "fallback": "signal",
}


@pytest.fixture
def problem():
    return SpidersAndFlies(size=(5, 5), spiders=3, flies=2, fly_motion="random")


def decide(controller, states):
    return controller(states, torch.Generator().manual_seed(11))


@pytest.mark.parametrize("rollout", [SETTINGS, types.SimpleNamespace(**SETTINGS)], ids=["mapping", "attributes"])
def test_each_kind_equals_its_controller_built_by_hand(problem, rollout):
    base, states = problem.base_policy(), problem.initial_states(16, torch.Generator().manual_seed(3))
    shared = {"samples": 3, "truncation": 4, "max_batch": 512, "significance": 1.0}
    by_hand = {
        "standard": StandardRollout(problem, base, max_candidates=128, **shared),
        "multiagent": MultiagentRollout(problem, base, order=[2, 0, 1], passes=2, **shared),
        "autonomous": AutonomousRollout(problem, base, fallback="signal", **shared),
    }
    for kind, expected in by_hand.items():
        built = rollout_controller(kind, problem, base, rollout)
        assert type(built) is type(expected)
        assert torch.equal(decide(built, states), decide(expected, states)), kind


def test_overrides_replace_settings_and_missing_settings_take_the_controllers_defaults(problem):
    base = problem.base_policy()
    ordered = rollout_controller("multiagent", problem, base, SETTINGS, order="optimized")
    assert ordered.order == "optimized" and ordered.samples == 3
    bare = rollout_controller("autonomous", problem, base, {"samples": 5})
    default = AutonomousRollout(problem, base)
    assert (bare.samples, bare.truncation, bare.fallback) == (5, default.truncation, default.fallback)


def test_the_signaling_policy_and_the_terminal_cost_reach_autonomous_rollout(problem):
    base = problem.base_policy()

    def stay(x):
        return torch.zeros(*x.shape[:-1], problem.num_agents, dtype=torch.long)

    def terminal(x):
        return torch.zeros(x.shape[:-1])

    built = rollout_controller("autonomous", problem, base, SETTINGS, signaling_policy=stay, terminal_cost=terminal)
    assert built.signaling_policy is stay and built.terminal_cost is terminal
    assert rollout_controller("autonomous", problem, base, SETTINGS).signaling_policy is base


def test_bad_kinds_and_misplaced_signaling_policies_are_refused(problem):
    base = problem.base_policy()
    with pytest.raises(ValueError, match="kind must be one of .*got 'exact'"):
        rollout_controller("exact", problem, base, SETTINGS)
    with pytest.raises(ValueError, match="signaling policy belongs to autonomous rollout, not to 'multiagent'"):
        rollout_controller("multiagent", problem, base, SETTINGS, signaling_policy=base)
