"""The one registry of the shipped problem families, and problems from configs.

`build_problem` takes a problem config (a node of the `problem` config group, or a plain dict
such as `problem.config()` or a checkpoint's record) and calls the constructor of the family named
by `name`, or of the class a config of your own names by `_target_`, with the other fields;
`problem_record` is the config that rebuilds a problem. The config store (`marl_api.cli.schema`),
the command line, checkpoint and export loading read the families from here.
"""

from __future__ import annotations

from collections.abc import Mapping

from hydra.utils import get_class, instantiate
from omegaconf import DictConfig, OmegaConf

from marl_api.problems.base import Problem
from marl_api.problems.pursuit import Pursuit
from marl_api.problems.repair import Repair
from marl_api.problems.spiders_flies import SpidersAndFlies
from marl_api.problems.team_game import TeamGame
from marl_api.problems.validation import ConfigError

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
        raise ConfigError(
            f"problem._target_={target!r} built a {type(problem).__name__}, not a marl_api.problems.Problem subclass"
        )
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
        raise ConfigError(
            f"the problem class {cls.__qualname__} cannot be imported as {target!r}: define it in a "
            f"module of its own, so that checkpoints and marl-eval can rebuild it"
        )
    return {"_target_": target, **config}
