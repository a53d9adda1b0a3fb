"""A trained run's controllers, for `marl-eval checkpoint=<run folder or file>`.

From the newest good checkpoint of a run (or the file given), with iteration k done:

- `base`: the problem's heuristic mu^0; `multiagent`: its multiagent rollout (eq. 8);
- `trained_base`: mu^k, the base policy of iteration k (mu^0 at k = 0); `trained_base_multiagent`:
  its multiagent rollout, as the trainer evaluated it (`multiagent` of the iteration's table);
- `policy`: the distilled mu^{k+1}; `policy_multiagent`: multiagent rollout with `policy` as base;
- `autonomous`: autonomous rollout (eq. 24) with base mu^k and signaling policy mu^{k+1};
- `autonomous_base`: autonomous rollout with base mu^k as its own signaling policy (eq. 10).

The rollouts take every setting of `rollout` (`marl_api.rollout.factory`). J~_k, fitted to the cost of
mu^k, is the terminal cost of the rollouts whose base policy is mu^k (when the run used one);
the others have none.
"""

from __future__ import annotations

import logging
from typing import NamedTuple

from omegaconf import DictConfig, OmegaConf

from marl_api.policies.networks import NetworkPolicy, TerminalCost
from marl_api.problems.registry import build_problem
from marl_api.validation import ConfigError
from marl_api.rollout.factory import rollout_controller
from marl_api.rollout.settings import check_controllers, check_rollout, check_rollout_for
from marl_api.training import checkpoint
from marl_api.training.state import policy_network, value_network

log = logging.getLogger(__name__)
NAMES = (
    "base",
    "multiagent",
    "trained_base",
    "trained_base_multiagent",
    "policy",
    "policy_multiagent",
    "autonomous",
    "autonomous_base",
)


class Trained(NamedTuple):
    """A checkpoint's problem and policies: mu^0 (`heuristic`), mu^k (`base`), mu^{k+1} (`policy`,
    its network `policy_net`; the heuristic itself when the iteration kept it, its network being
    no better), J~_k (`value_net`, `terminal_cost` when the run used it)."""

    problem: object
    config: dict
    heuristic: object
    base: object
    policy: NetworkPolicy
    policy_net: object
    value_net: object
    terminal_cost: object


def kept_the_heuristic(base, metrics: list) -> bool:
    """True when the last iteration of `metrics` kept its base mu^k and that was the heuristic
    (`base` None: a checkpoint's `networks.base`, the trainer's `state.base`): its distilled network
    cost more, and the run's policy is the heuristic (`marl_api.training.loop.keep_the_better`)."""
    last = metrics[-1] if metrics else {}
    return base is None and last.get("policies", {}).get("kept") == "base"


def trained(saved: dict) -> Trained:
    """Rebuild the problem and the networks of a loaded checkpoint."""
    cfg = saved["config"]
    problem = build_problem(cfg["problem"])
    policy_cfg, value_cfg = OmegaConf.create(cfg["policy"]), OmegaConf.create(cfg["value"])
    policy_net = policy_network(problem, policy_cfg)
    policy_net.load_state_dict(saved["networks"]["policy"])
    value_net = value_network(problem, value_cfg)
    value_net.load_state_dict(saved["networks"]["value"])
    heuristic = problem.base_policy()
    if saved["networks"]["base"] is None:
        base = heuristic
    else:
        base_net = policy_network(problem, policy_cfg)
        base_net.load_state_dict(saved["networks"]["base"])
        base = NetworkPolicy(problem, base_net)
    terminal_cost = TerminalCost(problem, value_net) if cfg["trainer"]["terminal_cost"] else None
    policy = NetworkPolicy(problem, policy_net)
    if kept_the_heuristic(saved["networks"]["base"], saved["metrics"]):
        log.info("iteration %d kept the heuristic: its distilled network was not better", saved["iteration"])
        policy = heuristic
    return Trained(problem, cfg, heuristic, base, policy, policy_net, value_net, terminal_cost)


def checkpoint_controllers(target: str, names: list[str], rollout_cfg, given=None) -> tuple:
    """`(problem, {name: controller}, source)` of the run at `target`, the controllers in the order
    of `names`; `source`: the checkpoint file they came from and the newer ones skipped as
    unreadable (each also logged as a warning), and the rollout settings used. With `given` (the
    rollout keys the caller set), the rollouts take the run's own rollout settings (its config's
    `rollout`) but for those keys; None: `rollout_cfg` whole."""
    check_controllers(names, NAMES)
    check_rollout(rollout_cfg)
    skipped = []

    def say(text: str) -> None:
        log.warning(text)
        skipped.append(text)

    _, path, saved = checkpoint.resolve(target, say=say)
    if saved is None:
        raise ConfigError(f"checkpoint={target}: the run has no checkpoint yet")
    run = trained(saved)
    problem, base, policy, value = run.problem, run.base, run.policy, run.terminal_cost
    if given is not None:
        own = {key: setting for key, setting in saved["config"]["rollout"].items() if key not in given}
        rollout_cfg = OmegaConf.merge(rollout_cfg, own)
        check_rollout(rollout_cfg)
    check_rollout_for(problem, rollout_cfg)
    build = {
        "base": lambda: run.heuristic,
        "multiagent": lambda: rollout_controller(
            "multiagent", problem, run.heuristic, rollout_cfg, terminal_cost=value if base is run.heuristic else None
        ),
        "trained_base": lambda: base,
        "trained_base_multiagent": lambda: rollout_controller(
            "multiagent", problem, base, rollout_cfg, terminal_cost=value
        ),
        "policy": lambda: policy,
        "policy_multiagent": lambda: rollout_controller("multiagent", problem, policy, rollout_cfg),
        "autonomous": lambda: rollout_controller(
            "autonomous", problem, base, rollout_cfg, terminal_cost=value, signaling_policy=policy
        ),
        "autonomous_base": lambda: rollout_controller("autonomous", problem, base, rollout_cfg, terminal_cost=value),
    }
    log.info("controllers %s from %s (iteration %d)", list(names), path, saved["iteration"])
    settings = OmegaConf.to_container(rollout_cfg) if isinstance(rollout_cfg, DictConfig) else dict(rollout_cfg)
    source = {"checkpoint": str(path), "skipped": skipped, "rollout": settings}
    return problem, {name: build[name]() for name in names}, source
