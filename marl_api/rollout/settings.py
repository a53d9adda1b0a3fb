"""Checks of rollout settings and controller names, run before any work: each refuses a value with
a `ConfigError` that names its key (`rollout.samples must be an integer >= 1, got 0`). Used by
`marl-eval`, `marl-train`, checkpoint loading and the Python API alike.
"""

from __future__ import annotations

import numbers
from collections.abc import Sequence

from marl_api.validation import ConfigError, config_at_least as _at_least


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
    is_list = (
        isinstance(order, Sequence)
        and not isinstance(order, str)
        and all(isinstance(a, numbers.Integral) and not isinstance(a, bool) for a in order)
    )
    if not (order is None or order == "optimized" or is_list):
        raise ConfigError(f"{key}.order must be null, 'optimized' or a list of agent indices, got {order!r}")


def check_rollout_for(problem, rollout, key: str = "rollout") -> None:
    """Rollout settings that depend on the problem: a truncation for a discounted problem, and an
    agent order that is a permutation of its agents."""
    if rollout.truncation is None and problem.discount < 1.0:
        raise ConfigError(
            f"{key}.truncation is null (simulate until termination), but the problem is discounted "
            f"(discount={problem.discount}) and never terminates: set {key}.truncation, "
            f"e.g. {key}.truncation=20"
        )
    order = rollout.order
    if order is not None and order != "optimized" and sorted(order) != list(range(problem.num_agents)):
        raise ConfigError(
            f"{key}.order must be a permutation of 0..{problem.num_agents - 1} "
            f"({problem.num_agents} agents), got {list(order)!r}"
        )


def check_controllers(names, known, key: str = "controllers") -> None:
    """A non-empty list of distinct names, each in `known` (None: any name, checked later)."""
    if len(names) == 0:
        raise ConfigError(f"{key} is empty: name at least one controller")
    for i, name in enumerate(names):
        if name in list(names)[:i]:
            raise ConfigError(f"{key} names {name!r} twice")
        if known is not None and name not in known:
            raise ConfigError(f"{key}: unknown controller {name!r}; known controllers are {list(known)}")
