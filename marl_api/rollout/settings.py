"""Checks of rollout settings, run before any work: each refuses a value with a `ConfigError` that
names its key (`rollout.samples must be an integer >= 1, got 0`). Used by `marl-eval`, `marl-train`,
the controller catalogue (`marl_api.catalogue`) and the Python API alike.
"""

from __future__ import annotations

import numbers
from collections.abc import Mapping, Sequence
from pathlib import Path

from omegaconf import OmegaConf

from marl_api.validation import ConfigError, config_at_least as _at_least

# Every rollout setting (`configs/rollout/default.yaml`).
KEYS = ("samples", "truncation", "max_batch", "max_candidates", "order", "passes", "significance", "fallback")
# Their defaults: `marl-eval`'s, read from that file, so that `MultiagentRollout(problem, base)` in
# Python means what `marl-eval` with no rollout key does (the one place they are written).
DEFAULTS = {
    key: value
    for key, value in OmegaConf.to_container(
        OmegaConf.load(Path(__file__).resolve().parent.parent / "configs" / "rollout" / "default.yaml")
    ).items()
    if key in KEYS
}


def present(rollout, keys=KEYS) -> dict:
    """`{key: value}` of the settings among `keys` that `rollout` holds: a mapping (a config node,
    a dict) or an object with those attributes; a setting it lacks is left out (a controller then
    takes its own default). An `order` list node comes back as a list."""
    if isinstance(rollout, Mapping):
        found = {key: rollout[key] for key in keys if key in rollout}
    else:
        found = {key: getattr(rollout, key) for key in keys if hasattr(rollout, key)}
    order = found.get("order")
    if order is not None and not isinstance(order, str):  # a config's list node, a tuple
        found["order"] = list(order)
    return found


def check_rollout(rollout, key: str = "rollout") -> None:
    """Ranges of the rollout settings `rollout` holds (`present`), and the form of `order`."""
    settings = present(rollout)
    for name, least in (("samples", 1), ("max_batch", 1), ("max_candidates", 1), ("passes", 1)):
        if name in settings:
            _at_least(f"{key}.{name}", settings[name], least)
    if settings.get("truncation") is not None:
        _at_least(f"{key}.truncation", settings["truncation"], 0)
    if "significance" in settings and not 0.0 <= settings["significance"] < float("inf"):  # NaN fails too
        raise ConfigError(f"{key}.significance must be a finite number >= 0, got {settings['significance']!r}")
    if "fallback" in settings and settings["fallback"] not in ("base", "signal"):
        raise ConfigError(f"{key}.fallback must be 'base' or 'signal', got {settings['fallback']!r}")
    order = settings.get("order")
    is_list = (
        isinstance(order, Sequence)
        and not isinstance(order, str)
        and all(isinstance(a, numbers.Integral) and not isinstance(a, bool) for a in order)
    )
    if not (order is None or order == "optimized" or is_list):
        raise ConfigError(f"{key}.order must be null, 'optimized' or a list of agent indices, got {order!r}")


def check_rollout_for(problem, rollout, key: str = "rollout") -> None:
    """Rollout settings that depend on the problem: a truncation for a discounted problem (a
    setting `rollout` lacks is the controllers' default, none), and an agent order that is a
    permutation of its agents."""
    settings = present(rollout)
    if settings.get("truncation") is None and problem.discount < 1.0:
        raise ConfigError(
            f"{key}.truncation is null (simulate until termination), but the problem is discounted "
            f"(discount={problem.discount}) and never terminates: set {key}.truncation, "
            f"e.g. {key}.truncation=20"
        )
    order = settings.get("order")
    if order is not None and order != "optimized" and sorted(order) != list(range(problem.num_agents)):
        raise ConfigError(
            f"{key}.order must be a permutation of 0..{problem.num_agents - 1} "
            f"({problem.num_agents} agents), got {list(order)!r}"
        )
