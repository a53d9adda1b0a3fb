"""The trainer's state between iterations: networks, optimisers, metrics, and their checkpoint form.

`policy` holds mu^{k+1} after iteration k (mu^k before it), `value` J~_k, `base` a frozen copy of
mu^k (None while mu^k is the problem's heuristic). Networks are built from the config; their
initial weights come from the generator of (seed, iteration 0, "init"), drawn on the CPU, and they
then live on the problem's device. A checkpoint holds CPU tensors, wherever the run trained.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import torch
from omegaconf import OmegaConf

from marl_api import devices
from marl_api.policies.entities import entity_layout
from marl_api.policies.networks import PolicyNetwork, ValueNetwork
from marl_api.problems.base import Problem
from marl_api.training import checkpoint, seeding


@dataclass
class TrainerState:
    policy: PolicyNetwork
    value: ValueNetwork
    policy_optimizer: torch.optim.Optimizer
    value_optimizer: torch.optim.Optimizer
    base: PolicyNetwork | None = None
    iteration: int = -1  # the last completed iteration
    metrics: list = field(default_factory=list)
    # the states of evaluation episode 0 per controller, as the last iteration of this process
    # played them with its controllers kept (the GIF draws them); not in a checkpoint
    episodes: dict = field(default_factory=dict)


# Settings added after runs were written, with the value that reproduces such a run: a run made
# before `policy.nearest` existed read every entity, and evaluated its rollouts every iteration.
BEFORE_THEY_EXISTED = {"policy.nearest": None, "trainer.rollout_every": 1}


def chosen_view(problem) -> str:
    """`policy.view=auto`: `agent` for a problem that writes its own agent view (overrides
    `agent_features`), else `entities` for one that describes its entities (overrides
    `entities`), else `agent` (every agent reads `features(x)`, the default `agent_features`)."""
    describes_entities = type(problem).entities is not Problem.entities
    writes_agent_view = type(problem).agent_features is not Problem.agent_features
    return "entities" if describes_entities and not writes_agent_view else "agent"


def policy_network(problem, policy_cfg) -> PolicyNetwork:
    """mu's networks for `problem`, on its device (`policy.view=auto` as `chosen_view`)."""
    width, view = None, chosen_view(problem) if policy_cfg.view == "auto" else policy_cfg.view
    nearest = policy_cfg.get("nearest", BEFORE_THEY_EXISTED["policy.nearest"])
    if view == "entities":
        entities, width = entity_layout(problem, nearest)
        features = entities * width
    else:
        features = problem.num_agent_features if view == "agent" else problem.num_features
    with torch.device("cpu"):  # built from the CPU's generator, the same weights on every device
        network = PolicyNetwork(
            features,
            problem.num_agents,
            problem.num_controls,
            list(policy_cfg.hidden),
            sharing=policy_cfg.sharing,
            reformulated=policy_cfg.reformulated,
            view=view,
            heuristic_input=policy_cfg.heuristic_input,
            entity_width=width,
            nearest=nearest,
        )
    return network.to(devices.of(problem))


def value_network(problem, value_cfg) -> ValueNetwork:
    """J~'s network for `problem`, on its device."""
    with torch.device("cpu"):
        network = ValueNetwork(problem.num_features, list(value_cfg.hidden))
    return network.to(devices.of(problem))


def fresh(problem, cfg) -> TrainerState:
    """Networks with their seeded initial weights and new Adam optimisers."""
    with torch.random.fork_rng():
        torch.manual_seed(seeding.phase_seed(cfg.trainer.seed, 0, "init"))
        policy, value = policy_network(problem, cfg.policy), value_network(problem, cfg.value)
    return TrainerState(
        policy=policy,
        value=value,
        policy_optimizer=torch.optim.Adam(policy.parameters(), lr=cfg.policy.lr, weight_decay=cfg.policy.weight_decay),
        value_optimizer=torch.optim.Adam(value.parameters(), lr=cfg.value.lr, weight_decay=cfg.value.weight_decay),
    )


def to_checkpoint(state: TrainerState, cfg) -> dict:
    return {
        "format": checkpoint.FORMAT,
        "iteration": state.iteration,
        "config": OmegaConf.to_container(cfg, resolve=True),
        "networks": devices.on_cpu(
            {
                "policy": state.policy.state_dict(),
                "value": state.value.state_dict(),
                "base": None if state.base is None else state.base.state_dict(),
            }
        ),
        "optimizers": devices.on_cpu(
            {"policy": state.policy_optimizer.state_dict(), "value": state.value_optimizer.state_dict()}
        ),
        "generators": {"seed": cfg.trainer.seed},
        "metrics": state.metrics,
        "versions": checkpoint.versions(),
    }


def from_checkpoint(problem, cfg, saved: dict) -> TrainerState:
    """The state a checkpoint holds, on networks built from `cfg` (the run's own config)."""
    state = fresh(problem, cfg)
    state.policy.load_state_dict(saved["networks"]["policy"])
    state.value.load_state_dict(saved["networks"]["value"])
    state.policy_optimizer.load_state_dict(saved["optimizers"]["policy"])
    state.value_optimizer.load_state_dict(saved["optimizers"]["value"])
    for optimizer, group_cfg in ((state.policy_optimizer, cfg.policy), (state.value_optimizer, cfg.value)):
        for group in optimizer.param_groups:  # a resumed run may change these (marl_api.training.setup)
            group["lr"], group["weight_decay"] = group_cfg.lr, group_cfg.weight_decay
    if saved["networks"]["base"] is not None:
        state.base = policy_network(problem, cfg.policy)
        state.base.load_state_dict(saved["networks"]["base"])
    state.iteration, state.metrics = saved["iteration"], list(saved["metrics"])
    return state
