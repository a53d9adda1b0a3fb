"""The batched pursuit model on its own: the order of events within a step,
captures, the reward, termination, the initial law, the base policies. Its equality with
PettingZoo step for step is in tests/test_pursuit_pettingzoo.py."""

import pytest
import torch

from marl_api.problems.registry import build_problem
from marl_api.evaluation import evaluate, interval95
from marl_api.policies.random import RandomControls
from marl_api.problems import Pursuit
from marl_api.problems.pursuit import rectangle_map
from marl_api.rollout import MultiagentRollout

LEFT, RIGHT, UP, DOWN, STAY = range(5)  # PettingZoo's actions: x-1, x+1, y+1, y-1, stay
NO_DRAWS = torch.full((1,), STAY)


def open_grid(**kw):
    kw = {"x_size": 8, "y_size": 8, "n_evaders": 1, "n_pursuers": 4, "obstacles": [], **kw}
    return Pursuit(**kw)


def test_default_map_is_pettingzoos_central_rectangle():
    p = Pursuit()
    assert p.obstacles == rectangle_map(16, 16)
    assert {x for x, _ in p.obstacles} == set(range(5, 12)) and {y for _, y in p.obstacles} == set(range(4, 13))
    assert (p.state_shape, p.num_agents, p.num_controls, p.disturbance_shape) == ((39,), 8, 5, (30,))


def test_moves_are_clipped_at_borders_and_blocked_by_obstacles():
    p = open_grid(n_pursuers=4, obstacles=[[3, 3]])
    x = p.make_state([[0, 0], [7, 7], [2, 3], [5, 5]], [[6, 1]])
    y, _ = p.step(x, torch.tensor([LEFT, UP, RIGHT, DOWN]), torch.tensor([STAY]))
    assert p.positions(y)[0].tolist() == [[0, 0], [7, 7], [2, 3], [5, 4]]


def test_a_surrounded_evader_is_caught_before_it_moves_and_the_surrounders_are_paid():
    p = open_grid()
    x = p.make_state([[2, 3], [4, 3], [3, 2], [3, 5]], [[3, 3]])
    y, cost = p.step(x, torch.tensor([STAY, STAY, STAY, DOWN]), torch.tensor([RIGHT]))
    assert y[4] == -1 and p.is_terminal(y)
    # each pursuer's sub-step reward counts the evader next to it; pursuer 3 is next to it after its move
    tags = 3 * 4 + 1  # pursuers 0-2 tag in all 4 sub-steps; pursuer 3 only in the last one
    assert cost.item() == pytest.approx(-(0.01 * tags / 16 + 5.0 * 4 / 4 - 0.1), abs=1e-12)


def test_a_border_evader_needs_three_and_a_corner_evader_two_and_one_pursuer_counts_once():
    p = open_grid(n_evaders=2, n_pursuers=4)
    # the evaders at (0, 0) and (0, 2) share the surround cell (0, 1)
    x = p.make_state([[0, 1], [1, 0], [1, 2], [0, 3]], [[0, 0], [0, 2]])
    y, cost = p.step(x, torch.full((4,), STAY), torch.full((2,), STAY))
    assert y[4:6].tolist() == [-1, -1]
    assert p.need[0].item() == 2 and p.need[2].item() == 3
    caught_reward = 5.0 * 4 / 4  # four pursuers credited, pursuer 0 once for two evaders
    assert -cost.item() == pytest.approx(0.01 * _tags(p, x) / 16 + caught_reward - 0.1, abs=1e-12)


def _tags(p, x):
    """sum_j 4 * tag(p_j) for pursuers that stay put (every sub-step sees the same positions)."""
    pursuers, evaders = x[: p.n_pursuers].long(), x[p.n_pursuers : -1].long()
    return sum(4 * sum(int((evaders == c).sum()) for c in p.tag_cells[q].tolist()) for q in pursuers)


def test_tag_cells_are_clipped_so_a_corner_counts_its_own_cell_twice():
    p = open_grid()
    assert sorted(p.tag_cells[0].tolist()) == [0, 0, 1, 8]


