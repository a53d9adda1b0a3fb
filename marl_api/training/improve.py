"""Phase 3 of an iteration (Fig. 7): multiagent rollout controls of mu^k at the sampled states.

One agent at a time (eq. 8), with truncation T and terminal cost J~_k (Sections II-F, IV-F), in
the order of `rollout.order` (fixed or "optimized", Section II-E). Each block of `chunk` states
draws its Q-factor seed from the phase's generator; the states go through a backend
(`marl_api.backends`) in chunks of `backend.chunk_size` (default `chunk`; one progress step each),
and a state's control depends only on the state and its seed, not on the chunking.

For the reformulated problem (Section IV-E) the improvement is made at its intermediate states
`(x, u^1..u^{l-1})`: agent l minimises `Q_mu(x, (u^1..u^{l-1}, u^l, mu^{l+1}(x, ..), ..))`, where the
later agents' base controls see the prefix. The prefix is the rollout's own controls, each
replaced with probability `prefix_exploration` by a random valid control, so that agent l also
learns what to do after prefixes that the rollout does not choose; without them PI on the
reformulated problem cannot leave an agent-by-agent optimum (Example 5). The exploration of the
i-th state of the phase draws from the counter-based stream of (the phase's exploration seed, i)
(`marl_api.streams`), so it too goes through a backend with the same result for any chunking.
"""

from __future__ import annotations

import dataclasses
import logging
import math

import torch
from omegaconf import OmegaConf

from marl_api import streams
from marl_api.backends import LocalBackend, chunk_bounds
from marl_api.evaluation import evaluate
from marl_api.policies.networks import NetworkPolicy
from marl_api.rollout import MultiagentRollout
from marl_api.rollout.base import significant_argmin, weighed
from marl_api.rollout.factory import rollout_controller
from marl_api.rollout.qfactors import Simulated, Work, q_factors

log = logging.getLogger(__name__)

# A discounted problem's "untruncated" rollout simulates until gamma^(T+1) falls below this: the
# tail it leaves out is that fraction of the cost-to-go.
TAIL = 1e-3


@dataclasses.dataclass(frozen=True)
class Step:
    """The improvement step of an iteration: multiagent rollout of `base_policy` (mu^k) with the
    `rollout` settings and `terminal_cost` (J~_k, or None), each block of `chunk` states under
    one Q-factor seed, through `backend` (None: in-process), one `progress` step a chunk."""

    problem: object
    base_policy: object
    rollout: object
    terminal_cost: object
    chunk: int
    backend: object = None
    progress: object = None


def state_seeds(x: torch.Tensor, chunk: int, generator: torch.Generator) -> torch.Tensor:
    """`long[B]`: the Q-factor seed of each state, one drawn from `generator` a block of `chunk`."""
    return torch.cat(
        [torch.randint(1 << 31, (1,), generator=generator, device="cpu").expand(len(block)) for block in x.split(chunk)]
    )


def map_states(task, step: Step, shared: dict, x: torch.Tensor, seeds: torch.Tensor, works: list[Work]) -> list:
    """`task(shared, (x[a:b], seeds[a:b], arange(a, b)))` over chunks of `backend.chunk_size` (default
    `step.chunk`) states; each result is a pair `(per-rule results, per-rule works)`, the r-th work
    added to `works[r]`."""
    backend = step.backend or LocalBackend()
    bounds = chunk_bounds(len(x), backend.chunk_size or step.chunk)
    chunks = [(x[a:b], seeds[a:b], torch.arange(a, b)) for a, b in bounds]
    results = backend.map(task, shared, chunks, step.progress, desc="improve")
    for _, chunk_works in results:
        for work, chunk_work in zip(works, chunk_works):
            work.add(chunk_work)
    return [result for result, _ in results]


def seed_runs(seeds: torch.Tensor) -> tuple[list[int], list[int]]:
    """`(lengths, seeds)` of the runs of equal seeds in `seeds`."""
    values, counts = torch.unique_consecutive(seeds, return_counts=True)
    return counts.tolist(), values.tolist()


def labelled(task, step: Step, x: torch.Tensor, seeds: torch.Tensor, settings: dict, works: list[Work], rivals):
    """`task`'s per-rule results at the states `x` (`map_states`), concatenated over the chunks
    (`joined`): the rules are the step's own significance, then each of `rivals`."""
    rules = [step.rollout.significance, *rivals]
    shared = {"problem": step.problem, "base_policy": step.base_policy, "settings": settings, "rules": rules}
    return joined(map_states(task, step, shared, x, seeds, works))


def joined(results: list) -> list[tuple]:
    """The chunks' per-rule tuples of tensors `results[chunk][rule]`, concatenated over the chunks:
    one tuple a rule."""
    return [tuple(torch.cat(parts) for parts in zip(*rule)) for rule in zip(*results)]


