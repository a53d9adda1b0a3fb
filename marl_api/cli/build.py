"""Controllers from configs: what `marl-eval` evaluates, reusable by the trainer.

`build_controllers` builds controllers by name with the settings of the `rollout` group, refusing
what cannot work with a `ConfigError` that names the key, before any evaluation work. Problems
come from `marl_api.problems.registry` (`build_problem`, re-exported here for the command line).
"""
from __future__ import annotations

from collections.abc import Sequence

import torch
from omegaconf import ListConfig, OmegaConf

from marl_api.cli.optimal import optimal_policy
from marl_api.cli.validate import ConfigError, check_controllers, check_rollout, check_rollout_for
from marl_api.policies import RandomControls
from marl_api.problems import Problem
from marl_api.problems.registry import PROBLEMS, build_problem, problem_record  # noqa: F401 (the CLI's names)
from marl_api.rollout import AutonomousRollout, MultiagentRollout, StandardRollout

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
