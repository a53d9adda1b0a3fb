"""Policy iteration on the reformulated problem (Section IV-E, eqs. 20-22, Fig. 6).

In the reformulated problem the agents choose one after another within a stage: from x agent 1
goes to (x, u^1) at no cost, agent 2 to (x, u^1, u^2), ..., and agent m's choice completes u and
makes the transition of the original problem. A policy is `mu_1(x), mu_2(x, u^1), ...,
mu_m(x, u^1, ..., u^{m-1})` (eq. 20): agent l sees the controls already chosen at this stage.
Here component l (0-based) is a table `long[S, q^l]` indexed by the state and the prefix
`(u^1, ..., u^l)` read as a base-q number. Each improvement (eq. 22) is standard policy
improvement on the reformulated problem, one control component at a time, so this PI converges
to an optimal policy; the original problem's policy is recovered by successive substitution.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import torch

from marl_api.exact.evaluation import evaluate_policy, q_factors
from marl_api.exact.improvement import TIE_TOLERANCE
from marl_api.rollout.base import argmin_prefer
from marl_api.exact.policy_iteration import Iterate, starting_policy


@dataclass
class ReformulatedPolicyIterationResult:
    components: list[torch.Tensor]  # component l: long[S, q^l], the control of agent l+1 given the prefix
    policy: torch.Tensor  # long[S]: the joint control they choose (successive substitution)
    J: torch.Tensor  # float64[S]: its cost at the original states
    iterations: int  # improvements that changed some component
    history: list[Iterate] = field(default_factory=list)  # substituted policy and cost of each iterate


def substitute(model, components: list[torch.Tensor]) -> torch.Tensor:
    """`long[S]`: `u^1 = mu_1(x)`, `u^2 = mu_2(x, u^1)`, ... as joint-control indices."""
    prefix = torch.zeros(model.num_states, dtype=torch.long)
    for table in components:
        prefix = prefix * model.num_controls + table.gather(1, prefix[:, None]).squeeze(1)
    return prefix


def prefix_costs(model, components: list[torch.Tensor], J: torch.Tensor) -> list[torch.Tensor]:
    """Eq. 21: `costs[l][x, prefix]`, the cost-to-go at the reformulated state
    `(x, u^1, ..., u^l)` for l = 1..m (`costs[m - 1]` is the Q-factor of the full control)."""
    q = model.num_controls
    costs = [q_factors(model, J)]
    for l in range(model.num_agents - 1, 0, -1):
        choice = torch.arange(q**l) * q + components[l]
        costs.insert(0, costs[0].gather(1, choice))
    return costs


def reformulated_policy_iteration(model, policy=None, max_iterations: int = 1000) -> ReformulatedPolicyIterationResult:
    """PI on the reformulated problem from `policy`, each component `mu_l(x, u^1..u^{l-1}) = mu_l(x)`
    to start (indices or a callable; by default a proper policy)."""
    q, m = model.num_controls, model.num_agents
    indices, J = starting_policy(model, policy)
    u = model.joint[indices]
    components = [u[:, l, None].expand(-1, q**l).clone() for l in range(m)]
    history = [Iterate(indices, J)]
    for _ in range(max_iterations):
        costs = prefix_costs(model, components, J)
        new = [
            argmin_prefer(costs[l].reshape(-1, q), table.reshape(-1), TIE_TOLERANCE).reshape(table.shape)
            for l, table in enumerate(components)
        ]
        if all(torch.equal(a, b) for a, b in zip(new, components)):
            return ReformulatedPolicyIterationResult(components, history[-1].policy, J, len(history) - 1, history)
        components = new
        indices = substitute(model, components)
        J = evaluate_policy(model, indices)
        history.append(Iterate(indices, J))
    raise RuntimeError(f"policy iteration did not stop within max_iterations={max_iterations}")
