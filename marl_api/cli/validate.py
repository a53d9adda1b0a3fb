"""Checks of composed configs that types cannot express, run first thing: each refuses a value
with a `ConfigError` that names its key (`eval.episodes must be an integer >= 1, got 0`).

Composition already refuses unknown keys and wrong types (the schemas of `marl_api.cli.schema`);
`check_keys` also refuses keys that `+key=value` appended outside any schema.
"""
from __future__ import annotations

import dataclasses
import numbers

from omegaconf import DictConfig, ListConfig, OmegaConf

from marl_api.cli.schema import PROBLEM_SCHEMAS
from marl_api.problems.validation import ConfigError  # noqa: F401 (one class, raised by every layer)


def _at_least(key: str, value, low: int) -> None:
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or value < low:
        raise ConfigError(f"{key} must be an integer >= {low}, got {value!r}")


def check_keys(cfg: DictConfig, prefix: str = "") -> None:
    """Refuse keys of a schema-typed node (at any depth) that its dataclass does not declare."""
    schema = OmegaConf.get_type(cfg)
    if not dataclasses.is_dataclass(schema):
        return
    declared = {f.name for f in dataclasses.fields(schema)}
    for key in cfg.keys():
        if key not in declared:
            raise ConfigError(f"{prefix}{key} is not a key of {schema.__name__}; its keys are {sorted(declared)}")
        if not OmegaConf.is_missing(cfg, key) and isinstance(cfg[key], DictConfig):
            check_keys(cfg[key], f"{prefix}{key}.")


def check_problem(problem: DictConfig, key: str = "problem") -> None:
    """A user's problem names its class in `_target_` (a dotted path; the other keys are its
    constructor's arguments); otherwise `name` is a known family and matches the schema the
    config was checked against."""
    if "_target_" in problem:
        if "name" in problem:
            raise ConfigError(f"{key} has both _target_={problem._target_!r} and name={problem.name!r}: a shipped "
                              f"family is chosen by name (problem=<config>), a problem of your own by _target_")
        if not isinstance(problem._target_, str) or "." not in problem._target_:
            raise ConfigError(f"{key}._target_ must be the dotted path of a Problem subclass (module.Class), got "
                              f"{problem._target_!r}")
        return
    name = problem.get("name")
    if name not in PROBLEM_SCHEMAS:
        raise ConfigError(f"{key}.name must be one of {sorted(PROBLEM_SCHEMAS)}, got {name!r}")
    schema = OmegaConf.get_type(problem)
    if schema is not PROBLEM_SCHEMAS[name]:
        raise ConfigError(f"{key}.name={name!r} does not match the config's schema {schema.__name__}; "
                          f"choose the problem with problem=<config>, not by overriding {key}.name")


def check_rollout(rollout, key: str = "rollout") -> None:
    """Ranges of the rollout settings, and the form of `order`."""
    _at_least(f"{key}.samples", rollout.samples, 1)
    if rollout.truncation is not None:
        _at_least(f"{key}.truncation", rollout.truncation, 0)
    _at_least(f"{key}.max_batch", rollout.max_batch, 1)
    _at_least(f"{key}.max_candidates", rollout.max_candidates, 1)
    _at_least(f"{key}.passes", rollout.passes, 1)
    if not 0.0 <= rollout.significance < float("inf"):  # NaN fails too
        raise ConfigError(f"{key}.significance must be a finite number >= 0, got {rollout.significance!r}")
    if rollout.fallback not in ("base", "signal"):
        raise ConfigError(f"{key}.fallback must be 'base' or 'signal', got {rollout.fallback!r}")
    order = rollout.order
    is_list = isinstance(order, (list, ListConfig)) and all(
        isinstance(a, numbers.Integral) and not isinstance(a, bool) for a in order)
    if not (order is None or order == "optimized" or is_list):
        raise ConfigError(f"{key}.order must be null, 'optimized' or a list of agent indices, got {order!r}")


def check_rollout_for(problem, rollout, key: str = "rollout") -> None:
    """Rollout settings that depend on the problem: a truncation for a discounted problem, and an
    agent order that is a permutation of its agents."""
    if rollout.truncation is None and problem.discount < 1.0:
        raise ConfigError(f"{key}.truncation is null (simulate until termination), but the problem is discounted "
                          f"(discount={problem.discount}) and never terminates: set {key}.truncation, "
                          f"e.g. {key}.truncation=20")
    order = rollout.order
    if order is not None and order != "optimized" and sorted(order) != list(range(problem.num_agents)):
        raise ConfigError(f"{key}.order must be a permutation of 0..{problem.num_agents - 1} "
                          f"({problem.num_agents} agents), got {list(order)!r}")


def check_seed(key: str, value) -> None:
    """A seed is an integer in [0, 2^32): the random streams take 32 bits, and a larger seed would
    silently give the run of its low bits."""
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or not 0 <= value < 1 << 32:
        raise ConfigError(f"{key} must be an integer in [0, 2^32), got {value!r}")


def check_eval(settings, controllers, key: str = "eval") -> None:
    """Ranges of the evaluation settings; `reference` is one of `controllers`."""
    _at_least(f"{key}.episodes", settings.episodes, 1)
    _at_least(f"{key}.max_steps", settings.max_steps, 1)
    check_seed(f"{key}.seed", settings.seed)
    if settings.reference is not None and settings.reference not in controllers:
        raise ConfigError(f"{key}.reference={settings.reference!r} is not one of the controllers {list(controllers)}")


ENVS = ("model", "pettingzoo")


def check_env(env, controllers, key: str = "env") -> None:
    """`env` is `model` or `pettingzoo`; PettingZoo's episodes have no exact DP, so no `optimal`."""
    if env not in ENVS:
        raise ConfigError(f"{key} must be one of {list(ENVS)}, got {env!r}")
    if env == "pettingzoo" and "optimal" in controllers:
        raise ConfigError(f"{key}=pettingzoo cannot evaluate the controller 'optimal' (exact DP needs the model's "
                          f"initial states); leave it out or use {key}=model")


def check_controllers(names, known, key: str = "controllers") -> None:
    """A non-empty list of distinct names, each in `known` (None: any name, checked later)."""
    if len(names) == 0:
        raise ConfigError(f"{key} is empty: name at least one controller")
    for i, name in enumerate(names):
        if name in list(names)[:i]:
            raise ConfigError(f"{key} names {name!r} twice")
        if known is not None and name not in known:
            raise ConfigError(f"{key}: unknown controller {name!r}; known controllers are {list(known)}")
