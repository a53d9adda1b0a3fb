"""The paper's Examples 2-7 and Section IV-E's PI, with exact DP as the oracle.

Example 2 is exhaustive on a line of 12 cells: every placement of the two spiders (any cells,
possibly the same) and of the two flies (distinct cells, not under a spider). The controllers are
applied to every state of the tabular model in one batch and evaluated exactly; the problem is
deterministic, so one sample makes their Q-factors exact.
"""

import itertools

import pytest
import torch

from marl_api import exact
from marl_api.policies import ConstantPolicy
from marl_api.problems import SpidersAndFlies, TeamGame
from marl_api.rollout import AutonomousRollout, MultiagentRollout, StandardRollout

SIZE = 12


@pytest.fixture(scope="module")
def line():
    """Example 2's problem, its tabular model from every placement, and the exact costs there."""
    problem = SpidersAndFlies(size=SIZE, spiders=2, flies=2, fly_motion="stationary")
    placements = [
        [s1, s2, f1, f2]
        for s1, s2, f1, f2 in itertools.product(range(SIZE), repeat=4)
        if f1 != f2 and f1 not in (s1, s2) and f2 not in (s1, s2)
    ]  # a line's cells are its positions
    starts = torch.tensor(placements, dtype=problem.state_dtype)
    model = exact.TabularModel.from_problem(problem, starts)
    base = problem.base_policy()
    at = model.index_of(starts)

    def cost(policy):
        return exact.evaluate_policy(model, policy)[at]

    s1, s2, f1, f2 = starts.long().unbind(1)
    return {
        "problem": problem,
        "model": model,
        "base": base,
        "starts": starts,
        "cost": cost,
        "s1": s1,
        "s2": s2,
        "f1": f1,
        "f2": f2,
        "fig5": (f1 < s1) & (s1 <= s2) & (s2 < f2),
        "optimal": exact.value_iteration(model).J[at],
        "base_cost": cost(base),
        "multiagent": cost(MultiagentRollout(problem, base, samples=1)),
    }


# -- Example 2 ----------------------------------------------------------------------------------
def test_example2_rollouts_are_optimal_on_fig5_configurations(line):
    fig5, optimal = line["fig5"], line["optimal"]
    assert fig5.sum() == 715
    standard = line["cost"](StandardRollout(line["problem"], line["base"], samples=1))
    assert torch.equal(line["multiagent"][fig5], optimal[fig5])
    assert torch.equal(standard[fig5], optimal[fig5])
    worse = line["base_cost"][fig5] > optimal[fig5]
    assert worse.sum() > fig5.sum() / 2  # the base policy is strictly worse on many of them
    # the optimal cost there: spider 1 takes fly 1, spider 2 takes fly 2
    reach = torch.maximum(line["s1"] - line["f1"], line["f2"] - line["s2"])
    assert torch.equal(optimal[fig5], reach[fig5].double())


def test_example2_multiagent_rollout_never_worse_than_base_on_any_placement(line):
    multiagent, base, optimal = line["multiagent"], line["base_cost"], line["optimal"]
    assert torch.isfinite(base).all()
    assert (multiagent <= base).all()
    assert (multiagent < base).any()
    assert (multiagent > optimal).any()  # not always optimal outside Fig. 5's configuration


def test_example2_instance_where_rollout_is_not_optimal(line):
    problem, model = line["problem"], line["model"]
    x = problem.make_state(spiders=[0, 3], flies=[2, 7])
    i = model.index_of(x)
    assert exact.value_iteration(model).J[i] == 4
    assert exact.evaluate_policy(model, line["base"])[i] == 6
    assert exact.evaluate_policy(model, MultiagentRollout(problem, line["base"], samples=1))[i] == 6
    assert exact.evaluate_policy(model, StandardRollout(problem, line["base"], samples=1))[i] == 6


# -- Example 3 ----------------------------------------------------------------------------------
def test_example3_autonomous_rollout_with_base_signaling_deteriorates():
    game = TeamGame([[1.0, 0.0], [0.0, 2.0]], base=[0, 0])
    model = exact.TabularModel.from_problem(game, game.initial_states(1))
    base = game.base_policy()
    x = game.initial_states(1)
    autonomous = AutonomousRollout(game, base, signaling_policy=base, samples=1)
    multiagent = MultiagentRollout(game, base, samples=1)
    assert autonomous(x).tolist() == [[1, 1]]
    assert multiagent(x).tolist() == [[1, 0]]
    assert exact.evaluate_policy(model, autonomous)[0] == 2
    assert exact.evaluate_policy(model, base)[0] == 1
    assert exact.evaluate_policy(model, multiagent)[0] == 0


def test_example3_the_agents_after_l_are_assumed_at_their_fallback_controls():
    """A signaling policy that is optimal, (0, 1), but not the rollout's (1, 0). Under the paper's
    tie rule (`fallback="base"`) agent 1 assumes agent 2 at its base control 0 and moves to 1,
    while agent 2 assumes agent 1 at its signal 0 and moves to 1 too: both 1, cost 2. With
    `fallback="signal"` an agent keeps its signaling control unless another is clearly better,
    and the agents after it are assumed to keep theirs: agent 1 sees agent 2 at 1 and stays at 0,
    the signal's optimal joint control, cost 0."""
    game = TeamGame([[1.0, 0.0], [0.0, 2.0]], base=[0, 0])
    model = exact.TabularModel.from_problem(game, game.initial_states(1))
    base, x = game.base_policy(), game.initial_states(1)
    signal = ConstantPolicy([0, 1])
    tie_rule = AutonomousRollout(game, base, signaling_policy=signal, samples=1, fallback="base")
    keeps_signal = AutonomousRollout(game, base, signaling_policy=signal, samples=1, fallback="signal")
    assert tie_rule(x).tolist() == [[1, 1]] and exact.evaluate_policy(model, tie_rule)[0] == 2
    assert keeps_signal(x).tolist() == [[0, 1]] and exact.evaluate_policy(model, keeps_signal)[0] == 0
    assert [int(keeps_signal.agent_decide(x, agent, 0)[0]) for agent in range(2)] == [0, 1]


