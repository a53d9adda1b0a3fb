"""Bad arguments of the problems, the controllers and the Q-factor engine, and a bad backend
config, are refused with an error whose message names the bad value."""

import re

import pytest
import torch

from marl_api.config.backend_schema import check_backend
from marl_api.config.validate import ConfigError
from marl_api.problems import Repair, SpidersAndFlies, TeamGame
from marl_api.rollout import AutonomousRollout, MultiagentRollout, StandardRollout, q_factors
from train_helpers import compose_train


def flies(**kw):
    return SpidersAndFlies(**{"size": (3, 3), "spiders": 1, "flies": 1, **kw})


def grid(**kw):
    return Repair(**{"layout": (3, 3), "robots": 2, **kw})


def line_problem():
    return SpidersAndFlies(size=6, spiders=2, flies=1, fly_motion="stationary")


def rollout(controller=MultiagentRollout, **kw):
    p = line_problem()
    return controller(p, p.base_policy(), **kw)


def engine(**kw):
    p = line_problem()
    x = p.initial_states(3, torch.Generator().manual_seed(0))
    args = {"candidates": torch.zeros(3, 2, 2, dtype=torch.long), **kw}
    return q_factors(p, x, base_policy=p.base_policy(), **args)


def repair_engine(**kw):
    p = grid()
    return q_factors(p, p.initial_states(2), torch.zeros(2, 1, 2, dtype=torch.long), p.base_policy(), **kw)


def backend(**kw):
    """`check_backend` on the `backend` group's `ray` option with `kw` set."""
    return check_backend(
        compose_train(["backend=ray", *(f"backend.{key}={value}" for key, value in kw.items())]).backend
    )