def multiagent_controls(step: Step, x: torch.Tensor, generator: torch.Generator, works: list[Work], rivals=()):
    """`[(u~[B, m], Q[B, m, q])]`, one pair a significance rule (the step's, then each of `rivals`):
    the multiagent rollout controls of mu^k at `x` (eq. 8), the minimisations under that rule
    (`RolloutController`), and each agent's Q-factors as that rule weighs them
    (`MultiagentRollout.decide_with_q_factors`, `weighed`): the distillation's soft targets then
    keep the base's control wherever the rule does. The rules see the same samples (one seed a
    block of states) and share the trajectories of the joint controls they have in common
    (`Simulated`): wherever the rules have chosen alike so far, the next agent's Q-factors are
    simulated once. `works[r]`: the r-th rule's work (what it simulated, its minimisations)."""
    rollout, seeds = step.rollout, state_seeds(x, step.chunk, generator)
    settings = {
        "order": rollout.order,
        "passes": rollout.passes,
        "samples": rollout.samples,
        "truncation": rollout.truncation,
        "terminal_cost": step.terminal_cost,
        "max_batch": rollout.max_batch,
    }
    return labelled(rollout_chunk, step, x, seeds, settings, works, rivals)


def rollout_chunk(shared: dict, chunk) -> tuple[list, list[Work]]:
    """A backend task: `([(u~[b, m], Q[b, m, q]) a rule], [work a rule])` for the states `x[b]`,
    each run of equal seeds in one call a rule, the rules of a run sharing one `Simulated`."""
    x, seeds, _ = chunk
    problem, base_policy, settings = shared["problem"], shared["base_policy"], shared["settings"]
    controllers = [MultiagentRollout(problem, base_policy, **settings, significance=z) for z in shared["rules"]]
    lengths, values = seed_runs(seeds)
    blocks = []
    for block, seed in zip(x.split(lengths), values):
        memo = Simulated()
        blocks.append(
            [controller.decide_with_q_factors(block, seed, weigh=True, memo=memo) for controller in controllers]
        )
    for controller in controllers:
        controller.work.decisions += len(x)
    return joined(blocks), [controller.work for controller in controllers]


def complete(policy, x: torch.Tensor, u: torch.Tensor, start: int) -> torch.Tensor:
    """`u` with agents `start..m-1` replaced by the base policy's controls given the prefix."""
    if isinstance(policy, NetworkPolicy):
        return policy.complete(x, u, start)
    u = u.clone()
    u[:, start:] = policy(x)[:, start:]
    return u


def reformulated_controls(
    step: Step, x: torch.Tensor, prefix_exploration: float, generator: torch.Generator, works: list[Work], rivals=()
):
    """`[(targets[B, m], prefixes[B, m], Q[B, m, q])]`, one triple a significance rule (the step's,
    then each of `rivals`, sharing trajectories as in `multiagent_controls`): agent l's rollout
    control after the prefix `prefixes[:, :l]` (Section IV-E), and the Q-factors it minimised."""
    rollout, seeds = step.rollout, state_seeds(x, step.chunk, generator)
    exploration_seed = int(torch.randint(1 << 31, (1,), generator=generator, device="cpu"))
    settings = {
        "samples": rollout.samples,
        "truncation": rollout.truncation,
        "terminal_cost": step.terminal_cost,
        "max_batch": rollout.max_batch,
        "prefix_exploration": prefix_exploration,
        "exploration_seed": exploration_seed,
    }
    return labelled(reformulated_chunk, step, x, seeds, settings, works, rivals)


def reformulated_chunk(shared: dict, chunk) -> tuple[list, list[Work]]:
    """A backend task: `([(targets[b, m], prefixes[b, m], Q[b, m, q]) a rule], [work a rule])` at
    the states `x[b]`, the states `index[b]` of the phase, each run of equal seeds in one block,
    the rules of a block sharing one `Simulated`."""
    x, seeds, index = chunk
    settings, works = shared["settings"], [Work() for _ in shared["rules"]]
    keys = streams.combine(streams.mix(torch.tensor(settings["exploration_seed"], device=x.device)), index.to(x.device))
    lengths, values = seed_runs(seeds)
    blocks = []
    for block, block_keys, seed in zip(x.split(lengths), keys.split(lengths), values):
        memo = Simulated()
        blocks.append(
            [
                reformulated_block(
                    shared["problem"], shared["base_policy"], block, block_keys, seed, settings, z, work, memo
                )
                for z, work in zip(shared["rules"], works)
            ]
        )
    return joined(blocks), works


