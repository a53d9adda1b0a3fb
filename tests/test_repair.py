"""The repair problem (reference [64] of the paper, fully observed): dynamics, control sets, cost,
disturbance support, the nearest-damage base policy, and rollout on it with truncation."""

import pytest
import torch

from marl_api.problems import Repair
from marl_api.rollout import MultiagentRollout, StandardRollout

STAY, PLUS_ROW, MINUS_ROW, PLUS_COL, MINUS_COL = range(5)


def path(sites=5, **kw):
    """A path graph 0 - 1 - ... - (sites - 1): control 1 goes to the lower neighbour, 2 to the
    higher one (at the ends, control 1 to the only neighbour)."""
    return Repair(sites=sites, edges=[[i, i + 1] for i in range(sites - 1)], **kw)


def grid_2x3(**kw):
    """Sites  0 1 2 / 3 4 5."""
    return Repair(layout=(2, 3), **kw)


# -- control sets -----------------------------------------------------------------------------
def test_grid_masks_remove_moves_off_the_grid_at_corners_and_edges():
    p = grid_2x3(robots=3)
    x = p.make_state(robots=[0, 1, 5], damage=[0] * 6)
    mask = p.control_mask(x)
    assert mask.shape == (3, 5)
    assert mask[0].tolist() == [True, True, False, True, False]  # corner (0, 0): stay, +row, +col
    assert mask[1].tolist() == [True, True, False, True, True]  # top edge (0, 1): no -row
    assert mask[2].tolist() == [True, False, True, False, True]  # corner (1, 2): stay, -row, -col


def test_grid_moves_go_to_the_neighbouring_site():
    p = grid_2x3(robots=4, deterioration=0.0)
    x = p.make_state(robots=[4, 4, 4, 0], damage=[0] * 6)
    u = torch.tensor([MINUS_ROW, PLUS_COL, MINUS_COL, PLUS_ROW])
    y, _ = p.step(x, u, torch.zeros(6, dtype=torch.long))
    assert y[:4].tolist() == [1, 5, 3, 3]


def test_a_control_outside_the_mask_leaves_the_robot_in_place():
    p = grid_2x3(robots=2, deterioration=0.0)
    x = p.make_state(robots=[0, 5], damage=[0] * 6)
    y, _ = p.step(x, torch.tensor([MINUS_ROW, PLUS_COL]), torch.zeros(6, dtype=torch.long))
    assert y[:2].tolist() == [0, 5]


def test_edge_list_controls_are_the_neighbours_in_increasing_order():
    p = Repair(sites=4, edges=[[2, 0], [0, 3], [1, 0]], robots=2)  # a star around site 0
    assert p.num_controls == 4  # max degree 3, plus stay
    x = p.make_state(robots=[0, 2], damage=[0] * 4)
    assert p.control_mask(x).tolist() == [[True, True, True, True], [True, True, False, False]]
    moved = [p.step(x, torch.tensor([k, 1]), torch.zeros(4, dtype=torch.long))[0][:2].tolist() for k in range(4)]
    assert moved == [[0, 0], [1, 0], [2, 0], [3, 0]]


# -- dynamics and cost ------------------------------------------------------------------------
def test_a_robot_repairs_the_site_it_moves_to_and_its_site_does_not_deteriorate():
    p = grid_2x3(robots=1, levels=3, deterioration=1.0)
    x = p.make_state(robots=[0], damage=[2, 3, 0, 0, 0, 0])
    rise = torch.ones(6, dtype=torch.long)
    y, cost = p.step(x, torch.tensor([PLUS_COL]), rise)
    assert y.tolist() == [1, 3, 0, 1, 1, 1, 1]  # site 1 repaired, site 0 rose 2 -> 3, the rest 0 -> 1
    assert cost.item() == 3 + 1 * 4
    y, cost = p.step(y, torch.tensor([STAY]), rise)
    assert y.tolist() == [1, 3, 0, 2, 2, 2, 2]  # levels capped at D = 3; the occupied site stays at 0
    assert cost.item() == 3 + 2 * 4


def test_deterioration_follows_the_disturbance_and_the_cost_is_the_damage_after_the_stage():
    p = path(sites=4, robots=1, levels=5, deterioration=0.5)
    x = p.make_state(robots=[3], damage=[1, 1, 1, 4])
    y, cost = p.step(x, torch.tensor([STAY]), torch.tensor([1, 0, 1, 1]))
    assert y.tolist() == [3, 2, 1, 2, 0]
    assert cost.dtype == torch.float32 and cost.item() == 5


