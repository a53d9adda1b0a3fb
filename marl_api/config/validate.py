"""Checks of composed configs that types cannot express, run first thing: each refuses a value
with a `ConfigError` that names its key (`eval.episodes must be an integer >= 1, got 0`).

Composition already refuses unknown keys and wrong types (the schemas of `marl_api.config.schema`);
`check_keys` also refuses keys that `+key=value` appended outside any schema.
"""

from __future__ import annotations

import dataclasses
import numbers

from omegaconf import DictConfig, OmegaConf

from marl_api import devices
from marl_api.config.schema import PROBLEM_SCHEMAS
from marl_api.validation import ConfigError, config_at_least as _at_least
from marl_api.rollout.settings import check_rollout, check_rollout_for  # noqa: F401 (the CLI's checks)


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
            raise ConfigError(
                f"{key} has both _target_={problem._target_!r} and name={problem.name!r}: a shipped "
                f"family is chosen by name (problem=<config>), a problem of your own by _target_"
            )
        if not isinstance(problem._target_, str) or "." not in problem._target_:
            raise ConfigError(
                f"{key}._target_ must be the dotted path of a Problem subclass (module.Class), got {problem._target_!r}"
            )
        return
    name = problem.get("name")
    if name not in PROBLEM_SCHEMAS:
        raise ConfigError(f"{key}.name must be one of {sorted(PROBLEM_SCHEMAS)}, got {name!r}")
    schema = OmegaConf.get_type(problem)
    if schema is not PROBLEM_SCHEMAS[name]:
        raise ConfigError(
            f"{key}.name={name!r} does not match the config's schema {schema.__name__}; "
            f"choose the problem with problem=<config>, not by overriding {key}.name"
        )


def check_seed(key: str, value) -> None:
    """A seed is an integer in [0, 2^32): the random streams take 32 bits, and a larger seed would
    silently give the run of its low bits."""
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or not 0 <= value < 1 << 32:
        raise ConfigError(f"{key} must be an integer in [0, 2^32), got {value!r}")


def check_device(value, cpu_only: str | None = None, key: str = "device") -> None:
    """`value` names a device this machine has, for work that runs on the CPU only when
    `cpu_only` says what it is (`marl_api.devices.resolve`)."""
    try:
        devices.resolve(value, cpu_only)
    except ValueError as err:
        raise ConfigError(f"{key}: {err}") from None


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
        raise ConfigError(
            f"{key}=pettingzoo cannot evaluate the controller 'optimal' (exact DP needs the model's "
            f"initial states); leave it out or use {key}=model"
        )
