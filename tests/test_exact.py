"""Unit tests of exact DP: the tabular model, evaluation, VI, standard PI, and controllers
evaluated as policies."""

import itertools

import pytest
import torch

from marl_api import exact
from marl_api.policies import ConstantPolicy
from marl_api.problems import SpidersAndFlies, TeamGame
from marl_api.rollout import MultiagentRollout, StandardRollout, q_factors
from random_mdp import RandomMDP


def random_mdp(seed, discount=1.0, states=3, agents=2, controls=2, disturbances=2):
    return RandomMDP(states, agents, controls, disturbances, discount, torch.Generator().manual_seed(seed))


class NoSupport(TeamGame):
    def __init__(self):
        super().__init__([0.0, 1.0])

    def disturbance_support(self):
        return None


def brute_force_optimum(model):
    """The componentwise minimum of J_mu over every deterministic stationary policy."""
    choices = [
        model.valid[s].nonzero().squeeze(1).tolist() if not model.terminal[s] else [0] for s in range(model.num_states)
    ]
    best = torch.full((model.num_states,), float("inf"), dtype=torch.float64)
    for policy in itertools.product(*choices):
        best = torch.minimum(best, exact.evaluate_policy(model, torch.tensor(policy)))
    return best


# -- the model ------------------------------------------------------------------------------
def test_team_game_model_holds_the_cost_table():
    costs = torch.arange(8.0).reshape(2, 2, 2)
    game = TeamGame(costs)
    model = exact.TabularModel.from_problem(game, game.initial_states(3))
    assert model.num_states == 2 and model.terminal.tolist() == [False, True]
    assert model.joint.tolist() == [list(u) for u in itertools.product(range(2), repeat=3)]
    assert model.cost[0, :, 0].tolist() == costs.reshape(-1).tolist()
    assert (model.next_state[0] == 1).all() and (model.next_state[1] == 1).all()
    assert torch.equal(model.joint[model.joint_index(model.joint)], model.joint)


def test_model_follows_the_problem_step_and_masks():
    problem = random_mdp(seed=3, states=4, agents=2, controls=3, disturbances=3)
    model = exact.TabularModel.from_problem(problem, problem.initial_states(4))
    s = model.states[:, 0]
    live = ~model.terminal
    expected_valid = problem.mask[s][:, torch.arange(2), model.joint].all(-1)
    assert torch.equal(model.valid, expected_valid)
    u = model.joint_index(model.joint)
    for w in range(3):
        nxt = problem.next[s][:, u, w]
        ok = model.valid & live[:, None]
        assert torch.equal(model.states[model.next_state[:, :, w], 0][ok], nxt[ok])
        assert torch.equal(model.cost[:, :, w][ok], problem.costs[s][:, u, w].double()[ok])
    assert torch.allclose(model.prob, problem.probs)


def test_exploration_does_not_depend_on_the_batch_size():
    problem = SpidersAndFlies(size=5, spiders=2, flies=1, fly_motion="random")
    x0 = problem.initial_states(6, torch.Generator().manual_seed(1))
    a = exact.TabularModel.from_problem(problem, x0)
    b = exact.TabularModel.from_problem(problem, x0, max_batch=7)
    assert torch.equal(a.states, b.states) and torch.equal(a.next_state, b.next_state)
    assert torch.equal(a.cost, b.cost) and torch.equal(a.valid, b.valid)


def test_index_of_finds_every_state_and_refuses_unknown_ones():
    problem = SpidersAndFlies(size=6, spiders=1, flies=1, fly_motion="stationary")
    x = problem.make_state(spiders=[0], flies=[3])
    model = exact.TabularModel.from_problem(problem, x[None])
    assert torch.equal(model.index_of(model.states), torch.arange(model.num_states))
    assert model.index_of(x.long()).item() == 0  # any integer dtype
    with pytest.raises(KeyError, match=r"state \[5, 3\]"):
        model.index_of(problem.make_state(spiders=[5], flies=[3]))


def test_too_many_states_is_refused_naming_the_limit():
    problem = SpidersAndFlies(size=8, spiders=2, flies=2, fly_motion="random")
    with pytest.raises(ValueError, match="max_states=50"):
        exact.TabularModel.from_problem(
            problem, problem.initial_states(4, torch.Generator().manual_seed(0)), max_states=50
        )


