"""Problems and controllers from configs: what `marl-eval` evaluates, reusable by the trainer.

`build_problem` takes a problem config (a node of the `problem` group, or a plain dict such as
`problem.config()`, so that a checkpoint's problem rebuilds) and calls the constructor of the
family named by `name` with the other fields. `build_controllers` builds controllers by name with
the settings of the `rollout` group. Both refuse what cannot work with a `ConfigError` that names
the key, before any evaluation work.
"""
from __future__ import annotations

from collections.abc import Mapping, Sequence

import torch
from hydra.utils import get_class, instantiate
from omegaconf import DictConfig, ListConfig, OmegaConf

from marl_api.cli.optimal import optimal_policy
from marl_api.cli.validate import ConfigError, check_controllers, check_rollout, check_rollout_for
from marl_api.policies import RandomControls
from marl_api.problems import Problem, Pursuit, Repair, SpidersAndFlies, TeamGame
from marl_api.rollout import AutonomousRollout, MultiagentRollout, StandardRollout

PROBLEMS = {"spiders_flies": SpidersAndFlies, "team_game": TeamGame, "repair": Repair, "pursuit": Pursuit}


def build_problem(config: Mapping | DictConfig) -> Problem:
    """The problem that `config` describes: `name` selects a shipped family, or `_target_` a
    problem class of your own (`module.Class`, a `Problem` subclass); the other fields are the
    constructor's arguments."""
    args = OmegaConf.to_container(config) if isinstance(config, DictConfig) else dict(config)
    if "_target_" in args:
        return _user_problem(args)
    family = args.pop("name", None)
    if family not in PROBLEMS:
        raise ConfigError(f"problem.name must be one of {sorted(PROBLEMS)}, got {family!r}")
    try:
        return PROBLEMS[family](**args)
    except (TypeError, ValueError) as err:
        raise ConfigError(f"problem ({family}): {err}") from err


def _user_problem(args: dict) -> Problem:
    target = args["_target_"]
    try:
        problem = instantiate(args, _convert_="all")
    except Exception as err:  # Hydra wraps the import or constructor error; its message names the cause
        raise ConfigError(f"problem._target_={target!r}: {err}") from err
    if not isinstance(problem, Problem):
        raise ConfigError(f"problem._target_={target!r} built a {type(problem).__name__}, not a "
                          f"marl_api.problems.Problem subclass")
    return problem


def problem_record(problem: Problem) -> dict:
    """The config that rebuilds `problem` with `build_problem`: a shipped family's `config()` (it
    holds `name`), else `_target_` (the class's dotted path) with `config()`, the constructor's
    arguments. A class that cannot be imported by that path (one defined in `__main__` or inside
    a function) is refused: a checkpoint must rebuild its problem in another process."""
    config = dict(problem.config())
    if PROBLEMS.get(config.get("name")) is type(problem):
        return config
    cls = type(problem)
    target = f"{cls.__module__}.{cls.__qualname__}"
    try:
        found = get_class(target)
    except Exception:  # not importable by its path
        found = None
    if found is not cls:
        raise ConfigError(f"the problem class {cls.__qualname__} cannot be imported as {target!r}: define it in a "
                          f"module of its own, so that checkpoints and marl-eval can rebuild it")
    return {"_target_": target, **config}


def rollout_settings(problem: Problem, rollout) -> dict:
    """The `RolloutController` keyword arguments of the `rollout` settings, checked against `problem`."""
    check_rollout(rollout)
    check_rollout_for(problem, rollout)
    return {"samples": rollout.samples, "truncation": rollout.truncation, "max_batch": rollout.max_batch,
            "significance": rollout.significance}


def _order(order):
    return OmegaConf.to_container(order) if isinstance(order, ListConfig) else order


def _random(problem, rollout, initial_states, seed):
    """Uniform controls over U^l(x), drawn from a generator seeded with the evaluation's seed."""
    return RandomControls(problem, seed)


def _base(problem, rollout, initial_states, seed):
    return problem.base_policy()


def _standard(problem, rollout, initial_states, seed):
    """Standard rollout, eq. 5."""
    return StandardRollout(problem, problem.base_policy(), max_candidates=rollout.max_candidates,
                           **rollout_settings(problem, rollout))


def _multiagent(problem, rollout, initial_states, seed):
    """Multiagent rollout, eq. 8, in the order and with the passes of `rollout`."""
    return MultiagentRollout(problem, problem.base_policy(), order=_order(rollout.order), passes=rollout.passes,
                             **rollout_settings(problem, rollout))


def _multiagent_ordered(problem, rollout, initial_states, seed):
    """Multiagent rollout with the agent order optimised at every stage (Section II-E)."""
    return MultiagentRollout(problem, problem.base_policy(), order="optimized", passes=rollout.passes,
                             **rollout_settings(problem, rollout))


def _autonomous(problem, rollout, initial_states, seed):
    """Autonomous rollout with the base policy as signaling policy (eq. 10; Examples 3, 4)."""
    base = problem.base_policy()
    return AutonomousRollout(problem, base, signaling_policy=base, **rollout_settings(problem, rollout))


def _optimal(problem, rollout, initial_states, seed):
    """The optimal policy by exact DP over the states reachable from `initial_states`."""
    return optimal_policy(problem, initial_states)


CONTROLLERS = {"random": _random, "base": _base, "standard": _standard, "multiagent": _multiagent,
               "multiagent_ordered": _multiagent_ordered, "autonomous": _autonomous, "optimal": _optimal}
CONTROLLER_NAMES = tuple(CONTROLLERS)


def build_controllers(problem: Problem, names: Sequence[str], rollout, initial_states: torch.Tensor,
                      seed: int = 0) -> dict:
    """`{name: controller}` in the order of `names` (any of `CONTROLLER_NAMES`), with the settings
    of `rollout` (a `RolloutConfig` or its node). `initial_states` are the states the controllers
    will be evaluated from: `optimal` solves the problem on the states reachable from them, and is
    built last, so that every cheaper refusal comes before its exact DP. `seed` seeds `random`."""
    check_controllers(names, CONTROLLER_NAMES)
    built = {}
    for name in sorted(names, key=lambda n: n == "optimal"):
        try:
            built[name] = CONTROLLERS[name](problem, rollout, initial_states, seed)
        except ConfigError:
            raise
        except ValueError as err:
            raise ConfigError(f"controller {name!r}: {err}") from err
    return {name: built[name] for name in names}
