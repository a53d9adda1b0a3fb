"""Exact policy iteration: standard (all agents at once) and multiagent (Section IV-A, eqs. 13-14).

Both alternate exact evaluation of the current policy and improvement at every state, with ties
broken in favour of the current control, and stop when the policy no longer changes. Multiagent
PI improves one agent at a time (the next policy is the multiagent rollout of the current one);
by Proposition 2 its costs are non-increasing and it stops, in finitely many iterations, at an
agent-by-agent optimal policy, which need not be optimal (Examples 5, 6). Standard PI stops at an
optimal policy.

Under alpha = 1 the starting policy must be proper wherever some policy is (with improper
policies of infinite cost, improvement cannot repair an improper policy in general).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import torch

from marl_api.exact.evaluation import evaluate_policy
from marl_api.exact.improvement import greedy, one_agent_at_a_time
from marl_api.exact.policy import policy_indices
from marl_api.exact.reachability import proper_policy


@dataclass
class Iterate:
    policy: torch.Tensor  # long[S] joint-control indices
    J: torch.Tensor  # float64[S] its cost


@dataclass
class PolicyIterationResult:
    policy: torch.Tensor  # long[S]: the final policy
    J: torch.Tensor  # float64[S]: its cost
    iterations: int  # policy improvements that changed the policy
    history: list[Iterate] = field(default_factory=list)  # the starting policy, then each new one


def starting_policy(model, policy) -> tuple[torch.Tensor, torch.Tensor]:
    """The starting policy's indices (by default a proper policy) and cost; refuses one that is
    improper where a proper policy exists (alpha = 1)."""
    has_proper, proper = proper_policy(model) if model.discount == 1.0 else (None, None)
    indices = proper if policy is None else policy_indices(model, policy)
    J = evaluate_policy(model, indices)
    if has_proper is not None:
        stuck = has_proper & ~torch.isfinite(J)
        if stuck.any():
            raise ValueError(
                f"the starting policy is improper at state {model.states[stuck.nonzero()[0, 0]].tolist()}, "
                f"where a proper policy exists: start policy iteration from a proper policy"
            )
    return indices, J


def _iterate(model, policy, improve, max_iterations: int) -> PolicyIterationResult:
    current, J = starting_policy(model, policy)
    history = [Iterate(current, J)]
    for _ in range(max_iterations):
        new = improve(J, current)
        if torch.equal(new, current):
            return PolicyIterationResult(current, J, len(history) - 1, history)
        current, J = new, evaluate_policy(model, new)
        history.append(Iterate(current, J))
    raise RuntimeError(f"policy iteration did not stop within max_iterations={max_iterations}")


def policy_iteration(model, policy=None, max_iterations: int = 1000) -> PolicyIterationResult:
    """Standard PI from `policy` (indices or a callable; by default a proper policy)."""
    return _iterate(model, policy, lambda J, current: greedy(model, J, current), max_iterations)


def multiagent_policy_iteration(model, policy=None, order=None, max_iterations: int = 1000) -> PolicyIterationResult:
    """Multiagent PI (Proposition 2) from `policy`, agents improved in `order` (default 1..m)."""
    return _iterate(model, policy, lambda J, current: one_agent_at_a_time(model, J, current, order), max_iterations)