# -- Example 4 ----------------------------------------------------------------------------------
def test_example4_same_cell_spiders_with_base_signaling_never_catch_the_flies(line):
    problem, base = line["problem"], line["base"]
    together = line["fig5"] & (line["s1"] == line["s2"])
    flies_adjacent = (line["f1"] == line["s1"] - 1) & (line["f2"] == line["s1"] + 1)
    autonomous = line["cost"](AutonomousRollout(problem, base, signaling_policy=base, samples=1))
    assert torch.isinf(autonomous[together & ~flies_adjacent]).all()
    assert torch.isfinite(autonomous[together & flies_adjacent]).all()
    assert torch.equal(line["multiagent"][together], line["optimal"][together])
    # the trajectories: the spiders move in unison and no fly is ever caught
    x = line["starts"][together & ~flies_adjacent]
    controller = AutonomousRollout(problem, base, signaling_policy=base, samples=1)
    for _ in range(2 * SIZE):
        x, _ = problem.step(x, controller(x), torch.zeros(len(x), 2, dtype=torch.long))
        assert torch.equal(x[:, 0], x[:, 1])
        assert (x[:, 2:] >= 0).all()


# -- Examples 5 and 6 -------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def example5():
    game = TeamGame([[1.0, 2.0], [2.0, 0.0]], base=[0, 0])
    model = exact.TabularModel.from_problem(game, game.initial_states(1))

    def policy(u1, u2):  # the constant policy (u1, u2), as joint-control indices
        return torch.tensor([model.joint_index(torch.tensor([u1, u2])), 0])

    return model, policy


def test_example5_agent_by_agent_optimal_is_not_optimal(example5):
    model, policy = example5
    optimum = exact.value_iteration(model)
    assert model.joint[optimum.policy[0]].tolist() == [1, 1] and optimum.J[0] == 0
    assert exact.is_agent_by_agent_optimal(model, policy(1, 1))
    assert exact.is_agent_by_agent_optimal(model, policy(0, 0))
    assert exact.evaluate_policy(model, policy(0, 0))[0] == 1
    assert not exact.is_agent_by_agent_optimal(model, policy(1, 0))
    for order in ([0, 1], [1, 0]):
        result = exact.multiagent_policy_iteration(model, policy(0, 0), order=order)
        assert result.iterations == 0 and torch.equal(result.policy, policy(0, 0))


def test_example6_final_policy_depends_on_the_agent_order(example5):
    model, policy = example5
    agent1_first = exact.multiagent_policy_iteration(model, policy(1, 0), order=[0, 1])
    agent2_first = exact.multiagent_policy_iteration(model, policy(1, 0), order=[1, 0])
    assert model.joint[agent1_first.policy[0]].tolist() == [0, 0] and agent1_first.J[0] == 1
    assert model.joint[agent2_first.policy[0]].tolist() == [1, 1] and agent2_first.J[0] == 0


def test_section_IV_E_reformulated_pi_reaches_the_optimum_in_two_iterations(example5):
    model, policy = example5
    result = exact.reformulated_policy_iteration(model, policy(0, 0))
    assert result.iterations == 2
    assert [model.joint[h.policy[0]].tolist() for h in result.history] == [[0, 0], [0, 0], [1, 1]]
    assert result.J[0] == 0
    # mu_1 = 1 and mu_2(x, u1) = u1: agent 2 copies agent 1
    assert result.components[0][0].tolist() == [1] and result.components[1][0].tolist() == [0, 1]


# -- Example 7 ----------------------------------------------------------------------------------
def test_example7_autonomous_rollout_with_arbitrary_signaling(line):
    problem, model, base, optimal = line["problem"], line["model"], line["base"], line["optimal"]
    fig5, gap = line["fig5"], line["s2"] - line["s1"]
    apart, adjacent = fig5 & (gap >= 2), fig5 & (gap == 1)
    generator = torch.Generator().manual_seed(7)
    adjacent_missed = 0
    for _ in range(5):  # random signaling policies: an arbitrary joint control at every state
        signaling = exact.TabularPolicy(
            model, torch.randint(len(model.joint), (model.num_states,), generator=generator)
        )
        cost = line["cost"](AutonomousRollout(problem, base, signaling_policy=signaling, samples=1))
        assert torch.equal(cost[apart], optimal[apart])
        adjacent_missed += int((cost[adjacent] > optimal[adjacent]).sum())
    assert adjacent_missed > 0  # adjacent spiders are not protected from a bad signaling policy
    with_base = line["cost"](AutonomousRollout(problem, base, signaling_policy=base, samples=1))
    different_cells = fig5 & (gap >= 1)
    assert torch.equal(with_base[different_cells], optimal[different_cells])
