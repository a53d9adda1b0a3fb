"""`check_problem`: every shipped problem keeps the contract, and a problem broken in one rule is
reported with the method and what is wrong (one deliberately broken problem a rule)."""

from pathlib import Path

import pytest
import torch

from marl_api import check_problem
from marl_api.problems.registry import build_problem
from marl_api.problems import Problem, Repair, SpidersAndFlies
from marl_api.problems.check import ContractError
from train_helpers import CONFIGS, compose_train

PROBLEM_CONFIGS = sorted(path.stem for path in (Path(CONFIGS) / "problem").glob("*.yaml"))


@pytest.mark.parametrize("name", PROBLEM_CONFIGS)
def test_every_shipped_problem_keeps_the_contract(name):
    check_problem(build_problem(compose_train([f"problem={name}"]).problem))


def line(attributes=None, **methods):
    """Spiders and flies on a line (deterministic, terminates) with `methods` and then
    `attributes` replaced."""
    cls = type("BrokenLine", (SpidersAndFlies,), methods)
    problem = cls(size=8, spiders=2, flies=2, fly_motion="stationary")
    problem.__dict__.update(attributes or {})
    return problem


def repair(**methods):
    """A small repair problem (a support of 16 values) with `methods` replaced."""
    cls = type("BrokenRepair", (Repair,), methods)
    return cls(sites=4, edges=[[0, 1], [1, 2], [1, 3], [2, 3]], robots=2, levels=2, deterioration=0.3)


class NotAProblem:
    num_agents, num_controls = 1, 2


def support_summing_to_two(self):
    values, probabilities = Repair.disturbance_support(self)
    return values, 2 * probabilities


def lopsided_support(self):
    values, probabilities = Repair.disturbance_support(self)
    return values, torch.cat([probabilities[:1] + probabilities[1:].sum() / 2, probabilities[1:] / 2])


def costly_terminal_state(self, x, u, w):
    y, g = SpidersAndFlies.step(self, x, u, w)
    return y, torch.where(self.is_terminal(x), 1.0, g)


BROKEN = [
    (lambda: NotAProblem(), "does not subclass marl_api.problems.Problem"),
    (lambda: line({"num_agents": 0}), "num_agents: must be an integer >= 1"),
    (lambda: line({"discount": 1.5}), "discount: must be a number in (0, 1]"),
    (
        lambda: line(initial_states=lambda self, n, g=None: SpidersAndFlies.initial_states(self, n, g).float()),
        "initial_states: dtype torch.float32 instead of torch.int16",
    ),
    (
        lambda: line(initial_states=lambda self, n, g=None: SpidersAndFlies.initial_states(self, n, None)),
        "initial_states: two calls with generators of the same seed gave different states",
    ),
    (lambda: line(control_mask=lambda self, x: torch.ones(len(x), 2, dtype=torch.bool)), "control_mask: shape"),
    (
        lambda: line(
            control_mask=lambda self, x: torch.ones(len(x), 2, 2, dtype=torch.bool).index_fill_(
                1, torch.tensor([1]), False
            )
        ),
        "control_mask: agent 1 has no allowed control at the non-terminal state",
    ),
    (
        lambda: line(
            step=lambda self, x, u, w: (
                SpidersAndFlies.step(self, x, u, w)[0].float(),
                SpidersAndFlies.step(self, x, u, w)[1],
            )
        ),
        "step: next states dtype torch.float32 instead of torch.int16",
    ),
    (
        lambda: line(
            step=lambda self, x, u, w: (
                SpidersAndFlies.step(self, x, u, w)[0],
                SpidersAndFlies.step(self, x, u, w)[1].long(),
            )
        ),
        "step: costs dtype torch.int64 instead of a floating dtype",
    ),
    (
        lambda: line(
            step=lambda self, x, u, w: (
                SpidersAndFlies.step(self, x, u, w)[0],
                SpidersAndFlies.step(self, x, u, w)[1] + torch.rand(len(x)),
            )
        ),
        "step: two calls with the same (x, u, w) gave different results",
    ),
    (
        lambda: line(
            step=lambda self, x, u, w: (
                SpidersAndFlies.step(self, x, u, w)[0],
                SpidersAndFlies.step(self, x, u, w)[1] + len(x),
            )
        ),
        "step: a state's result depends on the other states of the batch",
    ),
    (
        lambda: line(
            step=lambda self, x, u, w: (
                SpidersAndFlies.step(self, x, u, w)[0],
                SpidersAndFlies.step(self, x, u, w)[1] * float("nan"),
            )
        ),
        "step: costs must be finite",
    ),
    (lambda: line(step=costly_terminal_state), "step: a terminal state must stay put at cost 0"),
    (lambda: repair(disturbance_support=support_summing_to_two), "probabilities must be >= 0 and sum to 1, got sum 2"),
    (
        lambda: repair(
            disturbance_from_uniform=lambda self, uniform: Repair.disturbance_from_uniform(self, uniform) + 2
        ),
        "which is not among the support's values",
    ),
    (lambda: repair(disturbance_support=lopsided_support), "but disturbance_from_uniform gives it"),
    (lambda: repair(is_deterministic=property(lambda self: True)), "is_deterministic: True, but the support has 16"),
    (lambda: line(features=lambda self, x: torch.zeros(len(x))), "features: must return floats [n, F]"),
    (lambda: line(agent_features=lambda self, x: torch.zeros(len(x), 3, 4)), "agent_features: must return floats"),
    (
        lambda: line(base_policy=lambda self: lambda x: torch.full((*x.shape[:-1], 2), 2, dtype=torch.long)),
        "base_policy: controls must lie in [0, 2), got 2",
    ),
    (lambda: line(config=lambda self: ["size", 8]), "config: must return a dict"),
    (
        lambda: line(config=lambda self: {**SpidersAndFlies.config(self), "speed": 2}),
        "config: BrokenLine(**config()) raised TypeError",
    ),
    (
        lambda: line(config=lambda self: {k: v for k, v in SpidersAndFlies.config(self).items() if k != "fly_motion"}),
        "config: BrokenLine(**config()) draws other initial states or steps otherwise",
    ),
]


@pytest.mark.parametrize("make, message", BROKEN, ids=[message[:40] for _, message in BROKEN])
def test_a_broken_rule_is_reported_naming_the_method(make, message):
    with pytest.raises(ContractError) as caught:
        check_problem(make())
    assert message in str(caught.value)


def test_a_problem_shows_its_class_and_config():
    assert Problem.__repr__(line(config=lambda self: {"size": 8, "spiders": 2})) == "BrokenLine(size=8, spiders=2)"


def test_every_failure_is_reported_at_once():
    broken = line(features=lambda self, x: torch.zeros(len(x)), config=lambda self: None)
    with pytest.raises(ContractError) as caught:
        check_problem(broken)
    assert len(caught.value.failures) == 2 and "features" in caught.value.failures[0]


def test_is_deterministic_builds_the_support_once():
    built = []

    def support(self):
        built.append(1)
        return Repair.disturbance_support(self)

    # Repair answers is_deterministic without the support; the default of Problem builds it once
    counted = type("Counted", (Repair,), {"disturbance_support": support, "is_deterministic": Problem.is_deterministic})
    problem = counted(sites=2, edges=[[0, 1]], robots=1, levels=2, deterioration=0.3)
    assert [problem.is_deterministic for _ in range(5)] == [False] * 5
    assert len(built) == 1