def reformulated_block(
    problem,
    base_policy,
    x: torch.Tensor,
    keys: torch.Tensor,
    seed: int,
    settings: dict,
    significance: float,
    work: Work,
    memo: Simulated,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """`(targets[b, m], prefixes[b, m], Q[b, m, q])` at the states `x[b]` of one Q-factor seed, the
    minimisations under `significance`, the trajectories read from and added to `memo`. Agent l's
    exploration at state i reads `1 + q` uniforms at stage l of the stream `keys[i]`: the first
    decides whether to explore; the random valid control is the valid one of least uniform."""
    q, m = problem.num_controls, problem.num_agents
    mask = problem.control_mask(x)
    prefix = torch.zeros(len(x), m, dtype=torch.long, device=x.device)
    target = torch.zeros(len(x), m, dtype=torch.long, device=x.device)
    table = torch.full((len(x), m, q), float("inf"), dtype=torch.float64, device=x.device)
    for agent in range(m):
        preferred = complete(base_policy, x, prefix, agent)[:, agent]
        candidates = []
        for control in range(q):
            trial = prefix.clone()
            trial[:, agent] = control
            candidates.append(complete(base_policy, x, trial, agent + 1))
        estimate = q_factors(
            problem,
            x,
            torch.stack(candidates, dim=1),
            base_policy,
            samples=settings["samples"],
            truncation=settings["truncation"],
            terminal_cost=settings["terminal_cost"],
            seed=seed,
            valid=mask[:, agent],
            max_batch=settings["max_batch"],
            work=work,
            reference=preferred,
            memo=memo,
        )
        target[:, agent] = significant_argmin(estimate, preferred, significance)
        table[:, agent] = weighed(estimate, significance)
        work.tally(estimate, target[:, agent], preferred)
        draws = streams.uniforms(keys, agent, (1 + q,))
        explore = draws[:, 0] < settings["prefix_exploration"]
        random_control = draws[:, 1:].masked_fill(~mask[:, agent], 2.0).argmin(-1)
        prefix[:, agent] = torch.where(explore, random_control, target[:, agent])
    return target, prefix, table


def exact_settings(problem, rollout, max_steps: int):
    """The settings of the rollout that Proposition 1's cost improvement is about: `rollout`'s, with
    the base policy simulated to the end and no terminal cost. "The end" is at most `max_steps - 1`
    stages after the first (the episodes' own stage limit: a base that loops from some states is
    cut there, as the episodes are), and on a discounted problem the `T` stages after which
    gamma^(T+1) < `TAIL` if fewer."""
    horizon = max_steps - 1
    if problem.discount < 1.0:
        horizon = min(horizon, math.ceil(math.log(TAIL) / math.log(problem.discount)) - 1)
    return OmegaConf.merge(rollout, {"truncation": horizon})


def checked_labels(step: Step, significance: float, states: torch.Tensor, settings) -> tuple[Step, dict, dict]:
    """`(step, report, played)`: the improvement step, checked to improve on the base policy before
    any label is computed with it (its rollout settings and terminal cost replaced when not).

    Truncated rollout with the terminal cost J~_k is an approximation of the rollout whose cost
    improvement is proven (Proposition 1), and the minimisation seeks out the states where J~_k
    is too low: with a poor J~_k its controls can cost far more than the base's. So the rollout
    with the step's samples, truncation and terminal cost plays the paired episodes `states` (the
    first of the evaluation's, with its seed and stage limit) against mu^k; when it costs more on
    average or finishes fewer of them, the step runs instead with the base policy simulated to
    the end or the episodes' stage limit (`exact_settings`, no terminal cost). The played rollout departs from the base only
    under the evaluation's `significance` rule: the step's own (often the plain argmin) departs on
    noise too, which its distillation averages out but an on-line controller pays for, so it
    would hide the bias this check is for behind that noise. `report`: what each try cost
    against mu^k, and which was used; `played`: the first try's evaluation report, `base` (mu^k)
    and `labels` (its rollout), which the iteration's evaluation reads where it would play the
    same controllers again (`loop.replayed`)."""
    problem, rollout = step.problem, step.rollout
    tries = [step]
    if (
        rollout.truncation is not None and rollout.truncation < settings.max_steps - 1
    ) or step.terminal_cost is not None:
        exact = exact_settings(problem, rollout, settings.max_steps)
        tries.append(dataclasses.replace(step, rollout=exact, terminal_cost=None))
    report, played = {"episodes": len(states), "tried": []}, None
    for tried in tries:
        controller = rollout_controller(
            "multiagent",
            problem,
            step.base_policy,
            tried.rollout,
            terminal_cost=tried.terminal_cost,
            significance=significance,
        )
        result = evaluate(
            problem,
            {"base": step.base_policy, "labels": controller},
            states,
            max_steps=settings.max_steps,
            seed=settings.seed,
            backend=step.backend,
            progress=step.progress,
        )
        played = played or result
        base, labels = result["base"], result["labels"]
        diff = labels.to_json()["paired_diff"]
        report["tried"].append(
            {
                "truncation": tried.rollout.truncation,
                "terminal_cost": tried.terminal_cost is not None,
                "mean_cost": labels.mean,
                "base_cost": base.mean,
                "vs_base": {"mean": diff["mean"], "ci95": diff["ci95"]},
                "terminated": labels.terminated,
            }
        )
        if diff["mean"] <= 0 and labels.terminated >= base.terminated:
            break
    report["used"] = len(report["tried"]) - 1
    last = report["tried"][-1]
    if report["used"] > 0:
        first = report["tried"][0]
        log.warning(
            "the improvement step's rollout (truncation %s%s) costs %+.3f against the base policy on %d episodes; "
            "its labels come from rollout to the end (truncation %s, no terminal cost: %+.3f)",
            first["truncation"],
            ", terminal cost J~" if first["terminal_cost"] else "",
            first["vs_base"]["mean"],
            len(states),
            last["truncation"],
            last["vs_base"]["mean"],
        )
    return tries[report["used"]], report, played