CASES = {
    # spiders and flies
    "size < 1": (lambda: flies(size=(0, 4)), ValueError, "size[0] must be an integer >= 1, got 0"),
    "no spiders": (lambda: flies(spiders=0), ValueError, "spiders must be an integer >= 1, got 0"),
    "too many for the cells": (
        lambda: flies(spiders=5, flies=5),
        ValueError,
        "spiders + flies = 10 exceeds the 9 cells",
    ),
    "bad fly_motion": (lambda: flies(fly_motion="flying"), ValueError, "got 'flying'"),
    "bad stage_cost": (lambda: flies(stage_cost="distance"), ValueError, "got 'distance'"),
    "no stay on a grid": (
        lambda: flies(stay=False),
        ValueError,
        "True on a grid (its controls include stay), got False",
    ),
    "spider off the grid": (lambda: flies(spider_start=[[3, 1]]), ValueError, "outside size=(3, 3): [[3, 1]]"),
    "fractional position": (lambda: flies(spider_start=[[0.5, 1]]), ValueError, "integer coordinates, got [[0.5, 1]]"),
    "ragged positions": (lambda: flies(spiders=2, spider_start=[[0, 1], [2]]), ValueError, "got [[0, 1], [2]]"),
    "flies on one cell": (
        lambda: flies(flies=2, fly_start=[[1, 1], [1, 1]]),
        ValueError,
        "distinct cells, got [[1, 1], [1, 1]]",
    ),
    "fly under a spider": (
        lambda: flies(spider_start=[[2, 0]], fly_start=[[2, 0]]),
        ValueError,
        "a fly starts under a spider at [[2, 0]]",
    ),
    # team games
    "cost table not square": (lambda: TeamGame([[0, 1, 2], [3, 4, 5]]), ValueError, "got shape (2, 3)"),
    "cost table not finite": (lambda: TeamGame([[0, float("inf")], [1, 2]]), ValueError, "finite, got [[0, inf]"),
    "base control out of range": (lambda: TeamGame([[0, 1], [1, 0]], base=[2, 0]), ValueError, "got [2, 0]"),
    "fractional base control": (lambda: TeamGame([[0, 1], [1, 0]], base=[0.5, 1]), ValueError, "got [0.5, 1]"),
    "random game with no cost levels": (
        lambda: TeamGame.random(2, 2, levels=0),
        ValueError,
        "levels must be an integer >= 1, got 0",
    ),
    # repair
    "layout < 1": (lambda: grid(layout=(0, 3)), ValueError, "layout[0] must be an integer >= 1, got 0"),
    "layout and edges": (lambda: grid(sites=3, edges=[[0, 1]]), ValueError, "not both or neither; got layout=(3, 3)"),
    "no robots": (lambda: grid(robots=0), ValueError, "robots must be an integer >= 1, got 0"),
    "no damage levels": (lambda: grid(levels=0), ValueError, "levels must be an integer >= 1, got 0"),
    "probability > 1": (
        lambda: grid(deterioration=1.5),
        ValueError,
        "deterioration must be a probability in [0, 1], got 1.5",
    ),
    "site probability < 0": (
        lambda: grid(deterioration=[0.1, -0.2] + [0.1] * 7),
        ValueError,
        "deterioration[1] must be a probability in [0, 1], got -0.2",
    ),
    "probabilities for the wrong sites": (
        lambda: grid(deterioration=[0.1, 0.2]),
        ValueError,
        "a list of 9 probabilities (one a site), got [0.1, 0.2]",
    ),
    "alpha = 1": (lambda: grid(discount=1.0), ValueError, "discount must lie in (0, 1), got 1.0"),
    "alpha <= 0": (lambda: grid(discount=0.0), ValueError, "discount must lie in (0, 1), got 0.0"),
    "robot off the graph": (
        lambda: grid(robot_start=[0, 9]),
        ValueError,
        "robot_start must hold 2 site indices in [0, 8], got [0, 9]",
    ),
    "damage above D": (
        lambda: grid(levels=3, damage_start=[4] + [0] * 8),
        ValueError,
        "damage_start must hold 9 damage levels in [0, 3], got [4, 0",
    ),
    "edge to a missing site": (lambda: Repair(sites=3, edges=[[0, 1], [1, 3]]), ValueError, "got the edge [1, 3]"),
    "edge to itself": (
        lambda: Repair(sites=3, edges=[[0, 1], [2, 2]]),
        ValueError,
        "the edge [2, 2] joins site 2 to itself",
    ),
    "edge twice": (lambda: Repair(sites=3, edges=[[0, 1], [1, 0]]), ValueError, "the edge [1, 0] is listed twice"),
    "support too large": (
        lambda: grid(layout=(5, 5), deterioration=0.5).disturbance_support(),
        ValueError,
        "25 sites with deterioration in (0, 1) has 2^25 elements",
    ),
    # controllers
    "order not a permutation": (lambda: rollout(order=[0, 0]), ValueError, "a permutation of 0..1, got [0, 0]"),
    "order not a list": (lambda: rollout(order=3), ValueError, "a permutation of 0..1, got 3"),
    "fractional order": (lambda: rollout(order=[1.0, 0.0]), ValueError, "a permutation of 0..1, got [1.0, 0.0]"),
    "samples = 0": (lambda: rollout(samples=0), ValueError, "samples must be an integer >= 1, got 0"),
    "negative truncation": (lambda: rollout(truncation=-1), ValueError, "truncation must be an integer >= 0, got -1"),
    "passes = 0": (lambda: rollout(passes=0), ValueError, "passes must be an integer >= 1, got 0"),
    "max_candidates = 0": (
        lambda: rollout(StandardRollout, max_candidates=0),
        ValueError,
        "max_candidates must be an integer >= 1, got 0",
    ),
    "no truncation on a discounted problem": (
        lambda: MultiagentRollout(grid(), grid().base_policy()),
        ValueError,
        "discount=0.9 < 1",
    ),
    "base policy not callable": (
        lambda: MultiagentRollout(line_problem(), None),
        TypeError,
        "base_policy must be a policy (a callable x -> u), got None",
    ),
    "signaling policy not callable": (
        lambda: rollout(AutonomousRollout, signaling_policy=[0, 1]),
        TypeError,
        "got [0, 1]",
    ),
    "terminal cost not callable": (lambda: rollout(terminal_cost=0.0, truncation=3), TypeError, "got 0.0"),
    # the Q-factor engine
    "engine samples = 0": (lambda: engine(samples=0), ValueError, "samples must be an integer >= 1, got 0"),
    "engine fractional samples": (lambda: engine(samples=2.5), ValueError, "samples must be an integer >= 1, got 2.5"),
    "engine negative truncation": (
        lambda: engine(truncation=-2),
        ValueError,
        "truncation must be an integer >= 0, got -2",
    ),
    "engine max_batch = 0": (lambda: engine(max_batch=0), ValueError, "max_batch must be an integer >= 1, got 0"),
    "engine candidates not 3-d": (
        lambda: engine(candidates=torch.zeros(3, 2, dtype=torch.long)),
        ValueError,
        "[B, C, m] = [3, C, 2] for 3 states of 2 agents, got (3, 2)",
    ),
    "engine control out of range": (
        lambda: engine(candidates=torch.full((3, 1, 2), 7)),
        ValueError,
        "controls in [0, 2), got values in [7, 7]",
    ),
    "engine valid of the wrong shape": (
        lambda: engine(valid=torch.ones(3, 5, dtype=torch.bool)),
        ValueError,
        "valid must have the shape [B, C] = [3, 2] of the candidates, got (3, 5)",
    ),
    "engine without truncation on a discounted problem": (
        lambda: repair_engine(),
        ValueError,
        "(discount=0.9 < 1) never terminates",
    ),
    # the backend config
    "Ray address without a port": (
        lambda: backend(address="head-node"),
        ConfigError,
        "backend.address must be local, auto, host:port or ray://host:port, got 'head-node'",
    ),
    "Ray address with a bad port": (lambda: backend(address="ray://head:70000"), ConfigError, "got 'ray://head:70000'"),
    "no time for the Ray workers to start": (
        lambda: backend(start_seconds=0),
        ConfigError,
        "backend.start_seconds must be a number > 0, got 0",
    ),
}


@pytest.mark.parametrize("name", list(CASES))
def test_bad_input_is_refused_with_a_message_naming_it(name):
    make, error, message = CASES[name]
    with pytest.raises(error, match=re.escape(message)):
        make()