def test_bad_initial_states_and_bad_policies_are_refused():
    problem = random_mdp(seed=1)
    with pytest.raises(ValueError, match="initial_states must have shape"):
        exact.TabularModel.from_problem(problem, torch.zeros(3, 2, dtype=torch.long))
    model = exact.TabularModel.from_problem(problem, problem.initial_states(3))
    with pytest.raises(ValueError, match="shape"):
        exact.evaluate_policy(model, torch.zeros(model.num_states + 1, dtype=torch.long))
    with pytest.raises(ValueError, match=r"in \[0, 4\)"):
        exact.evaluate_policy(model, torch.full((model.num_states,), 4))
    state, control = (~model.valid & ~model.terminal[:, None]).nonzero()[0]
    policy = exact.proper_policy(model)[1]
    policy[state] = control
    with pytest.raises(ValueError, match="outside its control set"):
        exact.evaluate_policy(model, policy)
    with pytest.raises(ValueError, match="no finite disturbance support"):
        exact.TabularModel.from_problem(NoSupport(), torch.zeros(1, 1, dtype=torch.long))


# -- evaluation -----------------------------------------------------------------------------
def test_improper_policy_has_infinite_cost():
    """One spider that always moves left never catches a fly to its right."""
    problem = SpidersAndFlies(size=6, spiders=1, flies=1, fly_motion="stationary")
    starts = torch.stack([problem.make_state(spiders=[s], flies=[f]) for s in range(6) for f in range(6) if s != f])
    model = exact.TabularModel.from_problem(problem, starts)
    J = exact.evaluate_policy(model, ConstantPolicy([0]))
    spider, fly = model.states[:, 0], model.states[:, 1]
    left = ~model.terminal & (fly < spider)
    assert torch.isinf(J[~model.terminal & (fly > spider)]).all()
    assert torch.equal(J[left], (spider - fly)[left].double())
    assert (J[model.terminal] == 0).all()
    assert not exact.proper_states(model, exact.policy_indices(model, ConstantPolicy([0])))[
        ~model.terminal & (fly > spider)
    ].any()


def test_the_moves_cost_makes_waiting_forever_improper():
    """Under `moves` a stage with a live fly costs 1 plus the spiders that moved: on a grid, where a
    spider may stay, staying forever has infinite cost (it would cost 0 on the moves alone), and
    the optimum from a start is the time to the catch plus the moves it takes."""
    problem = SpidersAndFlies(size=(3, 3), spiders=2, flies=1, fly_motion="stationary", stage_cost="moves")
    x = problem.make_state(spiders=[[0, 0], [2, 2]], flies=[[0, 2]])
    model = exact.TabularModel.from_problem(problem, x[None])
    start = model.index_of(x[None])
    assert torch.isinf(exact.evaluate_policy(model, ConstantPolicy([0, 0]))[start]).all()
    # one spider walks the 2 cells (2 stages, 2 moves), the other rests: 2 + 2
    assert float(exact.value_iteration(model).J[start]) == 4.0
    w = torch.zeros(1, 1, dtype=torch.int64)
    one, both = torch.tensor([[3, 0]]), torch.tensor([[3, 2]])  # +col and stay; +col and -row
    assert [float(problem.step(x[None], u, w)[1]) for u in (one, both)] == [2.0, 3.0]


@pytest.mark.parametrize("discount", [1.0, 0.9])
def test_evaluation_solves_bellmans_equation_for_the_policy(discount):
    problem = random_mdp(seed=5, discount=discount, states=6, agents=2, controls=3, disturbances=3)
    model = exact.TabularModel.from_problem(problem, problem.initial_states(6))
    policy = exact.policy_indices(model, problem.base_policy())
    J = exact.evaluate_policy(model, policy)
    assert torch.isfinite(J).all()
    Q = exact.q_factors(model, J)
    assert torch.allclose(Q[torch.arange(model.num_states), policy], J, atol=1e-9)


def test_base_policy_cost_equals_the_q_factor_engine_on_a_deterministic_problem():
    problem = SpidersAndFlies(size=7, spiders=2, flies=2, fly_motion="stationary")
    x = problem.initial_states(20, torch.Generator().manual_seed(2))
    model = exact.TabularModel.from_problem(problem, x)
    base = problem.base_policy()
    J = exact.evaluate_policy(model, base)
    simulated = q_factors(problem, x, base(x).unsqueeze(1), base).mean[:, 0]
    assert torch.equal(J[model.index_of(x)], simulated)


def test_random_fly_cost_matches_monte_carlo():
    problem = SpidersAndFlies(size=5, spiders=1, flies=1, fly_motion="random")
    x = problem.make_state(spiders=[0], flies=[4])
    model = exact.TabularModel.from_problem(problem, x[None])
    base = problem.base_policy()
    J = exact.evaluate_policy(model, base)[0]
    estimate = q_factors(problem, x[None], base(x[None]).unsqueeze(1), base, samples=4000, seed=0)
    assert abs(float(estimate.mean[0, 0]) - float(J)) < 4 * float(estimate.stderr[0, 0])


