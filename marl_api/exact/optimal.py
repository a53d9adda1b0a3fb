"""The `optimal` controller: an optimal policy by exact DP (`marl_api.exact`), as a tabular policy.

The model holds the states reachable from the evaluation's initial states under every joint
control and disturbance, so every state an evaluation episode visits is in it. Value iteration
gives J*; its greedy policy (ties to the lowest joint control) is kept when its exact cost is J*.
Under alpha = 1 a greedy policy can also tie with a cost-free cycle that never terminates (with
the `moves` stage cost, every spider staying put costs 0); policy iteration from a proper policy
then gives an optimal policy that terminates. Exact DP runs on the CPU (its model is a table of
states keyed by their bytes), on the CPU copy of a problem that lives on a GPU; the policy it gives
answers on the device of the states it is asked about.
"""

from __future__ import annotations

import torch

from marl_api.exact.evaluation import evaluate_policy
from marl_api.exact.model import TabularModel
from marl_api.exact.policy import TabularPolicy
from marl_api.exact.policy_iteration import policy_iteration
from marl_api.exact.value_iteration import value_iteration


def optimal_policy(problem, initial_states: torch.Tensor, max_states: int = 200_000) -> TabularPolicy:
    """An optimal policy at every state reachable from `initial_states`; a ValueError when more
    than `max_states` states are reachable or the disturbance support is too large."""
    with torch.device("cpu"):
        model = TabularModel.from_problem(
            getattr(problem, "host", problem), initial_states.cpu(), max_states=max_states
        )
        optimum = value_iteration(model)
        if torch.allclose(evaluate_policy(model, optimum.policy), optimum.J, rtol=1e-6, atol=1e-6, equal_nan=False):
            return TabularPolicy(model, optimum.policy)
        return TabularPolicy(model, policy_iteration(model).policy)
