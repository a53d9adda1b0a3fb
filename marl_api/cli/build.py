"""Controllers from configs: what `marl-eval` evaluates, reusable by the trainer.

`build_controllers` builds controllers by name with the settings of the `rollout` group, refusing
what cannot work with a `ConfigError` that names the key, before any evaluation work. Problems
come from `marl_api.problems.registry` (`build_problem`, re-exported here for the command line).
"""

from __future__ import annotations

from collections.abc import Sequence

import torch

from marl_api.cli.optimal import optimal_policy
from marl_api.config.validate import ConfigError, check_controllers, check_rollout, check_rollout_for
from marl_api.policies import RandomControls
from marl_api.problems import Problem
from marl_api.problems.registry import PROBLEMS, build_problem, problem_record  # noqa: F401 (the CLI's names)
from marl_api.rollout.factory import rollout_controller


def _random(problem, rollout, initial_states, seed):
    """Uniform controls over U^l(x), drawn from a generator seeded with the evaluation's seed."""
    return RandomControls(problem, seed)


def _base(problem, rollout, initial_states, seed):
    return problem.base_policy()


def _rollout(kind: str, **overrides):
    """The `kind` rollout of the problem's base policy (`marl_api.rollout.factory`), after the
    checks of the `rollout` settings against the problem."""

    def build(problem, rollout, initial_states, seed):
        check_rollout(rollout)
        check_rollout_for(problem, rollout)
        return rollout_controller(kind, problem, problem.base_policy(), rollout, **overrides)

    return build


def _optimal(problem, rollout, initial_states, seed):
    """The optimal policy by exact DP over the states reachable from `initial_states`."""
    return optimal_policy(problem, initial_states)


CONTROLLERS = {
    "random": _random,
    "base": _base,
    "standard": _rollout("standard"),  # eq. 5
    "multiagent": _rollout("multiagent"),  # eq. 8, rollout.order and passes
    "multiagent_ordered": _rollout("multiagent", order="optimized"),  # Section II-E
    "autonomous": _rollout("autonomous"),  # eq. 10: the base as signaling policy
    "optimal": _optimal,
}
CONTROLLER_NAMES = tuple(CONTROLLERS)


def build_controllers(
    problem: Problem, names: Sequence[str], rollout, initial_states: torch.Tensor, seed: int = 0
) -> dict:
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