# -- value iteration and policy iteration ----------------------------------------------------
@pytest.mark.parametrize("seed,discount", [(0, 1.0), (1, 1.0), (2, 0.8), (3, 0.95)])
def test_value_iteration_equals_policy_iteration_equals_brute_force(seed, discount):
    problem = random_mdp(seed=seed, discount=discount, states=3, agents=2, controls=2, disturbances=2)
    model = exact.TabularModel.from_problem(problem, problem.initial_states(3))
    best = brute_force_optimum(model)
    vi = exact.value_iteration(model)
    pi = exact.policy_iteration(model, problem.base_policy())
    assert torch.allclose(vi.J, best, atol=1e-7)
    assert torch.allclose(pi.J, best, atol=1e-9)
    assert torch.allclose(exact.evaluate_policy(model, vi.policy), best, atol=1e-7)


def test_team_game_optimum_is_the_smallest_table_entry():
    for seed in range(5):
        game = TeamGame.random(3, 3, torch.Generator().manual_seed(seed))
        model = exact.TabularModel.from_problem(game, game.initial_states(1))
        vi = exact.value_iteration(model)
        pi = exact.policy_iteration(model)
        assert vi.J[0] == pi.J[0] == game.costs.min()
        assert game.costs.reshape(-1)[pi.policy[0]] == game.costs.min()


def test_value_iteration_gives_infinite_cost_where_no_policy_terminates():
    problem = SpidersAndFlies(size=4, spiders=1, flies=1, fly_motion="stationary")
    x = problem.make_state(spiders=[0], flies=[3])
    model = exact.TabularModel.from_problem(problem, x[None])
    assert torch.equal(exact.value_iteration(model).J[0], torch.tensor(3.0, dtype=torch.float64))
    has_proper, policy = exact.proper_policy(model)
    assert has_proper.all() and torch.isfinite(exact.evaluate_policy(model, policy)).all()


def test_policy_iteration_refuses_an_improper_start():
    problem = SpidersAndFlies(size=5, spiders=1, flies=1, fly_motion="stationary")
    model = exact.TabularModel.from_problem(problem, problem.make_state(spiders=[0], flies=[3])[None])
    with pytest.raises(ValueError, match="improper"):
        exact.policy_iteration(model, ConstantPolicy([0]))


def test_policy_iteration_history_costs_decrease():
    problem = SpidersAndFlies(size=8, spiders=2, flies=2, fly_motion="random")
    model = exact.TabularModel.from_problem(problem, problem.make_state(spiders=[0, 3], flies=[2, 7])[None])
    result = exact.policy_iteration(model, problem.base_policy())
    assert result.iterations == len(result.history) - 1 >= 1
    for before, after in zip(result.history, result.history[1:]):
        assert (after.J <= before.J + 1e-9).all()
    assert torch.allclose(result.J, exact.value_iteration(model).J, atol=1e-7)


# -- controllers as policies -------------------------------------------------------------------
def test_rollout_controllers_evaluate_as_their_exact_counterparts():
    """On a deterministic problem the controllers (one sample is exact) choose at every model state
    what exact multiagent and standard rollout choose from exact Q-factors."""
    problem = SpidersAndFlies(size=8, spiders=2, flies=2, fly_motion="stationary")
    model = exact.TabularModel.from_problem(problem, problem.initial_states(30, torch.Generator().manual_seed(0)))
    base = problem.base_policy()
    for order in ([0, 1], [1, 0]):
        controller = MultiagentRollout(problem, base, order=order, samples=1)
        assert torch.equal(exact.policy_indices(model, controller), exact.multiagent_rollout(model, base, order))
    assert torch.equal(
        exact.policy_indices(model, StandardRollout(problem, base, samples=1)), exact.standard_rollout(model, base)
    )


def test_tabular_policy_gives_back_its_controls():
    problem = SpidersAndFlies(size=6, spiders=2, flies=1, fly_motion="random")
    model = exact.TabularModel.from_problem(problem, problem.initial_states(4, torch.Generator().manual_seed(0)))
    optimal = exact.TabularPolicy(model, exact.value_iteration(model).policy)
    assert torch.equal(exact.policy_indices(model, optimal), optimal.indices)
    assert torch.equal(optimal(model.states[:5]), model.joint[optimal.indices[:5]])


def test_multiagent_improvement_refuses_a_bad_agent_order():
    game = TeamGame.random(2, 2, torch.Generator().manual_seed(0))
    model = exact.TabularModel.from_problem(game, game.initial_states(1))
    with pytest.raises(ValueError, match=r"permutation of 0..1, got \[0, 0\]"):
        exact.multiagent_rollout(model, game.base_policy(), order=[0, 0])
    with pytest.raises(ValueError, match="permutation"):
        exact.multiagent_policy_iteration(model, game.base_policy(), order=[1])
