"""The pursuit model against PettingZoo's `pursuit_v5` step for step,
and the state bridge. Every step compares, exactly: the model's next state with the environment's
(positions, which evaders are caught, the frame count), termination and truncation, and the state
of PettingZoo's generator after the step with a copy advanced by the model's survivors; rewards
agree to 1e-12 (PettingZoo sums floats in another order). 10 cases of 520 steps: 5,200 steps,
random, greedy, surround-aware and mixed actions, over many seeds."""

import copy
import math

import numpy as np
import pytest
import torch

pytest.importorskip(
    "pettingzoo.sisl", reason="PettingZoo's SISL environments are not installed (pip install 'marl_api[pettingzoo]')"
)

from marl_api.pettingzoo import bridge  # noqa: E402
from marl_api.problems import Pursuit  # noqa: E402

LEFT, RIGHT, UP, DOWN, STAY = range(5)
STEPS_PER_CASE = 520
EPISODE_STEPS = 130  # at most, so that every case plays several seeds and every kind of action
CASES = {
    "defaults": {},
    "defaults_surround_base": {"base": "surround"},
    "small_surround": {"x_size": 8, "y_size": 8, "n_evaders": 6, "n_pursuers": 6, "base": "surround"},
    "small_n_catch": {"x_size": 8, "y_size": 8, "n_evaders": 6, "n_pursuers": 5, "surround": False, "n_catch": 2},
    "n_catch_1_rewards": {
        "x_size": 9,
        "y_size": 6,
        "n_evaders": 5,
        "n_pursuers": 3,
        "surround": False,
        "n_catch": 1,
        "tag_reward": 0.3,
        "catch_reward": 2.5,
        "urgency_reward": -0.25,
    },
    # obstacles on row x = 0 and column y = 0, where PettingZoo's need_to_surround skips them
    "obstacles_on_the_edges": {
        "x_size": 7,
        "y_size": 5,
        "n_evaders": 4,
        "n_pursuers": 5,
        "base": "surround",
        "obstacles": [[0, 2], [2, 0], [3, 3], [4, 3], [6, 1]],
    },
    "open_window_truncation": {
        "x_size": 12,
        "y_size": 10,
        "n_evaders": 8,
        "n_pursuers": 6,
        "obstacles": [],
        "base": "surround",
        "constraint_window": 0.6,
        "max_cycles": 40,
    },
    "frozen_evaders": {
        "x_size": 8,
        "y_size": 8,
        "n_evaders": 5,
        "n_pursuers": 4,
        "freeze_evaders": True,
        "base": "surround",
        "max_cycles": 60,
    },
    "one_pursuer": {"x_size": 6, "y_size": 6, "n_evaders": 3, "n_pursuers": 1, "surround": False, "n_catch": 1},
    "default_map_small": {"x_size": 10, "y_size": 10, "n_evaders": 8, "n_pursuers": 4, "base": "surround"},
}


def env_step(env, problem, x, u):
    """Step the model with PettingZoo's next draws and the environment with `u`; compare all."""
    w = bridge.evader_draws(env, problem)
    generator = copy.deepcopy(bridge.evader_generator(env))
    y, cost = problem.step(x, u, w)
    _, rewards, terminations, truncations, _ = env.step(dict(zip(env.possible_agents, u.tolist())))
    assert torch.equal(bridge.read_state(env, problem), y)
    for r in rewards.values():
        assert math.isclose(r, -cost.item(), rel_tol=1e-12, abs_tol=1e-12), (r, -cost.item())
    truncated = bool(y[-1] >= problem.max_cycles)
    all_caught = bool((y[problem.n_pursuers : -1] < 0).all())
    assert set(truncations.values()) == {truncated}
    assert set(terminations.values()) == {all_caught and not truncated}
    if generator is not None:
        generator.integers(5, size=int((y[problem.n_pursuers : -1] >= 0).sum()))
        assert generator.bit_generator.state == bridge.evader_generator(env).bit_generator.state
    return y


