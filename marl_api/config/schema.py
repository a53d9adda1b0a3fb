"""Dataclass schemas of the Hydra config tree, registered in a ConfigStore.

Each YAML file of `configs/` names its schema first in its defaults list, so that composition
refuses a key the schema lacks or a value of the wrong type, naming the key. One schema per
problem family, derived from the registry (`marl_api.problems.registry.PROBLEMS`): its fields
are the family's constructor arguments with their types and defaults, plus the `name`
discriminator, so a family's fields and defaults are written once, in its constructor, and a
problem preset lists only the values it changes. The other schemas (rollout settings, evaluation
settings, the `marl-eval` command) give types and docs only (each field is MISSING, but for
nested schemas): their values live in one place, the YAML files of `configs/` (tested by
composing every config). Values a type cannot express (ranges, choices) are checked by
`marl_api.config.validate`.

Schemas are stored under the group `schema/<group>`, outside the groups users select from:
`problem/spiders_flies_grid.yaml` begins with `defaults: [/schema/problem/spiders_flies@_here_, _self_]`.
"""

from __future__ import annotations

import collections.abc
import copy
import dataclasses
import functools
import inspect
import types
import typing
from dataclasses import dataclass, field
from typing import Any, List, Optional

from hydra.core.config_store import ConfigStore
from omegaconf import MISSING

from marl_api.problems.registry import PROBLEMS


@dataclass
class ProblemConfig:
    """What every problem config has: `name`, the family that `build_problem` constructs."""

    name: str = MISSING


@dataclass
class RolloutConfig:
    """Settings of the rollout controllers (`marl_api.rollout`).

    `samples`: Monte Carlo samples per Q-factor; `truncation`: base-policy stages simulated after
    the first (null: until termination); `max_batch`: trajectories held at once;
    `max_candidates`: the most joint controls standard rollout accepts; `order`: the agent order of
    multiagent rollout (null: 0..m-1, a permutation, or "optimized", Section II-E); `passes`:
    rounds of multiagent rollout (Section IV-B); `significance`: a one-agent minimisation keeps the
    base control unless another's Q-factor is lower by more than this many standard errors of the
    paired difference (0: the plain argmin); `fallback`: what an agent of autonomous rollout keeps
    when no control is (clearly) better, its base control (`base`) or its signaling control
    (`signal`)."""

    samples: int = MISSING
    truncation: Optional[int] = MISSING
    max_batch: int = MISSING
    max_candidates: int = MISSING
    order: Any = MISSING
    passes: int = MISSING
    significance: float = MISSING
    fallback: str = MISSING


@dataclass
class EvalSettings:
    """Paired evaluation (`marl_api.evaluation.evaluate`): `episodes` initial states drawn with
    `seed`, which also keys the disturbance streams; at most `max_steps` stages an episode;
    paired differences against `reference` (null: `base` when evaluated, else the first)."""

    episodes: int = MISSING
    seed: int = MISSING
    max_steps: int = MISSING
    reference: Optional[str] = MISSING


@dataclass
class EvalConfig:
    """`marl-eval`: evaluate `controllers` on `problem`, or a trained run's controllers when
    `checkpoint` is set (the problem then comes from the checkpoint), or an export's when `export`
    is set (a `marl-export` folder: its problem and deployed policies); `env`: `model` (the batched
    problem) or `pettingzoo` (episodes in PettingZoo itself, for `pursuit`); `threads`: torch
    threads (0: torch's default; one is faster here and leaves the other cores to other jobs);
    `device`: where the episodes and rollouts run (`marl_api.devices`)."""

    problem: Any = MISSING  # a family's node (its schema), or a user's node with `_target_`
    rollout: RolloutConfig = field(default_factory=RolloutConfig)
    eval: EvalSettings = field(default_factory=EvalSettings)
    controllers: List[str] = MISSING
    checkpoint: Optional[str] = MISSING
    export: Optional[str] = MISSING
    env: str = MISSING
    threads: int = MISSING
    device: str = MISSING


def family_schema(family: str, cls: type) -> type:
    """The schema of the problem family `family` (`cls`, its class in the registry), derived from
    the constructor: a field per argument, typed by its annotation where OmegaConf can hold the
    type (`Any` otherwise), holding the constructor's default (MISSING where it has none), and the
    `name` discriminator. The constructor is the one place a family's fields are written."""
    hints = typing.get_type_hints(cls.__init__)
    fields = [("name", str, field(default=family))]
    for parameter in list(inspect.signature(cls.__init__).parameters.values())[1:]:
        default = MISSING if parameter.default is inspect.Parameter.empty else plain(parameter.default)
        if isinstance(default, list):
            value = field(default_factory=functools.partial(copy.deepcopy, default))
        else:
            value = field(default=default)
        fields.append((parameter.name, config_type(hints.get(parameter.name, Any)), value))
    doc = f"`{cls.__name__}` arguments, with its defaults: {(cls.__doc__ or '').strip()}"
    made = dataclasses.make_dataclass(
        f"{cls.__name__}Config", fields, bases=(ProblemConfig,), namespace={"__doc__": doc}
    )
    made.__module__ = __name__
    return made


def config_type(hint):
    """The OmegaConf type of an annotation: a primitive, `Optional` of one, a list of them
    (from `Sequence[...]`, `list[...]` or `tuple[..., ...]`), or `Any`."""
    if hint in (int, float, str, bool):
        return hint
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if origin in (typing.Union, types.UnionType):
        kept = [arg for arg in args if arg is not type(None)]
        inner = config_type(kept[0]) if len(kept) == 1 else Any
        return Optional[inner] if inner is not Any and len(kept) < len(args) else Any
    if origin in (list, tuple, collections.abc.Sequence) and args:
        return List[config_type(args[0])]
    return Any


def plain(default):
    """A constructor default as config data: tuples as lists."""
    return [plain(item) for item in default] if isinstance(default, (list, tuple)) else default


PROBLEM_SCHEMAS = {family: family_schema(family, cls) for family, cls in PROBLEMS.items()}


def register() -> None:
    """Store every schema in Hydra's ConfigStore (idempotent); call before composing."""
    store = ConfigStore.instance()
    for family, schema in PROBLEM_SCHEMAS.items():
        store.store(group="schema/problem", name=family, node=schema)
    store.store(group="schema/rollout", name="rollout", node=RolloutConfig)
    store.store(group="schema/eval", name="eval", node=EvalSettings)
    store.store(group="schema", name="marl_eval", node=EvalConfig)
