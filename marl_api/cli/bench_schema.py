"""Dataclass schemas of `marl-bench`'s config (`configs/bench.yaml`, group `configs/bench/`),
registered in Hydra's ConfigStore like those of `marl_api.config.schema`.

One schema a suite, typing its sizes, repeats and target, whose values are in
`configs/bench/default.yaml` (the schemas give types and docs only). A size written `${pick:FULL,QUICK}` in
the YAML is FULL, or QUICK when `quick=true` (the `pick` resolver registered here), so that one
file shows both and a command-line override of either kind still wins.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import List, Optional

from hydra.core.config_store import ConfigStore
from omegaconf import MISSING, OmegaConf


@dataclass
class SimulateSettings:
    """Base-policy simulation (Monte Carlo costs-to-go, the trainer's value targets) of grid
    spiders and flies with random flies: `states x samples` trajectories in one batch; the
    plain-Python reference simulates the first `reference_states` states (all samples)."""

    size: List[int] = MISSING
    spiders: int = MISSING
    flies: int = MISSING
    states: int = MISSING
    samples: int = MISSING
    max_batch: int = MISSING
    reference_states: int = MISSING
    repeats: int = MISSING
    seed: int = MISSING
    target_ratio: float = MISSING  # engine / plain-Python reference agent-steps per second, at least


@dataclass
class DecisionSettings:
    """One rollout decision at one state, for each number of spiders in `agents`; standard
    rollout only while its predicted time stays under `standard_limit_s`."""

    size: List[int] = MISSING
    flies: int = MISSING
    agents: List[int] = MISSING
    samples: int = MISSING
    truncation: int = MISSING
    standard_limit_s: float = MISSING
    repeats: int = MISSING
    seed: int = MISSING
    target_ratio: float = MISSING  # multiagent t(32) / t(4)


@dataclass
class EvaluateSettings:
    """Paired evaluation of the base policy and multiagent rollout on `episodes` episodes of grid
    spiders and flies with stationary flies and the `moves` cost."""

    size: List[int] = MISSING
    spiders: int = MISSING
    flies: int = MISSING
    episodes: int = MISSING
    max_steps: int = MISSING
    samples: int = MISSING
    truncation: Optional[int] = MISSING
    max_batch: int = MISSING
    repeats: int = MISSING
    seed: int = MISSING
    target_seconds: float = MISSING  # multiagent rollout, all episodes


@dataclass
class TrainSettings:
    """One iteration of the trainer's config `config` with `overrides`, timed phase by phase."""

    config: str = MISSING
    overrides: List[str] = MISSING
    repeats: int = MISSING
    target_seconds: float = MISSING


@dataclass
class NetworkSettings:
    """A policy network as base policy, call by call at `states` states, and multiagent rollout
    at `rollout_states` of them on it and on the heuristic (`marl_api.bench.network`); the trainer's
    config `config` gives the problem and networks, `checkpoint` (a run or file) trained weights."""

    config: str = MISSING
    checkpoint: Optional[str] = MISSING
    states: int = MISSING
    distil_epochs: int = MISSING
    rollout_states: int = MISSING
    samples: int = MISSING
    truncation: int = MISSING
    repeats: int = MISSING
    seed: int = MISSING
    target_policy_ratio: float = MISSING  # NetworkPolicy / problem.step, at most
    target_rollout_ratio: float = MISSING  # rollout batch on the network / on the heuristic, at most
    target_gflops: float = MISSING  # the agents' MLPs, at least


@dataclass
class MemorySettings:
    """Peak memory of `q_factors` at `states` states: for each `max_batch` on the last `work`
    entry, and for each `work` entry `[candidates, samples]` at `fixed_max_batch`."""

    size: List[int] = MISSING
    spiders: int = MISSING
    flies: int = MISSING
    states: int = MISSING
    max_batch: List[int] = MISSING
    fixed_max_batch: int = MISSING
    work: List[List[int]] = MISSING
    repeats: int = MISSING
    seed: int = MISSING
    target_work_ratio: float = MISSING  # peak at the largest work less its costs / at the smallest, at most
    target_batch_ratio: float = MISSING  # peak at the largest max_batch / at the smallest, at least


@dataclass
class PursuitSettings:
    """The batched `Pursuit` model against PettingZoo's own `step` (`pursuit_throughput`, one call
    a repeat): `batch` model states for `model_steps` stages, one `parallel_env` for `env_steps`
    steps, random pursuer actions, PettingZoo's defaults but for the grid and agent counts here."""

    x_size: int = MISSING
    y_size: int = MISSING
    n_evaders: int = MISSING
    n_pursuers: int = MISSING
    batch: int = MISSING
    model_steps: int = MISSING
    env_steps: int = MISSING
    repeats: int = MISSING
    seed: int = MISSING
    target_ratio: float = MISSING  # model / PettingZoo agent-steps per wall second, at least


@dataclass
class BenchSettings:
    simulate: SimulateSettings = field(default_factory=SimulateSettings)
    decision: DecisionSettings = field(default_factory=DecisionSettings)
    evaluate: EvaluateSettings = field(default_factory=EvaluateSettings)
    train: TrainSettings = field(default_factory=TrainSettings)
    network: NetworkSettings = field(default_factory=NetworkSettings)
    memory: MemorySettings = field(default_factory=MemorySettings)
    pursuit: PursuitSettings = field(default_factory=PursuitSettings)


@dataclass
class BenchConfig:
    """`marl-bench`: run `suite` (`all` or one of `marl_api.bench.SUITES`), small when `quick`, on
    `threads` torch threads (default 1; 0: one a core) on `device` (`marl_api.devices`); write the report
    to `output` and its JSON beside it."""

    bench: BenchSettings = field(default_factory=BenchSettings)
    suite: str = MISSING
    quick: bool = MISSING
    threads: int = MISSING
    device: str = MISSING
    output: str = MISSING


def _pick(full, quick, *, _root_):
    return quick if _root_.quick else full


def register() -> None:
    """Store the schemas and register the `pick` resolver (idempotent); call before composing."""
    if not OmegaConf.has_resolver("pick"):
        OmegaConf.register_new_resolver("pick", _pick)
    store = ConfigStore.instance()
    store.store(group="schema/bench", name="bench", node=BenchSettings)
    store.store(group="schema", name="marl_bench", node=BenchConfig)
