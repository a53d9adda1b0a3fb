"""Dataclass schemas of the Hydra config tree, registered in a ConfigStore.

Each YAML file of `configs/` names its schema first in its defaults list, so that composition
refuses a key the schema lacks or a value of the wrong type, naming the key. One schema per
problem family (its fields are the family's constructor arguments, plus the `name`
discriminator), one for the rollout settings, one for the evaluation settings and one for the
`marl-eval` command. The schemas give types and docs only (each field is MISSING, but for the
family `name` and nested schemas): every value lives in one place, the YAML files of `configs/`
(tested by composing every config). Values a type cannot express (ranges, choices) are checked by
`marl_api.config.validate`.

Schemas are stored under the group `schema/<group>`, outside the groups users select from:
`problem/spiders_flies_grid.yaml` begins with `defaults: [/schema/problem/spiders_flies@_here_, _self_]`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, List, Optional

from hydra.core.config_store import ConfigStore
from omegaconf import MISSING


@dataclass
class ProblemConfig:
    """What every problem config has: `name`, the family that `build_problem` constructs."""

    name: str = MISSING


@dataclass
class SpidersFliesConfig(ProblemConfig):
    """`SpidersAndFlies` arguments. On a line, `size` has one entry and positions one coordinate
    each (`spider_start: [[6], [7]]`); `null` positions are drawn at random."""

    name: str = "spiders_flies"
    size: List[int] = MISSING
    spiders: int = MISSING
    flies: int = MISSING
    fly_motion: str = MISSING
    stage_cost: str = MISSING
    stay: Optional[bool] = MISSING
    spider_start: Optional[List[List[int]]] = MISSING
    fly_start: Optional[List[List[int]]] = MISSING


@dataclass
class TeamGameConfig(ProblemConfig):
    """`TeamGame` arguments: `costs`, a nested list of shape (q,) * m, and the base joint control."""

    name: str = "team_game"
    costs: Any = MISSING
    base: Optional[List[int]] = MISSING


@dataclass
class RepairConfig(ProblemConfig):
    """`Repair` arguments: a grid `layout: [rows, cols]`, or `sites` with an edge list `edges`;
    `deterioration` is one probability or one a site; null starts are drawn at random."""

    name: str = "repair"
    layout: Optional[List[int]] = MISSING
    sites: Optional[int] = MISSING
    edges: Optional[List[List[int]]] = MISSING
    robots: int = MISSING
    levels: int = MISSING
    deterioration: Any = MISSING
    discount: float = MISSING
    robot_start: Optional[List[int]] = MISSING
    damage_start: Optional[List[int]] = MISSING


@dataclass
class PursuitConfig(ProblemConfig):
    """`Pursuit` arguments (PettingZoo's `pursuit_v5` defaults); `obstacles: null` is PettingZoo's
    default map, a list of cells `[x, y]` another one (`[]`: none); `base`: `greedy` or `surround`."""

    name: str = "pursuit"
    x_size: int = MISSING
    y_size: int = MISSING
    n_evaders: int = MISSING
    n_pursuers: int = MISSING
    n_catch: int = MISSING
    surround: bool = MISSING
    freeze_evaders: bool = MISSING
    tag_reward: float = MISSING
    catch_reward: float = MISSING
    urgency_reward: float = MISSING
    max_cycles: int = MISSING
    constraint_window: float = MISSING
    obstacles: Optional[List[List[int]]] = MISSING
    base: str = MISSING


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


PROBLEM_SCHEMAS = {
    "spiders_flies": SpidersFliesConfig,
    "team_game": TeamGameConfig,
    "repair": RepairConfig,
    "pursuit": PursuitConfig,
}


def register() -> None:
    """Store every schema in Hydra's ConfigStore (idempotent); call before composing."""
    store = ConfigStore.instance()
    for family, schema in PROBLEM_SCHEMAS.items():
        store.store(group="schema/problem", name=family, node=schema)
    store.store(group="schema/rollout", name="rollout", node=RolloutConfig)
    store.store(group="schema/eval", name="eval", node=EvalSettings)
    store.store(group="schema", name="marl_eval", node=EvalConfig)