def test_two_robots_may_share_a_site_and_step_is_batched():
    p = path(sites=3, robots=2, levels=2, deterioration=1.0)
    x = torch.stack([p.make_state(robots=[0, 2], damage=[0, 2, 0]), p.make_state(robots=[1, 1], damage=[1, 0, 1])])
    u = torch.tensor([[1, 1], [STAY, 1]])
    y, cost = p.step(x, u, torch.ones(2, 3, dtype=torch.long))
    assert y.tolist() == [[1, 1, 1, 0, 1], [1, 0, 0, 0, 2]]
    assert cost.tolist() == [2.0, 2.0]


def test_the_problem_never_terminates():
    p = grid_2x3()
    x = p.initial_states(5, torch.Generator().manual_seed(0))
    assert not p.is_terminal(x).any()
    assert p.discount == 0.9


# -- disturbances -----------------------------------------------------------------------------
def test_support_lists_every_rise_pattern_with_probabilities_summing_to_one():
    p = path(sites=4, robots=1, deterioration=[0.0, 0.5, 1.0, 0.25])
    values, probabilities = p.disturbance_support()
    assert values.tolist() == [[0, 0, 1, 0], [0, 0, 1, 1], [0, 1, 1, 0], [0, 1, 1, 1]]
    assert probabilities.tolist() == pytest.approx([0.375, 0.125, 0.375, 0.125])
    assert probabilities.sum().item() == pytest.approx(1.0, abs=1e-12)
    assert not p.is_deterministic


def test_support_of_a_grid_sums_to_one():
    p = grid_2x3(deterioration=0.3)
    values, probabilities = p.disturbance_support()
    assert len(values) == 2**6 and len(set(map(tuple, values.tolist()))) == 2**6
    assert probabilities.sum().item() == pytest.approx(1.0, abs=1e-12)


def test_sampled_disturbances_lie_in_the_support_with_their_frequencies():
    p = path(sites=3, robots=1, deterioration=[0.0, 0.3, 1.0])
    w = p.sample_disturbance((20000,), torch.Generator().manual_seed(0))
    assert (w[:, 0] == 0).all() and (w[:, 2] == 1).all()
    assert w[:, 1].double().mean().item() == pytest.approx(0.3, abs=0.015)


def test_deterministic_when_every_site_always_or_never_rises():
    p = path(sites=3, robots=1, deterioration=[0.0, 1.0, 0.0])
    assert p.is_deterministic
    values, probabilities = p.disturbance_support()
    assert values.tolist() == [[0, 1, 0]] and probabilities.tolist() == [1.0]


def test_a_large_support_is_refused_but_is_deterministic_stays_cheap():
    p = Repair(layout=(5, 5), deterioration=0.5)
    assert not p.is_deterministic  # does not build the 2^25 support
    with pytest.raises(ValueError, match=r"25 sites .* 2\^25 elements"):
        p.disturbance_support()


# -- initial states, features, config ---------------------------------------------------------
def test_initial_states_given_or_random():
    p = grid_2x3(robots=2, levels=4, robot_start=[0, 5], damage_start=[1, 2, 3, 4, 0, 1])
    x = p.initial_states(3)
    assert x.dtype == torch.int16 and x.shape == (3, 8)
    assert (x == torch.tensor([0, 5, 1, 2, 3, 4, 0, 1], dtype=torch.int16)).all()
    r = grid_2x3(robots=2, levels=4)
    y = r.initial_states(500, torch.Generator().manual_seed(1))
    assert y[:, :2].min() == 0 and y[:, :2].max() == 5
    assert y[:, 2:].min() == 0 and y[:, 2:].max() == 4
    assert torch.equal(y, r.initial_states(500, torch.Generator().manual_seed(1)))


def test_features_are_one_hot_robot_sites_and_scaled_damage():
    p = grid_2x3(robots=2, levels=4)
    x = p.make_state(robots=[1, 1], damage=[0, 4, 2, 0, 0, 1])
    f = p.features(x)
    assert f.shape == (p.num_features,) == (2 * 6 + 6,)
    assert f[:12].tolist() == [0, 1, 0, 0, 0, 0] * 2
    assert f[12:].tolist() == [0, 1, 0.5, 0, 0, 0.25]
    assert p.features(torch.stack([x, x])).shape == (2, 18)


@pytest.mark.parametrize(
    "problem",
    [
        grid_2x3(robots=2, levels=2, deterioration=0.2, discount=0.8, robot_start=[0, 1]),
        Repair(sites=3, edges=[[1, 0], [1, 2]], robots=1, deterioration=[0.1, 0.2, 0.3], damage_start=[0, 1, 3]),
    ],
)
def test_config_rebuilds_the_problem(problem):
    config = problem.config()
    assert config["name"] == "repair"
    rebuilt = Repair(**{k: v for k, v in config.items() if k != "name"})
    assert rebuilt.config() == config
    assert torch.equal(rebuilt.neighbours, problem.neighbours)


