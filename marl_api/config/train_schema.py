"""Dataclass schemas of `marl-train`, registered in Hydra's ConfigStore.

The groups `policy`, `value` and `trainer` are defined here; `problem`, `rollout` and `eval` reuse
the schemas of `marl_api.config.schema`, `backend` that of `marl_api.config.backend_schema`. As every
schema here, they give types and docs only (each field is MISSING): the values live in one place,
the YAML files of `configs/` (the default run: `configs/trainer/default.yaml` and its siblings).
Ranges and choices that types cannot express are checked by `check_training`.
"""

from __future__ import annotations

import os

import numbers
from dataclasses import dataclass, field
from typing import Any, List, Optional

from hydra.core.config_store import ConfigStore
from omegaconf import MISSING

from marl_api.config.backend_schema import BackendConfig
from marl_api.config.schema import EvalSettings, RolloutConfig
from marl_api.config.validate import ConfigError, check_seed


@dataclass
class PolicyConfig:
    """The policy networks mu^{k+1} (Section IV-D) and their distillation.

    `sharing`: `separate` (one MLP an agent) or `shared` (one MLP with an agent one-hot);
    `reformulated`: agent l also sees u^1..u^{l-1} (Section IV-E), improved after prefixes whose
    components are random with probability `prefix_exploration`; `view`: agent l's input is its
    own view `problem.agent_features(x)` (`agent`), the state's `problem.features(x)` (`state`),
    the library's egocentric, permutation-invariant view of `problem.entities(x)` (`entities`), or
    (`auto`) the problem's own agent view where it writes one, else the entity view where it
    describes its entities, else the state (`marl_api.training.state.chosen_view`; the run's
    config records the choice);
    `heuristic_input`: the input also holds one-hots of the problem's heuristic controls mu^0(x);
    `nearest`: under the entity view, agent l reads its own row and the `nearest` entities nearest
    to it (null: every entity);
    `hidden`: layer widths; `loss`: `cross_entropy` against the rollout controls, `q_regression`
    of the centred logits against the centred negated Q-factors, or `soft_q`, cross-entropy
    against the Q-factors' Boltzmann distribution at `temperature` (`marl_api.training.distil`); Adam with `lr` and `weight_decay`, `epochs` passes over the
    sampled states in minibatches of `batch_size`."""

    sharing: str = MISSING
    reformulated: bool = MISSING
    prefix_exploration: float = MISSING
    view: str = MISSING
    heuristic_input: bool = MISSING
    nearest: Optional[int] = MISSING
    hidden: List[int] = MISSING
    loss: str = MISSING
    temperature: float = MISSING
    lr: float = MISSING
    weight_decay: float = MISSING
    epochs: int = MISSING
    batch_size: int = MISSING


@dataclass
class ValueConfig:
    """The value network J~_k: an MLP of widths `hidden` fitted (Adam, `lr`, `weight_decay`,
    `epochs`, `batch_size`) to Monte Carlo costs-to-go of mu^k, each the mean of `samples`
    trajectories of `truncation + 1` stages."""

    hidden: List[int] = MISSING
    lr: float = MISSING
    weight_decay: float = MISSING
    epochs: int = MISSING
    batch_size: int = MISSING
    samples: int = MISSING
    truncation: int = MISSING