@pytest.mark.parametrize("case", sorted(CASES))
def test_the_model_steps_exactly_as_pettingzoo(case):
    problem = Pursuit(**CASES[case])
    policies = {
        "greedy": Pursuit(**{**CASES[case], "base": "greedy"}).base_policy(),
        "surround": Pursuit(**{**CASES[case], "base": "surround"}).base_policy(),
    }
    rng = np.random.default_rng(len(case))
    steps, caught, ended, seed = 0, 0, 0, 0  # ended: episodes that PettingZoo terminated or truncated
    while steps < STEPS_PER_CASE:
        env = bridge.make_env(problem, seed=seed)
        x = bridge.read_state(env, problem)
        mode = ["random", "greedy", "surround", "mixed"][seed % 4]
        for _ in range(EPISODE_STEPS):
            if not env.agents or steps == STEPS_PER_CASE:
                break
            u = torch.from_numpy(rng.integers(5, size=problem.n_pursuers))
            if mode != "random":
                chosen = policies["surround" if mode == "mixed" else mode](x)
                u = torch.where(torch.from_numpy(rng.random(problem.n_pursuers) < 0.8) | (mode != "mixed"), chosen, u)
            y = env_step(env, problem, x, u)
            caught += int((x[problem.n_pursuers : -1] >= 0).sum() - (y[problem.n_pursuers : -1] >= 0).sum())
            x, steps = y, steps + 1
        ended += not env.agents
        seed += 1
    assert steps == STEPS_PER_CASE and seed >= 4
    if problem.max_cycles <= EPISODE_STEPS:
        assert ended >= seed - 1  # all but maybe the last, cut at STEPS_PER_CASE
    if case not in ("defaults", "frozen_evaders"):
        assert caught > 0, "the case is meant to exercise captures"


def constructed(problem, pursuers, evaders, frames=0):
    env = bridge.make_env(problem, seed=0)
    x = problem.make_state(pursuers, evaders, frames)
    bridge.write_state(env, problem, x)
    assert torch.equal(bridge.read_state(env, problem), x)
    return env, x


def test_several_captures_in_one_step_with_a_shared_and_a_stacked_surrounder():
    problem = Pursuit(x_size=8, y_size=8, n_evaders=4, n_pursuers=6, obstacles=[])
    # evaders at (0, 0) and (0, 2) share the surround cell (0, 1); pursuer 1 moves onto (1, 0), where
    # pursuer 5 stands: both are paid
    env, x = constructed(problem, [[0, 1], [1, 1], [1, 2], [0, 3], [6, 6], [1, 0]], [[0, 0], [0, 2], [7, 7], [4, 4]])
    y = env_step(env, problem, x, torch.tensor([STAY, DOWN, STAY, STAY, STAY, STAY]))
    assert (y[6:8] < 0).all() and (y[8:10] >= 0).all()
    # three captures in one step; the corner evader at (7, 7) by a pursuer that moves in
    env, x = constructed(problem, [[0, 1], [1, 0], [1, 2], [0, 3], [6, 7], [7, 5]], [[0, 0], [0, 2], [7, 7], [4, 4]])
    y = env_step(env, problem, x, torch.tensor([STAY, STAY, STAY, STAY, STAY, UP]))
    assert (y[6:9] < 0).all() and y[9] >= 0


def test_evaders_on_one_cell_are_caught_together_and_n_catch_counts_stacked_pursuers():
    problem = Pursuit(x_size=8, y_size=8, n_evaders=4, n_pursuers=4, obstacles=[], surround=False, n_catch=2)
    env, x = constructed(problem, [[2, 3], [3, 2], [5, 5], [6, 6]], [[3, 3], [3, 3], [5, 5], [6, 5]])
    y = env_step(env, problem, x, torch.tensor([RIGHT, UP, STAY, DOWN]))
    assert y[4:6].tolist() == [-1, -1] and y[6] >= 0 and y[7] >= 0  # (5, 5) and (6, 5) hold one pursuer each


def test_need_to_surround_skips_obstacles_on_row_0_and_column_0_as_pettingzoo_does():
    problem = Pursuit(x_size=6, y_size=6, n_evaders=2, n_pursuers=6, obstacles=[[0, 3], [4, 3]])
    assert problem.need[1 * 6 + 3].item() == 4  # the obstacle (0, 3) is not subtracted: never caught
    assert problem.need[3 * 6 + 3].item() == 3  # the obstacle (4, 3) is
    env, x = constructed(problem, [[2, 3], [1, 4], [1, 2], [3, 4], [3, 2], [2, 2]], [[1, 3], [3, 3]])
    y = env_step(env, problem, x, torch.tensor([STAY] * 6))
    assert y[6] >= 0 and y[7] < 0


