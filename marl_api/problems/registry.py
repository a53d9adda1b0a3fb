"""The one registry of the shipped problem families, and problems from configs.

`build_problem` takes a problem config (a node of the `problem` config group, or a plain dict
such as `problem.config()` or a checkpoint's record) and calls the constructor of the family named
by `name`, or of the class a config of your own names by `_target_`, with the other fields;
`problem_record` is the config that rebuilds a problem. The config store (`marl_api.config.schema`),
the command line, checkpoint and export loading read the families from here.

A record may come from someone else's checkpoint or export, so building one never runs what the
record says: `_target_` must name a `Problem` subclass, checked before it is called, and every
argument must be plain data (numbers, strings, booleans, None, lists and mappings of them), with
no nested `_target_`. Nothing is instantiated recursively (no Hydra `instantiate`). Naming the
class imports its module, as any installed code is imported; a standard-library module, which
holds no problem, is refused without being imported.
"""

from __future__ import annotations

import importlib
import sys
from collections.abc import Mapping

from omegaconf import DictConfig, OmegaConf
import torch

from marl_api.problems.base import Problem
from marl_api.problems.pursuit import Pursuit
from marl_api.problems.repair import Repair
from marl_api.problems.spiders_flies import SpidersAndFlies
from marl_api.problems.team_game import TeamGame
from marl_api.validation import ConfigError

PROBLEMS = {"spiders_flies": SpidersAndFlies, "team_game": TeamGame, "repair": Repair, "pursuit": Pursuit}


def build_problem(config: Mapping | DictConfig) -> Problem:
    """The problem that `config` describes: `name` selects a shipped family, or `_target_` a
    problem class of your own (`module.Class`, a `Problem` subclass); the other fields are the
    constructor's arguments, plain data (`check_record` first: nothing is called before it). It is
    built on the CPU, whatever torch's default device (`Problem.to` moves it)."""
    args = OmegaConf.to_container(config) if isinstance(config, DictConfig) else dict(config)
    cls = check_record(args)
    label = f"problem._target_={args['_target_']!r}" if "_target_" in args else f"problem ({args['name']})"
    args.pop("_target_" if "_target_" in args else "name")
    try:
        with torch.device("cpu"):
            return cls(**args)
    except (TypeError, ValueError) as err:
        raise ConfigError(f"{label}: {err}") from err


def check_record(record) -> type[Problem]:
    """The class a problem record (a config, a checkpoint's or an export's record) would call:
    the shipped family its `name` selects, or the `Problem` subclass its `_target_` names; a
    `ConfigError` naming what is wrong when it is neither, or when an argument is not plain data.
    Nothing is called."""
    if not isinstance(record, Mapping):
        raise ConfigError(f"a problem record is a mapping of its fields, got a {type(record).__name__}")
    args = dict(record)
    if "_target_" in args and "name" in args:
        raise ConfigError(
            f"a problem record names a family (name={args['name']!r}) and a class (_target_={args['_target_']!r}): give one"
        )
    if "_target_" in args:
        cls = problem_class(args.pop("_target_"))
    else:
        family = args.pop("name", None)
        if family not in PROBLEMS:
            raise ConfigError(f"problem.name must be one of {sorted(PROBLEMS)}, got {family!r}")
        cls = PROBLEMS[family]
    plain_data(args, "problem")
    return cls


def problem_class(target) -> type[Problem]:
    """The class `target` (`module.Class`) names, once it is known to be a `Problem` subclass;
    `ConfigError` naming `target` otherwise. Only an attribute lookup: nothing is called."""
    if not isinstance(target, str) or not all(part.isidentifier() for part in target.split(".")) or "." not in target:
        raise ConfigError(f"problem._target_ must be a dotted path module.Class, got {target!r}")
    parts = target.split(".")
    if parts[0] in sys.stdlib_module_names:
        raise ConfigError(f"problem._target_={target!r} names the standard library, not a Problem subclass")
    found = None
    for split in range(len(parts) - 1, 0, -1):  # the longest importable prefix, then attributes
        module = ".".join(parts[:split])
        try:
            found = importlib.import_module(module)
        except ModuleNotFoundError as err:
            if err.name is not None and f"{module}.".startswith(f"{err.name}."):  # no such module: a shorter prefix
                continue
            raise ConfigError(f"problem._target_={target!r}: importing {module} failed: {err}") from err
        except ImportError as err:
            raise ConfigError(f"problem._target_={target!r}: importing {module} failed: {err}") from err
        for attribute in parts[split:]:
            found = getattr(found, attribute, None)
        break
    if found is None:
        raise ConfigError(f"problem._target_={target!r}: no such class (its module cannot be imported or lacks it)")
    if not (isinstance(found, type) and issubclass(found, Problem)):
        raise ConfigError(
            f"problem._target_={target!r} names a {type(found).__name__}, not a marl_api.problems.Problem subclass"
        )
    return found


def plain_data(value, key: str) -> None:
    """`ConfigError` naming `key` unless `value` is plain data: numbers, strings, booleans, None,
    and lists and string-keyed mappings of them, with no `_target_` anywhere."""
    if value is None or isinstance(value, (bool, int, float, str)):
        return
    if isinstance(value, (list, tuple)):
        for i, item in enumerate(value):
            plain_data(item, f"{key}[{i}]")
        return
    if isinstance(value, Mapping):
        for name, item in value.items():
            if not isinstance(name, str):
                raise ConfigError(f"{key} has a key {name!r} that is not a string")
            if name == "_target_":
                raise ConfigError(f"{key}._target_: a problem's arguments are plain data, not objects to build")
            plain_data(item, f"{key}.{name}")
        return
    raise ConfigError(f"{key} is a {type(value).__name__}; a problem's arguments are plain data")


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
        found = problem_class(target)
    except ConfigError:  # not importable by its path
        found = None
    if found is not cls:
        raise ConfigError(
            f"the problem class {cls.__qualname__} cannot be imported as {target!r}: define it in a "
            f"module of its own, so that checkpoints and marl-eval can rebuild it"
        )
    return {"_target_": target, **config}