@dataclass
class TrainerConfig:
    """The loop (Fig. 7). `iterations` of policy iteration; per iteration `states` states sampled
    from `trajectories` episodes of mu^k of at most `horizon` stages, each agent's control random
    with probability `exploration`, the fraction `holdout` of them kept out of the value fit and
    the distillation to measure both; rollout in chunks of `chunk` states with
    `improve_samples[k]` Monte Carlo samples a Q-factor at iteration k (the last entry for later
    iterations: the Q-factor margins of a better base policy are smaller), its one-agent
    minimisations under the significance rule `improve_significance[k]` (`rollout.significance` is
    that of the evaluated controllers; 0 is the plain argmin; under z > 0 the soft targets read
    each rival of the kept control's Q-factor plus z standard errors, `marl_api.rollout.base.weighed`);
    `alternative_significance`: more
    rules whose labels are distilled too at every iteration, from the same Q-factor samples and
    warm start, the network that does best alone on `label_episodes` fresh paired episodes
    going on (an alternative only when clearly better; `marl_api.training.loop.chosen_rule`;
    empty: the one rule); `terminal_cost`: use J~_k as the terminal cost of
    truncated rollout (else zero); `revisit`: after the distillation, `revisit * states` states
    are sampled again from trajectories of mu^{k+1} itself, labelled by the same rollout of mu^k,
    and the network is distilled again on all of them, so that it also learns the states that
    its own mistakes lead to (0: none); `defer_below`: thresholds c below which mu^{k+1} defers to
    the heuristic, each agent playing mu^0's control where its network's most probable control has
    a probability below c (networks with `policy.heuristic_input` only); mu^{k+1} never deferring
    and deferring below each c play `policy_episodes` fresh paired episodes alone, and a threshold
    is kept only when clearly better (`marl_api.training.deferral`; empty: never defer);
    `label_episodes`: the first evaluation episodes on which the
    improvement step's rollout, as configured, is played against mu^k before it computes any
    label: when it is not better there, the labels come from rollout with the base simulated to
    the end (`marl_api.training.improve.checked_labels`; 0: no check); `policy_episodes`: the paired episodes (drawn with `eval.seed`,
    like the evaluation's) on which the policies alone, mu^k and mu^{k+1}, are compared besides the
    evaluation: with no lookahead they are cheap, and an iteration's step of a few hundredths
    needs tens of thousands of episodes to resolve; `keep_better`: mu^k stays the base policy of
    the next iteration when mu^{k+1} costs more than it there, or finishes fewer episodes without
    a step whose 95% interval lies below 0 (false:
    mu^{k+1} always, as in Fig. 7); `rollout_every`: the rollout controllers (multiagent rollout
    of mu^k, autonomous rollout with either signal) are evaluated at every `rollout_every`-th
    iteration and at the run's last (of `iterations`; a resumed command told to stop earlier
    stops at one that may not evaluate them), mu^k and mu^{k+1} alone at every one (on a problem
    of long episodes the rollouts' evaluation is most of an iteration); every phase's randomness comes from `seed` (with the iteration
    and the phase); `keep_last` checkpoints are kept; `threads`: torch
    threads (0: torch's default; 1 by default: steady on a shared machine, and bit-for-bit
    results need the same thread count and CPU model: float kernels differ between CPUs); `gif`:
    animate one evaluation episode at the end."""

    iterations: int = MISSING
    states: int = MISSING
    trajectories: int = MISSING
    horizon: int = MISSING
    exploration: float = MISSING
    holdout: float = MISSING
    chunk: int = MISSING
    improve_samples: List[int] = MISSING
    improve_significance: List[float] = MISSING
    alternative_significance: List[float] = MISSING
    terminal_cost: bool = MISSING
    revisit: float = MISSING
    defer_below: List[float] = MISSING
    label_episodes: int = MISSING
    policy_episodes: int = MISSING
    keep_better: bool = MISSING
    rollout_every: int = MISSING
    seed: int = MISSING
    keep_last: int = MISSING
    threads: int = MISSING
    gif: bool = MISSING


@dataclass
class TrainConfig:
    """`marl-train`: approximate multiagent PI on `problem`, in the run folder
    `checkpoints/<name>` (default: the date and time); `resume`: a run folder or checkpoint to
    continue with its own config (`discard_newer`: allow resuming from a checkpoint file that
    newer checkpoints of its run follow, which the run then overwrites); `backend`: where the
    phases run (local or Ray); `progress`: tqdm bars (only on a terminal); `device`: where the
    tensors live (`marl_api.devices`; this command's, never the run folder's, on resume)."""

    problem: Any = MISSING  # a family's node (its schema), or a user's node with `_target_`
    rollout: RolloutConfig = field(default_factory=RolloutConfig)
    eval: EvalSettings = field(default_factory=EvalSettings)
    policy: PolicyConfig = field(default_factory=PolicyConfig)
    value: ValueConfig = field(default_factory=ValueConfig)
    trainer: TrainerConfig = field(default_factory=TrainerConfig)
    backend: BackendConfig = field(default_factory=BackendConfig)
    name: Optional[str] = MISSING
    resume: Optional[str] = MISSING
    discard_newer: bool = MISSING
    progress: bool = MISSING
    device: str = MISSING


def register() -> None:
    """Store the schemas in Hydra's ConfigStore (idempotent); call before composing."""
    store = ConfigStore.instance()
    store.store(group="schema/policy", name="policy", node=PolicyConfig)
    store.store(group="schema/value", name="value", node=ValueConfig)
    store.store(group="schema/trainer", name="trainer", node=TrainerConfig)
    store.store(group="schema", name="marl_train", node=TrainConfig)


def _integer(key: str, value, low: int) -> None:
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or value < low:
        raise ConfigError(f"{key} must be an integer >= {low}, got {value!r}")


def _positive(key: str, value) -> None:
    if not 0.0 < float(value) < float("inf"):
        raise ConfigError(f"{key} must be a finite number > 0, got {value!r}")


def _unit(key: str, value) -> None:
    if not 0.0 <= float(value) <= 1.0:
        raise ConfigError(f"{key} must lie in [0, 1], got {value!r}")


def check_name(name) -> None:
    """`ConfigError` unless `name` can be a run folder's name under `checkpoints/`: not empty, no
    '/', not '.' or '..', at most 255 bytes (a file system's limit for one name)."""
    name = str(name)
    if not name.strip() or "/" in name or name in (".", ".."):
        raise ConfigError(f"name must be a folder name (not empty, no '/'), got {name!r}")
    if len(os.fsencode(name)) > 255:
        raise ConfigError(f"name must be a folder name of at most 255 bytes, got one of {len(os.fsencode(name))}")


