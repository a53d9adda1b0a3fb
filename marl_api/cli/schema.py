"""Dataclass schemas of the Hydra config tree, registered in a ConfigStore.

Each YAML file of `configs/` names its schema first in its defaults list, so that composition
refuses a key the schema lacks or a value of the wrong type, naming the key. One schema per
problem family (its fields are the family's constructor arguments, plus the `name`
discriminator), one for the rollout settings, one for the evaluation settings and one for the
`marl-eval` command. Values a type cannot express (ranges, choices) are checked by
`marl_api.cli.validate`.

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
    size: List[int] = field(default_factory=lambda: [10, 10])
    spiders: int = 3
    flies: int = 6
    fly_motion: str = "random"
    stage_cost: str = "time"
    stay: Optional[bool] = None
    spider_start: Optional[List[List[int]]] = None
    fly_start: Optional[List[List[int]]] = None


@dataclass
class TeamGameConfig(ProblemConfig):
    """`TeamGame` arguments: `costs`, a nested list of shape (q,) * m, and the base joint control."""

    name: str = "team_game"
    costs: Any = MISSING
    base: Optional[List[int]] = None


@dataclass
class RepairConfig(ProblemConfig):
    """`Repair` arguments: a grid `layout: [rows, cols]`, or `sites` with an edge list `edges`;
    `deterioration` is one probability or one a site; null starts are drawn at random."""

    name: str = "repair"
    layout: Optional[List[int]] = None
    sites: Optional[int] = None
    edges: Optional[List[List[int]]] = None
    robots: int = 2
    levels: int = 3
    deterioration: Any = 0.1
    discount: float = 0.9
    robot_start: Optional[List[int]] = None
    damage_start: Optional[List[int]] = None


@dataclass
class PursuitConfig(ProblemConfig):
    """`Pursuit` arguments (PettingZoo's `pursuit_v5` defaults); `obstacles: null` is PettingZoo's
    default map, a list of cells `[x, y]` another one (`[]`: none); `base`: `greedy` or `surround`."""

    name: str = "pursuit"
    x_size: int = 16
    y_size: int = 16
    n_evaders: int = 30
    n_pursuers: int = 8
    n_catch: int = 2
    surround: bool = True
    freeze_evaders: bool = False
    tag_reward: float = 0.01
    catch_reward: float = 5.0
    urgency_reward: float = -0.1
    max_cycles: int = 500
    constraint_window: float = 1.0
    obstacles: Optional[List[List[int]]] = None
    base: str = "surround"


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

    samples: int = 16
    truncation: Optional[int] = None
    max_batch: int = 1 << 16
    max_candidates: int = 4096
    order: Any = None
    passes: int = 1
    significance: float = 0.0
    fallback: str = "base"


@dataclass
class EvalSettings:
    """Paired evaluation (`marl_api.evaluation.evaluate`): `episodes` initial states drawn with
    `seed`, which also keys the disturbance streams; at most `max_steps` stages an episode;
    paired differences against `reference` (null: `base` when evaluated, else the first)."""

    episodes: int = 100
    seed: int = 0
    max_steps: int = 200
    reference: Optional[str] = None


@dataclass
class EvalConfig:
    """`marl-eval`: evaluate `controllers` on `problem`, or a trained run's controllers when
    `checkpoint` is set (the problem then comes from the checkpoint), or an export's when `export`
    is set (a `marl-export` folder: its problem and deployed policies); `env`: `model` (the batched
    problem) or `pettingzoo` (episodes in PettingZoo itself, for `pursuit`); `threads`: torch
    threads (0: torch's default; one is faster here and leaves the other cores to other jobs)."""

    problem: Any = MISSING  # a family's node (its schema), or a user's node with `_target_`
    rollout: RolloutConfig = field(default_factory=RolloutConfig)
    eval: EvalSettings = field(default_factory=EvalSettings)
    controllers: List[str] = field(default_factory=lambda: ["base", "multiagent", "standard"])
    checkpoint: Optional[str] = None
    export: Optional[str] = None
    env: str = "model"
    threads: int = 1


PROBLEM_SCHEMAS = {"spiders_flies": SpidersFliesConfig, "team_game": TeamGameConfig, "repair": RepairConfig,
                   "pursuit": PursuitConfig}


def register() -> None:
    """Store every schema in Hydra's ConfigStore (idempotent); call before composing."""
    store = ConfigStore.instance()
    for family, schema in PROBLEM_SCHEMAS.items():
        store.store(group="schema/problem", name=family, node=schema)
    store.store(group="schema/rollout", name="rollout", node=RolloutConfig)
    store.store(group="schema/eval", name="eval", node=EvalSettings)
    store.store(group="schema", name="marl_eval", node=EvalConfig)
