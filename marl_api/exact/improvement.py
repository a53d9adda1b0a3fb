"""Policy improvement with exact Q-factors: standard (eq. 5, all joint controls at once) and
multiagent (eqs. 8 and 14, one agent at a time), at every model state in one batch.

Ties go to the current policy's control (the rule of Proposition 2 and of the rollout
controllers); Q-factors within `TIE_TOLERANCE` (relative) of the minimum count as ties, so that
rounding in the linear solves does not break them.
"""

from __future__ import annotations

import torch

from marl_api.exact.evaluation import evaluate_policy, q_factors
from marl_api.exact.policy import policy_indices
from marl_api.rollout.base import argmin_prefer

TIE_TOLERANCE = 1e-9


def greedy(model, J: torch.Tensor, current: torch.Tensor) -> torch.Tensor:
    """Standard policy improvement: `argmin over u in U(x)` of `Q(x, u)` (eq. 5)."""
    return argmin_prefer(q_factors(model, J), current, TIE_TOLERANCE)


def one_agent_q_factors(model, Q: torch.Tensor, u: torch.Tensor, agent: int) -> torch.Tensor:
    """`[S, q]`: `Q(x, u)` with agent `agent`'s component of `u[S, m]` replaced by each control."""
    candidates = u.unsqueeze(1).repeat(1, model.num_controls, 1)
    candidates[:, :, agent] = torch.arange(model.num_controls)
    return Q.gather(1, model.joint_index(candidates))


def one_agent_at_a_time(model, J: torch.Tensor, current: torch.Tensor, order=None) -> torch.Tensor:
    """Multiagent policy improvement (eq. 14): in `order`, each agent minimises its own component,
    the agents before it at their new controls, the agents after it at the current policy's."""
    order = list(range(model.num_agents)) if order is None else [int(a) for a in order]
    if sorted(order) != list(range(model.num_agents)):
        raise ValueError(f"order must be a permutation of 0..{model.num_agents - 1}, got {order!r}")
    Q = q_factors(model, J)
    u = model.joint[current].clone()
    for agent in order:
        u[:, agent] = argmin_prefer(one_agent_q_factors(model, Q, u, agent), u[:, agent], TIE_TOLERANCE)
    return model.joint_index(u)


def standard_rollout(model, base_policy) -> torch.Tensor:
    """`long[S]`: the standard rollout policy of `base_policy` (eq. 5) with exact Q-factors."""
    base = policy_indices(model, base_policy)
    return greedy(model, evaluate_policy(model, base), base)


def multiagent_rollout(model, base_policy, order=None) -> torch.Tensor:
    """`long[S]`: the multiagent rollout policy of `base_policy` (eq. 8) with exact Q-factors,
    the exact expectation over the disturbance support in place of Monte Carlo."""
    base = policy_indices(model, base_policy)
    return one_agent_at_a_time(model, evaluate_policy(model, base), base, order)


def is_agent_by_agent_optimal(model, policy) -> bool:
    """True when no single agent can lower `Q_mu(x, mu(x))` by changing its own component at any
    state (Section IV-C: `mu` is in `M_mu(J_mu)` with ties to mu)."""
    indices = policy_indices(model, policy)
    Q = q_factors(model, evaluate_policy(model, indices))
    u = model.joint[indices]
    live = ~model.terminal
    for agent in range(model.num_agents):
        best = argmin_prefer(one_agent_q_factors(model, Q, u, agent), u[:, agent], TIE_TOLERANCE)
        if (best != u[:, agent])[live].any():
            return False
    return True
