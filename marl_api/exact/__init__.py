"""Exact dynamic programming on small finite problems: the oracle that checks the theory.

`TabularModel.from_problem` explores a problem's reachable states; on the model:
`evaluate_policy` (exact, +inf where improper under alpha = 1), `q_factors`, `value_iteration`
(J*), `policy_iteration` (standard), `multiagent_policy_iteration` (Proposition 2),
`reformulated_policy_iteration` (Section IV-E), `standard_rollout` and `multiagent_rollout`
(one improvement of a base policy with exact Q-factors), `is_agent_by_agent_optimal`;
`optimal_policy`, an optimal policy on the states reachable from given ones (the `optimal` controller).
A policy is given as joint-control indices `long[S]` or as any callable policy or controller,
applied to every model state in one batch; `TabularPolicy` makes indices callable again.
"""

from marl_api.exact.evaluation import evaluate_policy, q_factors
from marl_api.exact.improvement import is_agent_by_agent_optimal, multiagent_rollout, standard_rollout
from marl_api.exact.model import TabularModel
from marl_api.exact.optimal import optimal_policy
from marl_api.exact.policy import TabularPolicy, policy_indices
from marl_api.exact.policy_iteration import (
    Iterate,
    PolicyIterationResult,
    multiagent_policy_iteration,
    policy_iteration,
)
from marl_api.exact.reachability import proper_policy, proper_states
from marl_api.exact.reformulated import ReformulatedPolicyIterationResult, reformulated_policy_iteration
from marl_api.exact.value_iteration import ValueIterationResult, value_iteration

__all__ = [
    "TabularModel",
    "TabularPolicy",
    "policy_indices",
    "evaluate_policy",
    "q_factors",
    "proper_states",
    "proper_policy",
    "value_iteration",
    "ValueIterationResult",
    "policy_iteration",
    "multiagent_policy_iteration",
    "Iterate",
    "PolicyIterationResult",
    "reformulated_policy_iteration",
    "ReformulatedPolicyIterationResult",
    "standard_rollout",
    "multiagent_rollout",
    "is_agent_by_agent_optimal",
    "optimal_policy",
]