# -- the base policy --------------------------------------------------------------------------
def test_base_policy_stays_on_a_damaged_site_and_when_nothing_is_damaged():
    p = grid_2x3(robots=2)
    base = p.base_policy()
    assert base(p.make_state(robots=[4, 0], damage=[0, 0, 0, 0, 2, 0])).tolist() == [STAY, PLUS_ROW]
    assert base(p.make_state(robots=[4, 0], damage=[0] * 6)).tolist() == [STAY, STAY]


def test_base_policy_uses_graph_distance_not_site_numbers():
    # the path 0 - 3 - 1 - 2: from site 3, site 0 is 1 move away and site 2 is 2 moves away
    p = Repair(sites=4, edges=[[0, 3], [3, 1], [1, 2]], robots=1)
    base = p.base_policy()
    assert base.dist[3].tolist() == [1, 1, 2, 0]
    x = p.make_state(robots=[1], damage=[1, 0, 0, 0])  # the damaged site 0 is 2 moves away, via 3
    assert p.neighbours[1, base(x)].tolist() == [3]


def test_base_policy_ties_go_to_the_lowest_site_then_to_the_lowest_control():
    p = Repair(layout=(3, 3), robots=1)
    base = p.base_policy()
    # from the centre 4, sites 1 and 7 are both 1 move away: site 1 (-row) wins
    assert base(p.make_state(robots=[4], damage=[0, 1, 0, 0, 0, 0, 0, 1, 0])).tolist() == [MINUS_ROW]
    # from corner 0 to the far corner 8: +row and +col both start a shortest path, +row wins
    assert base(p.make_state(robots=[0], damage=[0] * 8 + [1])).tolist() == [PLUS_ROW]
    # a nearer damaged site beats a lower-numbered one
    assert base(p.make_state(robots=[8], damage=[1, 0, 0, 0, 0, 1, 0, 0, 0])).tolist() == [MINUS_ROW]


def test_base_policy_ignores_damage_it_cannot_reach():
    p = Repair(sites=4, edges=[[0, 1], [2, 3]], robots=1)  # two components
    base = p.base_policy()
    assert base(p.make_state(robots=[0], damage=[0, 0, 3, 3])).tolist() == [STAY]
    assert base(p.make_state(robots=[0], damage=[0, 1, 3, 3])).tolist() == [1]


def test_base_policy_reaches_every_damaged_site_on_a_deterministic_grid():
    p = Repair(layout=(3, 4), robots=2, levels=2, deterioration=0.0)
    base = p.base_policy()
    x = p.initial_states(64, torch.Generator().manual_seed(2))
    w = torch.zeros(64, 12, dtype=torch.long)
    for _ in range(2 * 12):
        u = base(x)
        assert p.control_mask(x).gather(-1, u.unsqueeze(-1)).all()  # only controls in U^l(x)
        x, cost = p.step(x, u, w)
    assert (cost == 0).all()


# -- rollout on it ----------------------------------------------------------------------------
def test_rollout_splits_the_robots_that_the_base_policy_sends_to_the_same_site():
    """Two robots in the middle of a path, damage at both ends: the base policy sends both to the
    lower end (a tie of sites goes to the lowest), rollout sends one robot each way."""
    p = path(sites=5, robots=2, levels=1, deterioration=0.0, robot_start=[2, 2], damage_start=[1, 0, 0, 0, 1])
    x = p.initial_states(1)
    base = p.base_policy()
    assert base(x).tolist() == [[1, 1]]
    assert MultiagentRollout(p, base, samples=1, truncation=10)(x).tolist() == [[2, 1]]
    assert StandardRollout(p, base, samples=1, truncation=10)(x).tolist() == [[1, 2]]


def test_multiagent_rollout_runs_with_truncation_on_a_random_grid():
    p = Repair(layout=(3, 3), robots=3, levels=3, deterioration=0.2)
    x = p.initial_states(6, torch.Generator().manual_seed(3))
    controller = MultiagentRollout(p, p.base_policy(), samples=4, truncation=5)
    u = controller(x, torch.Generator().manual_seed(0))
    assert u.shape == (6, 3)
    assert p.control_mask(x).gather(-1, u.unsqueeze(-1)).all()
    # every valid control of every robot, less the current control of robots 2 and 3 (it carries over)
    assert controller.work.q_factors == int(p.control_mask(x).sum()) - 2 * 6
    assert controller.work.decisions == 6
    with pytest.raises(ValueError, match=r"discount=0\.9 < 1"):
        MultiagentRollout(p, p.base_policy(), truncation=None)