def check_training(cfg) -> None:
    """Ranges and choices of the `policy`, `value` and `trainer` groups, and what they need of
    `rollout`."""
    p, v, t = cfg.policy, cfg.value, cfg.trainer
    if p.sharing not in ("separate", "shared"):
        raise ConfigError(f"policy.sharing must be 'separate' or 'shared', got {p.sharing!r}")
    if p.view not in ("auto", "agent", "state", "entities"):
        raise ConfigError(f"policy.view must be 'auto', 'agent', 'state' or 'entities', got {p.view!r}")
    if p.loss not in ("cross_entropy", "q_regression", "soft_q"):
        raise ConfigError(f"policy.loss must be 'cross_entropy', 'q_regression' or 'soft_q', got {p.loss!r}")
    _positive("policy.temperature", p.temperature)
    for group, node in (("policy", p), ("value", v)):
        if len(node.hidden) == 0:
            raise ConfigError(f"{group}.hidden is empty: give at least one layer width")
        for i, width in enumerate(node.hidden):
            _integer(f"{group}.hidden[{i}]", width, 1)
        _positive(f"{group}.lr", node.lr)
        if not 0.0 <= node.weight_decay < float("inf"):
            raise ConfigError(f"{group}.weight_decay must be a finite number >= 0, got {node.weight_decay!r}")
        _integer(f"{group}.epochs", node.epochs, 1)
        _integer(f"{group}.batch_size", node.batch_size, 1)
    _unit("policy.prefix_exploration", p.prefix_exploration)
    if p.prefix_exploration > 0 and not p.reformulated:
        raise ConfigError(
            "policy.prefix_exploration > 0 needs policy.reformulated=true (it explores the "
            "prefixes u^1..u^{l-1} that only the reformulated input sees)"
        )
    if p.reformulated and cfg.rollout.order is not None:
        raise ConfigError(
            f"rollout.order={cfg.rollout.order!r} with policy.reformulated=true: the reformulated "
            f"problem (Section IV-E) takes the agents in their order 0..m-1; set rollout.order=null"
        )
    if p.reformulated and cfg.rollout.passes != 1:
        raise ConfigError("rollout.passes must be 1 with policy.reformulated=true (one agent after another)")
    if p.nearest is not None:
        _integer("policy.nearest", p.nearest, 1)
    _integer("value.samples", v.samples, 1)
    _integer("value.truncation", v.truncation, 0)
    for key in ("iterations", "states", "trajectories", "horizon", "chunk", "keep_last", "rollout_every"):
        _integer(f"trainer.{key}", t[key], 1)
    _integer("trainer.policy_episodes", t.policy_episodes, 2)  # a paired interval needs two episodes
    _integer("trainer.threads", t.threads, 0)
    _integer("trainer.label_episodes", t.label_episodes, 0)
    if not (isinstance(t.revisit, numbers.Real) and 0.0 <= t.revisit <= 10.0):
        raise ConfigError(f"trainer.revisit must be a fraction of trainer.states in [0, 10], got {t.revisit!r}")
    check_seed("trainer.seed", t.seed)
    if cfg.get("name") is not None:
        check_name(cfg.name)
    _unit("trainer.exploration", t.exploration)
    if len(t.improve_samples) == 0:
        raise ConfigError("trainer.improve_samples is empty: give the samples of iteration 0 (and later ones)")
    for i, samples in enumerate(t.improve_samples):
        _integer(f"trainer.improve_samples[{i}]", samples, 1)
    if len(t.improve_significance) == 0:
        raise ConfigError(
            "trainer.improve_significance is empty: give the significance of iteration 0 (and later ones)"
        )
    for key in ("improve_significance", "alternative_significance"):
        for i, z in enumerate(t[key]):
            if not 0.0 <= z < float("inf"):
                raise ConfigError(f"trainer.{key}[{i}] must be a finite number >= 0, got {z!r}")
    for i, c in enumerate(t.defer_below):
        if not 0.0 < c <= 1.0:
            raise ConfigError(f"trainer.defer_below[{i}] must lie in (0, 1]: a probability, got {c!r}")
    if len(set(t.defer_below)) < len(t.defer_below):
        raise ConfigError(f"trainer.defer_below must not repeat a threshold, got {list(t.defer_below)!r}")
    if not 0.0 < t.holdout < 0.5:
        raise ConfigError(f"trainer.holdout must lie in (0, 0.5): the fraction of states held out, got {t.holdout!r}")
    _integer("eval.episodes", cfg.eval.episodes, 2)  # the iteration's table gives intervals
    if cfg.eval.reference not in (None, "base"):
        raise ConfigError(
            f"eval.reference must be null or 'base' in marl-train (differences are paired against "
            f"mu^k), got {cfg.eval.reference!r}"
        )