def test_without_surround_n_catch_pursuers_on_the_cell_catch_and_surround_is_ignored():
    p = open_grid(surround=False, n_catch=2, n_evaders=2)
    x = p.make_state([[2, 2], [3, 3], [5, 5], [4, 4]], [[2, 3], [4, 4]])
    y, cost = p.step(x, torch.tensor([UP, LEFT, STAY, STAY]), torch.tensor([STAY, STAY]))
    assert y[4].item() == -1 and y[5].item() == 4 * 8 + 4  # one pursuer on (4, 4) is not enough
    assert p.is_terminal(y).item() is False


def test_survivors_use_the_draws_in_order_whatever_was_caught():
    p = open_grid(n_evaders=3, n_pursuers=2, obstacles=[], surround=False, n_catch=1)
    x = p.make_state([[0, 0], [7, 7]], [[4, 4], [0, 0], [2, 2]])
    y, _ = p.step(x, torch.tensor([STAY, STAY]), torch.tensor([RIGHT, UP, LEFT]))
    # evader 1 is caught; evaders 0 and 2 take draws 0 and 1
    assert p.positions(y)[1].tolist() == [[5, 4], [-1, -1], [2, 3]]


def test_frozen_evaders_stay_and_the_problem_is_deterministic():
    p = open_grid(freeze_evaders=True, n_evaders=2)
    assert p.is_deterministic and p.disturbance_support()[0].shape == (1, 2)
    x = p.make_state([[0, 0]] * 4, [[5, 5], [6, 6]])
    y, _ = p.step(x, torch.full((4,), RIGHT), torch.tensor([RIGHT, UP]))
    assert y[4:6].tolist() == x[4:6].tolist()


def test_max_cycles_truncates_and_terminal_states_are_absorbing_and_cost_free():
    p = open_grid(max_cycles=3)
    x = p.make_state([[0, 0]] * 4, [[5, 5]], frames=2)
    y, cost = p.step(x, torch.full((4,), RIGHT), NO_DRAWS)
    assert y[-1].item() == 3 and p.is_terminal(y) and cost.item() != 0
    z, cost = p.step(y, torch.full((4,), RIGHT), NO_DRAWS)
    assert torch.equal(z, y) and cost.item() == 0


def test_step_is_batched_over_any_batch_shape():
    p = Pursuit()
    g = torch.Generator().manual_seed(0)
    x = p.initial_states(6, g).reshape(2, 3, -1)
    u = torch.randint(5, (2, 3, 8), generator=g)
    w = p.sample_disturbance((2, 3), g)
    y, cost = p.step(x, u, w)
    flat, flat_cost = p.step(x.reshape(6, -1), u.reshape(6, 8), w.reshape(6, 30))
    assert torch.equal(y.reshape(6, -1), flat) and torch.equal(cost.reshape(6), flat_cost)
    assert p.features(x).shape == (2, 3, p.num_features)


def test_initial_states_follow_pettingzoos_placement_rules():
    p = Pursuit(constraint_window=0.5, n_evaders=10, obstacles=[[8, 8], [9, 9]])
    x = p.initial_states(200, torch.Generator().manual_seed(0))
    pursuers, evaders = p.positions(x)
    for group in (pursuers, evaders):
        gap = (group.unsqueeze(-2) - group.unsqueeze(-3)).abs().sum(-1)
        assert (gap + 99 * torch.eye(group.shape[-2], dtype=torch.long) >= 2).all()  # not on or next to another
        assert not p.wall[group[..., 0], group[..., 1]].any()
        span = group.amax(-2) - group.amin(-2)
        assert (span < 9).all()  # inside a window of int(16 * 0.5) + 1 cells at most
    assert (x[:, -1] == 0).all()


def test_an_impossible_placement_is_refused_instead_of_searching_forever():
    with pytest.raises(ValueError, match="no free cell"):
        Pursuit(x_size=4, y_size=4, n_evaders=5, obstacles=[]).initial_states(3)


