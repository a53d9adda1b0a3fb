"""Dataclass schemas of `marl-bench`'s config (`configs/bench.yaml`, group `configs/bench/`),
registered in Hydra's ConfigStore like those of `marl_api.cli.schema`.

One schema a suite, holding its sizes, repeats and target. A size written `${pick:FULL,QUICK}` in
the YAML is FULL, or QUICK when `quick=true` (the `pick` resolver registered here), so that one
file shows both and a command-line override of either kind still wins.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import List, Optional

from hydra.core.config_store import ConfigStore
from omegaconf import OmegaConf


@dataclass
class SimulateSettings:
    """Base-policy simulation (Monte Carlo costs-to-go, the trainer's value targets) of grid
    spiders and flies with random flies: `states x samples` trajectories in one batch; the
    plain-Python reference simulates the first `reference_states` states (all samples)."""

    size: List[int] = field(default_factory=lambda: [10, 10])
    spiders: int = 10
    flies: int = 3
    states: int = 4096
    samples: int = 16
    max_batch: int = 1 << 16
    reference_states: int = 64
    reference_repeats: int = 3
    repeats: int = 15
    seed: int = 0
    target_ratio: float = 100.0  # engine / plain-Python reference agent-steps per second, at least


@dataclass
class DecisionSettings:
    """One rollout decision at one state, for each number of spiders in `agents`; standard
    rollout only while its predicted time stays under `standard_limit_s`."""

    size: List[int] = field(default_factory=lambda: [20, 20])
    flies: int = 6
    agents: List[int] = field(default_factory=lambda: [2, 4, 8, 16, 32])
    samples: int = 16
    truncation: int = 20
    standard_limit_s: float = 10.0
    repeats: int = 5
    seed: int = 0
    target_ratio: float = 8.0  # multiagent t(32) / t(4)


@dataclass
class EvaluateSettings:
    """Paired evaluation of the base policy and multiagent rollout on `episodes` episodes of grid
    spiders and flies with stationary flies and the `moves` cost."""

    size: List[int] = field(default_factory=lambda: [10, 10])
    spiders: int = 2
    flies: int = 5
    episodes: int = 10_000
    max_steps: int = 200
    samples: int = 16
    truncation: Optional[int] = None
    max_batch: int = 1 << 16
    repeats: int = 3
    seed: int = 0
    target_seconds: float = 5.0  # multiagent rollout, all episodes


@dataclass
class TrainSettings:
    """One iteration of the trainer's config `config` with `overrides`, timed phase by phase."""

    config: str = "train"
    overrides: List[str] = field(default_factory=list)
    repeats: int = 1
    target_seconds: float = 60.0


@dataclass
class NetworkSettings:
    """A policy network as base policy, call by call at `states` states, and multiagent rollout
    at `rollout_states` of them on it and on the heuristic (`marl_api.bench.network`); the trainer's
    config `config` gives the problem and networks, `checkpoint` (a run or file) trained weights."""

    config: str = "train"
    checkpoint: Optional[str] = None
    states: int = 65536
    distil_epochs: int = 10
    rollout_states: int = 256
    samples: int = 8
    truncation: int = 10
    repeats: int = 7
    seed: int = 0
    target_policy_ratio: float = 3.0   # NetworkPolicy / problem.step, at most
    target_rollout_ratio: float = 2.5  # rollout batch on the network / on the heuristic, at most
    target_gflops: float = 60.0        # the agents' MLPs, at least


@dataclass
class MemorySettings:
    """Peak memory of `q_factors` at `states` states: for each `max_batch` on the last `work`
    entry, and for each `work` entry `[candidates, samples]` at `fixed_max_batch`."""

    size: List[int] = field(default_factory=lambda: [10, 10])
    spiders: int = 10
    flies: int = 3
    states: int = 64
    max_batch: List[int] = field(default_factory=lambda: [1024, 4096, 16384, 65536])
    fixed_max_batch: int = 4096
    work: List[List[int]] = field(default_factory=lambda: [[5, 16], [25, 16], [25, 64], [125, 64]])
    repeats: int = 3
    seed: int = 0
    target_work_ratio: float = 1.5   # peak at the largest work less its costs / at the smallest, at most
    target_batch_ratio: float = 4.0  # peak at the largest max_batch / at the smallest, at least


@dataclass
class PursuitSettings:
    """The batched `Pursuit` model against PettingZoo's own `step` (`pursuit_throughput`, one call
    a repeat): `batch` model states for `model_steps` stages, one `parallel_env` for `env_steps`
    steps, random pursuer actions, PettingZoo's defaults but for the grid and agent counts here."""

    x_size: int = 16
    y_size: int = 16
    n_evaders: int = 30
    n_pursuers: int = 8
    batch: int = 4096
    model_steps: int = 100
    env_steps: int = 300
    repeats: int = 7
    seed: int = 0
    target_ratio: float = 1000.0  # model / PettingZoo agent-steps per wall second, at least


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
    `threads` torch threads (default 1; 0: one a core); write the report to `output` and its JSON beside it."""

    bench: BenchSettings = field(default_factory=BenchSettings)
    suite: str = "all"
    quick: bool = False
    threads: int = 1
    output: str = "BENCHMARKS.md"


def _pick(full, quick, *, _root_):
    return quick if _root_.quick else full


def register() -> None:
    """Store the schemas and register the `pick` resolver (idempotent); call before composing."""
    if not OmegaConf.has_resolver("pick"):
        OmegaConf.register_new_resolver("pick", _pick)
    store = ConfigStore.instance()
    store.store(group="schema/bench", name="bench", node=BenchSettings)
    store.store(group="schema", name="marl_bench", node=BenchConfig)
