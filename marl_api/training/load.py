"""A trained run's policies and controller catalogue, for `marl-eval checkpoint=<run folder or
file>`, `marl-export` and `marl_api.load`.

From the newest good checkpoint of a run (or the file given), with iteration k done: the problem,
its heuristic mu^0, the base policy mu^k (mu^0 while no network has been kept), the distilled
mu^{k+1} (mu^0 when the iteration kept the heuristic, its network being no better) and J~_k, and
their controllers by name (`marl_api.catalogue`: `heuristic`, `base`, `policy`, their rollouts
`<p>_multiagent`, `<p>_standard`, ..., `autonomous`, `autonomous_base`). J~_k is the terminal cost
of the rollouts of mu^k when the run used it.
"""

from __future__ import annotations

import logging
from typing import NamedTuple

from omegaconf import DictConfig, OmegaConf

from marl_api import devices
from marl_api.catalogue import Catalogue
from marl_api.policies.networks import NetworkPolicy, TerminalCost
from marl_api.problems.registry import build_problem
from marl_api.validation import ConfigError
from marl_api.training import checkpoint
from marl_api.training.state import policy_network, value_network

log = logging.getLogger(__name__)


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


def trained(saved: dict, device="cpu") -> Trained:
    """Rebuild the problem and the networks of a loaded checkpoint, on `device`
    (`marl_api.devices.resolve`; a checkpoint holds CPU tensors, wherever it was trained)."""
    cfg = saved["config"]
    problem = build_problem(cfg["problem"]).to(devices.resolve(device))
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


def checkpoint_catalogue(
    target, rollout=None, given=None, allow_unchecked: bool | None = None, device="cpu"
) -> Catalogue:
    """The controller catalogue (`marl_api.catalogue`) of the run folder or checkpoint file
    `target`, from its newest good checkpoint (or the file given): its problem, mu^0, mu^k, mu^{k+1}
    and J~_k. The rollouts take the run's own rollout settings (its config's `rollout`) when
    `rollout` is None; else the run's own but for the keys of `given`, which take `rollout`'s
    (None: `rollout` whole). Its `source`: the checkpoint file, the newer ones skipped as unreadable
    (each also logged as a warning) and the rollout settings. A checkpoint of the format from
    before checksums only with `allow_unchecked` (`marl_api.trust`). Its problem and networks on
    `device` (`trained`)."""
    skipped = []

    def say(text: str) -> None:
        log.warning(text)
        skipped.append(text)

    _, path, saved = checkpoint.resolve(target, say=say, allow_unchecked=allow_unchecked)
    if saved is None:
        raise ConfigError(f"checkpoint={target}: the run has no checkpoint yet")
    run = trained(saved, device)
    own = saved["config"]["rollout"]
    if rollout is None:
        rollout = OmegaConf.create(own)
    elif given is not None:
        rollout = OmegaConf.merge(rollout, {key: setting for key, setting in own.items() if key not in given})
    settings = OmegaConf.to_container(rollout) if isinstance(rollout, DictConfig) else dict(rollout)
    log.info("controllers of %s (iteration %d)", path, saved["iteration"])
    return Catalogue(
        run.problem,
        rollout,
        heuristic=run.heuristic,
        base=run.base,
        policy=run.policy,
        value=run.terminal_cost or TerminalCost(run.problem, run.value_net),
        terminal_cost=run.terminal_cost,
        kind="checkpoint",
        iteration=saved["iteration"],
        source={"checkpoint": str(path), "skipped": skipped, "rollout": settings},
    )