@pytest.mark.parametrize(
    "kw, key",
    [
        ({"x_size": 0}, "x_size"),
        ({"n_catch": 0}, "n_catch"),
        ({"surround": 1}, "surround"),
        ({"obstacles": [[16, 0]]}, "obstacles"),
        ({"constraint_window": 0.0}, "constraint_window"),
        ({"base": "best"}, "base"),
        ({"tag_reward": "a"}, "tag_reward"),
        ({"x_size": 100, "y_size": 100}, "cells"),
    ],
)
def test_bad_arguments_are_refused_naming_them(kw, key):
    with pytest.raises(ValueError, match=key):
        Pursuit(**kw)


def test_config_rebuilds_the_problem():
    p = Pursuit(x_size=9, y_size=7, obstacles=[[1, 1]], base="surround")
    assert build_problem(p.config()).config() == p.config()


# -- base policies ----------------------------------------------------------------------------------
def test_greedy_goes_around_the_obstacle_along_a_shortest_path():
    p = Pursuit(n_pursuers=1, n_evaders=1)
    x = p.make_state([[4, 8]], [[12, 8]])
    assert p.base_policy()(x).tolist() == [UP]  # around either end of the wall: 18 moves; the lower action wins
    assert p.paths[0][4 * 16 + 8, 12 * 16 + 8].item() == 18


def test_surround_policy_catches_a_frozen_evader_that_greedy_never_catches():
    p = open_grid(freeze_evaders=True, max_cycles=30)
    x = p.make_state([[0, 0], [7, 7], [0, 7], [7, 0]], [[3, 4]])
    for base, caught in (("greedy", False), ("surround", True)):
        policy = build_problem({**p.config(), "base": base}).base_policy()
        y = x
        while not p.is_terminal(y):
            y, _ = p.step(y, policy(y), NO_DRAWS)
        assert (y[4].item() == -1) is caught


def test_multiagent_rollout_improves_the_greedy_base_on_the_model():
    p = open_grid(n_evaders=2, n_pursuers=4, max_cycles=25, base="greedy")
    x = p.initial_states(16, torch.Generator().manual_seed(3))
    base = p.base_policy()
    report = evaluate(
        p, {"base": base, "multiagent": MultiagentRollout(p, base, samples=2, truncation=4)}, x, max_steps=25
    )
    assert report["multiagent"].paired_diff.ci95[1] < 0


def caught_and_reward(p, policy, x, generator):
    """Evaders caught and reward of whole episodes from `x`, the evaders' moves drawn from `generator`."""
    reward = torch.zeros(len(x), dtype=torch.float64)
    while not bool(p.is_terminal(x).all()):
        x, cost = p.step(x, policy(x), torch.randint(5, (len(x), p.n_evaders), generator=generator))
        reward -= cost
    return (x[:, p.n_pursuers : -1] < 0).sum(1).double(), reward


def test_the_default_surround_base_catches_more_and_earns_more_than_random():
    """PettingZoo's default parameters, 32 paired whole episodes: the greedy policy that heads for
    distinct cells next to evaders (the default base) against uniform random actions."""
    p = Pursuit()
    x = p.initial_states(32, torch.Generator().manual_seed(0))
    base = caught_and_reward(p, p.base_policy(), x, torch.Generator().manual_seed(1))
    random = caught_and_reward(p, RandomControls(p, seed=2), x, torch.Generator().manual_seed(1))
    for b, r in zip(base, random):
        assert interval95(b - r)[0] > 0


def test_multiagent_rollout_improves_the_default_surround_base_on_the_model():
    """PettingZoo's default parameters, 8 paired episodes cut at 40 stages."""
    p = Pursuit()
    x = p.initial_states(8, torch.Generator().manual_seed(0))
    base = p.base_policy()
    report = evaluate(
        p, {"base": base, "multiagent": MultiagentRollout(p, base, samples=2, truncation=5)}, x, max_steps=40
    )
    assert report["multiagent"].paired_diff.ci95[1] < 0
