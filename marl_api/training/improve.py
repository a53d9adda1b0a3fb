"""Phase 3 of an iteration (Fig. 7): multiagent rollout controls of mu^k at the sampled states.

One agent at a time (eq. 8), with truncation T and terminal cost J~_k (Sections II-F, IV-F), in
the order of `rollout.order` (fixed or "optimized", Section II-E). The states go through the
controller in chunks of `chunk` (one progress step each); each chunk draws its seed from the
phase's generator.

For the reformulated problem (Section IV-E) the improvement is made at its intermediate states
`(x, u^1..u^{l-1})`: agent l minimises `Q_mu(x, (u^1..u^{l-1}, u^l, mu^{l+1}(x, ..), ..))`, where the
later agents' base controls see the prefix. The prefix is the rollout's own controls, each
replaced with probability `prefix_exploration` by a random valid control, so that agent l also
learns what to do after prefixes that the rollout does not choose; without them PI on the
reformulated problem cannot leave an agent-by-agent optimum (Example 5).
"""
from __future__ import annotations

import torch

from marl_api.backends import LocalBackend, chunk_bounds
from marl_api.policies.networks import NetworkPolicy
from marl_api.rollout import MultiagentRollout
from marl_api.rollout.base import argmin_prefer
from marl_api.rollout.qfactors import Work, q_factors
from marl_api.training.sample import random_controls


def multiagent_controls(problem, base_policy, x: torch.Tensor, rollout, terminal_cost, chunk: int,
                        generator: torch.Generator, progress, work: Work, backend=None) -> torch.Tensor:
    """`u~[B, m]`: the multiagent rollout controls of `base_policy` at `x`."""
    backend = backend or LocalBackend()
    seeds = torch.cat([torch.randint(1 << 31, (1,), generator=generator).expand(len(block)) for block in x.split(chunk)])
    settings = {"order": rollout.order, "passes": rollout.passes, "samples": rollout.samples,
                "truncation": rollout.truncation, "terminal_cost": terminal_cost, "max_batch": rollout.max_batch}
    shared = {"problem": problem, "base_policy": base_policy, "settings": settings}
    chunks = [(x[a:b], seeds[a:b]) for a, b in chunk_bounds(len(x), backend.chunk_size or chunk)]
    results = backend.map(rollout_chunk, shared, chunks, progress, desc="improve")
    for _, chunk_work in results:
        work.add(chunk_work)
    return torch.cat([u for u, _ in results])


def rollout_chunk(shared: dict, chunk) -> tuple[torch.Tensor, Work]:
    """A backend task: `(u~[b, m], work)` for the states `x[b]`, each run of equal seeds in one call."""
    x, seeds = chunk
    controller = MultiagentRollout(shared["problem"], shared["base_policy"], **shared["settings"])
    values, counts = torch.unique_consecutive(seeds, return_counts=True)
    blocks = zip(x.split(counts.tolist()), values.tolist())
    u = torch.cat([controller.decide(block, seed) for block, seed in blocks])
    controller.work.decisions += len(x)
    return u, controller.work


def complete(policy, x: torch.Tensor, u: torch.Tensor, start: int) -> torch.Tensor:
    """`u` with agents `start..m-1` replaced by the base policy's controls given the prefix."""
    if isinstance(policy, NetworkPolicy):
        return policy.complete(x, u, start)
    u = u.clone()
    u[:, start:] = policy(x)[:, start:]
    return u


def reformulated_controls(problem, base_policy, x: torch.Tensor, rollout, terminal_cost, prefix_exploration: float,
                          chunk: int, generator: torch.Generator, progress, work: Work):
    """`(targets[B, m], prefixes[B, m])`: agent l's rollout control after the prefix `prefixes[:, :l]`."""
    targets, prefixes = [], []
    for block in progress(x.split(chunk), desc="improve"):
        seed = int(torch.randint(1 << 31, (1,), generator=generator))
        target, prefix = _reformulated_block(problem, base_policy, block, rollout, terminal_cost,
                                             prefix_exploration, seed, generator, work)
        targets.append(target)
        prefixes.append(prefix)
    return torch.cat(targets), torch.cat(prefixes)


def _reformulated_block(problem, base_policy, x, rollout, terminal_cost, prefix_exploration, seed, generator, work):
    q, m = problem.num_controls, problem.num_agents
    mask = problem.control_mask(x)
    prefix = torch.zeros(len(x), m, dtype=torch.long)
    target = torch.zeros(len(x), m, dtype=torch.long)
    for agent in range(m):
        preferred = complete(base_policy, x, prefix, agent)[:, agent]
        candidates = []
        for control in range(q):
            trial = prefix.clone()
            trial[:, agent] = control
            candidates.append(complete(base_policy, x, trial, agent + 1))
        mean = q_factors(problem, x, torch.stack(candidates, dim=1), base_policy, samples=rollout.samples,
                         truncation=rollout.truncation, terminal_cost=terminal_cost, seed=seed,
                         valid=mask[:, agent], max_batch=rollout.max_batch, work=work).mean
        target[:, agent] = argmin_prefer(mean, preferred)
        explore = torch.rand(len(x), generator=generator) < prefix_exploration
        prefix[:, agent] = torch.where(explore, random_controls(mask, generator)[:, agent], target[:, agent])
    return target, prefix