def test_an_evader_walled_in_on_every_side_is_caught_with_nobody_around():
    problem = Pursuit(x_size=6, y_size=6, n_evaders=2, n_pursuers=2, obstacles=[[2, 3], [4, 3], [3, 2], [3, 4]])
    env, x = constructed(problem, [[0, 0], [5, 5]], [[3, 3], [1, 1]])
    y = env_step(env, problem, x, torch.tensor([STAY, STAY]))
    assert y[2] < 0 and y[3] >= 0


def test_the_last_capture_terminates_and_max_cycles_wins_over_it():
    problem = Pursuit(x_size=6, y_size=6, n_evaders=1, n_pursuers=2, obstacles=[], max_cycles=10)
    for frames in (3, 9):  # at frame 9 the capture and the truncation come together
        env, x = constructed(problem, [[1, 0], [0, 2]], [[0, 0]], frames=frames)
        y = env_step(env, problem, x, torch.tensor([STAY, DOWN]))
        assert problem.is_terminal(y) and not env.agents


def test_rewards_without_sharing_average_to_the_models_reward():
    problem = Pursuit(x_size=8, y_size=8, n_evaders=3, n_pursuers=4, obstacles=[], surround=False, n_catch=1)
    env = bridge.make_env(problem, seed=1, shared_reward=False)
    x = problem.make_state([[2, 2], [2, 4], [6, 6], [0, 0]], [[2, 3], [6, 7], [5, 0]])
    bridge.write_state(env, problem, x)
    y, cost = problem.step(x, torch.tensor([UP, STAY, UP, STAY]), bridge.evader_draws(env, problem))
    _, rewards, _, _, _ = env.step(dict(zip(env.possible_agents, [UP, STAY, UP, STAY])))
    assert len(set(rewards.values())) > 1
    assert sum(rewards.values()) / 4 == pytest.approx(-cost.item(), abs=1e-12)
    assert torch.equal(bridge.read_state(env, problem), y)


def test_deepcopy_of_the_parallel_env_is_a_fresh_env_but_the_inner_simulator_copies():
    problem = Pursuit(x_size=8, y_size=8, n_evaders=3, n_pursuers=3)
    env = bridge.make_env(problem, seed=5)
    for _ in range(3):
        env.step({a: RIGHT for a in env.possible_agents})
    inner = copy.deepcopy(bridge.pursuit_of(env))
    assert inner.frames == 3 and torch.equal(bridge.read_state(inner, problem), bridge.read_state(env, problem))
    assert bridge.pursuit_of(copy.deepcopy(env)).frames == 0  # EzPickle rebuilt it from its arguments


@pytest.mark.quick
def test_bridge_refuses_mismatched_envs_and_states_it_cannot_write():
    problem = Pursuit(x_size=8, y_size=8, n_evaders=3, n_pursuers=3)
    env = bridge.make_env(problem, seed=0)
    with pytest.raises(ValueError, match="obstacles"):
        bridge.read_state(env, Pursuit(x_size=8, y_size=8, n_evaders=3, n_pursuers=3, obstacles=[]))
    with pytest.raises(ValueError, match="n_catch"):
        bridge.read_state(env, Pursuit(x_size=8, y_size=8, n_evaders=3, n_pursuers=3, n_catch=3))
    with pytest.raises(ValueError, match="terminal"):
        bridge.write_state(env, problem, problem.make_state([[0, 0]] * 3, [None] * 3))
    with pytest.raises(TypeError, match="pursuit_v5"):
        bridge.pursuit_of(object())


def test_pettingzoo_initial_states_satisfy_the_models_placement_rules():
    problem = Pursuit()
    for seed in range(20):
        x = bridge.read_state(bridge.make_env(problem, seed=seed), problem)
        for group in problem.positions(x):
            gap = (group.unsqueeze(-2) - group.unsqueeze(-3)).abs().sum(-1)
            assert (gap + 99 * torch.eye(len(group), dtype=torch.long) >= 2).all() and not problem.wall[
                group[:, 0], group[:, 1]
            ].any()
