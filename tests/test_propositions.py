"""Propositions 1 and 2 as property tests against exact DP, on random team games, random
multi-stage multiagent MDPs (stochastic, state-dependent control sets, alpha = 1 or < 1), small
spiders-and-flies lines (stationary or random flies) and small repair graphs.

Proposition 1 (cost improvement): the multiagent rollout policy never costs more than its base
policy, at any state. On deterministic problems the `MultiagentRollout` controller itself is
evaluated (one sample is exact), with any agent order, the optimized order (Section II-E) and two
passes (Section IV-B); on stochastic problems the multiagent rollout policy is computed from exact
Q-factors (`exact.multiagent_rollout`, the expectation over the disturbance support instead of
Monte Carlo). Proposition 2: the costs of multiagent PI never increase, and it stops at an
agent-by-agent optimal policy; standard PI and PI on the reformulated problem stop at an optimal one.
"""

import pytest
import torch
from hypothesis import event, given, settings
from hypothesis import strategies as st

from marl_api import exact
from marl_api.problems import Repair, SpidersAndFlies, TeamGame
from marl_api.rollout import MultiagentRollout
from random_mdp import RandomMDP

PROPERTY = settings(max_examples=40, derandomize=True, deadline=None)
TOLERANCE = 1e-9

seeds = st.integers(0, 2**31 - 1)


@st.composite
def team_games(draw):
    game = TeamGame.random(draw(st.integers(1, 4)), draw(st.integers(1, 3)), torch.Generator().manual_seed(draw(seeds)))
    return game, game.initial_states(1)


@st.composite
def random_mdps(draw):
    problem = RandomMDP(
        states=draw(st.integers(1, 8)),
        agents=draw(st.integers(1, 3)),
        controls=draw(st.integers(1, 3)),
        disturbances=draw(st.integers(1, 3)),
        discount=draw(st.sampled_from([1.0, 0.9])),
        generator=torch.Generator().manual_seed(draw(seeds)),
    )
    return problem, problem.initial_states(1)


@st.composite
def spider_lines(draw, fly_motion=st.sampled_from(["stationary", "random"])):
    size = draw(st.integers(4, 7))
    spiders, flies = draw(st.integers(1, 2)), draw(st.integers(1, 2))
    problem = SpidersAndFlies(size=size, spiders=spiders, flies=flies, fly_motion=draw(fly_motion))
    return problem, problem.initial_states(8, torch.Generator().manual_seed(draw(seeds)))


@st.composite
def repairs(draw):
    problem = Repair(
        layout=draw(st.sampled_from([(1, 3), (2, 2), (1, 4)])),
        robots=draw(st.integers(1, 2)),
        levels=draw(st.integers(1, 2)),
        deterioration=draw(st.sampled_from([0.2, 0.5, 0.9])),
        discount=draw(st.sampled_from([0.8, 0.95])),
    )
    return problem, problem.initial_states(3, torch.Generator().manual_seed(draw(seeds)))


FAMILIES = {
    "team_game": team_games(),
    "random_mdp": random_mdps(),
    "spiders_flies": spider_lines(),
    "repair": repairs(),
}
DETERMINISTIC = {"team_game": team_games(), "spiders_flies": spider_lines(fly_motion=st.just("stationary"))}


@pytest.mark.quick
# -- Proposition 1 ------------------------------------------------------------------------------
@pytest.mark.parametrize("family", FAMILIES)
@PROPERTY
@given(data=st.data())
def test_proposition1_exact_multiagent_rollout_never_costs_more_than_its_base(family, data):
    problem, starts = data.draw(FAMILIES[family])
    rng = data.draw(st.randoms(use_true_random=False))
    model = exact.TabularModel.from_problem(problem, starts)
    base = problem.base_policy()
    J_base = exact.evaluate_policy(model, base)
    order = rng.sample(range(problem.num_agents), problem.num_agents)
    J_rollout = exact.evaluate_policy(model, exact.multiagent_rollout(model, base, order))
    event(f"{type(problem).__name__}: rollout improves {(J_rollout < J_base - TOLERANCE).any().item()}")
    assert (J_rollout <= J_base + TOLERANCE * (1 + J_base.abs())).all()


@pytest.mark.parametrize("family", DETERMINISTIC)
@PROPERTY
@given(data=st.data())
def test_proposition1_multiagent_rollout_controllers_never_cost_more_than_their_base(family, data):
    problem, starts = data.draw(DETERMINISTIC[family])
    rng = data.draw(st.randoms(use_true_random=False))
    model = exact.TabularModel.from_problem(problem, starts)
    base = problem.base_policy()
    J_base = exact.evaluate_policy(model, base)
    order = rng.sample(range(problem.num_agents), problem.num_agents)
    for settings_ in ({"order": order}, {"order": "optimized"}, {"order": order, "passes": 2}):
        controller = MultiagentRollout(problem, base, samples=1, **settings_)
        assert (exact.evaluate_policy(model, controller) <= J_base).all(), settings_


# -- Proposition 2 ------------------------------------------------------------------------------
@pytest.mark.parametrize("family", FAMILIES)
@PROPERTY
@given(data=st.data())
def test_proposition2_multiagent_pi_improves_and_stops_agent_by_agent_optimal(family, data):
    problem, starts = data.draw(FAMILIES[family])
    rng = data.draw(st.randoms(use_true_random=False))
    model = exact.TabularModel.from_problem(problem, starts)
    order = rng.sample(range(problem.num_agents), problem.num_agents)
    result = exact.multiagent_policy_iteration(model, problem.base_policy(), order=order)
    event(f"{type(problem).__name__}: {result.iterations} improvements")
    for before, after in zip(result.history, result.history[1:]):
        assert (after.J <= before.J + TOLERANCE * (1 + before.J.abs())).all()
        assert (after.J < before.J - TOLERANCE * (1 + before.J.abs())).any()  # a change is a strict improvement
    assert exact.is_agent_by_agent_optimal(model, result.policy)
    optimal = exact.value_iteration(model).J
    assert (result.J >= optimal - 1e-7 * (1 + optimal.abs())).all()


@pytest.mark.parametrize("family", FAMILIES)
@PROPERTY
@given(data=st.data())
def test_standard_and_reformulated_pi_reach_the_optimum(family, data):
    problem, starts = data.draw(FAMILIES[family])
    model = exact.TabularModel.from_problem(problem, starts)
    optimal = exact.value_iteration(model).J
    for result in (
        exact.policy_iteration(model, problem.base_policy()),
        exact.reformulated_policy_iteration(model, problem.base_policy()),
    ):
        assert torch.allclose(result.J, optimal, rtol=1e-7, atol=1e-7)
