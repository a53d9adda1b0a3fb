"""Value iteration: `J_{k+1}(x) = min over u in U(x) of Q_{J_k}(x, u)`, converging to the optimal
cost J* (Bellman's equation `J* = T J*`, Section IV).

Under alpha = 1 (stochastic shortest path) the iteration starts from 0 at the states where some
policy is proper and +inf elsewhere (no policy terminates from those: J* is infinite there), and
converges under the SSP assumption that every improper policy has infinite cost.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import torch

from marl_api.exact.evaluation import q_factors
from marl_api.exact.improvement import TIE_TOLERANCE
from marl_api.rollout.base import argmin_prefer
from marl_api.exact.reachability import proper_policy


@dataclass
class ValueIterationResult:
    policy: torch.Tensor  # long[S]: greedy with respect to J (an optimal policy)
    J: torch.Tensor  # float64[S]: the optimal cost J*
    iterations: int
    residuals: list[float] = field(default_factory=list)  # max |J_{k+1} - J_k| of each sweep


def value_iteration(model, tolerance: float = 1e-10, max_iterations: int = 100_000) -> ValueIterationResult:
    """Iterate until `max |J_{k+1} - J_k| <= tolerance * (1 + max |J_k|)` over the finite entries."""
    J = torch.zeros(model.num_states, dtype=torch.float64)
    if model.discount == 1.0:
        has_proper, _ = proper_policy(model)
        J[~has_proper] = float("inf")
    finite = torch.isfinite(J)
    residuals = []
    for k in range(1, max_iterations + 1):
        Q = q_factors(model, J)
        new = Q.amin(-1)
        new[model.terminal] = 0.0
        change = float((new[finite] - J[finite]).abs().max()) if finite.any() else 0.0
        residuals.append(change)
        scale = 1.0 + (float(new[finite].abs().max()) if finite.any() else 0.0)
        J = new
        if change <= tolerance * scale:
            lowest = torch.zeros(model.num_states, dtype=torch.long)
            return ValueIterationResult(argmin_prefer(q_factors(model, J), lowest, TIE_TOLERANCE), J, k, residuals)
    raise RuntimeError(
        f"value iteration did not converge within max_iterations={max_iterations} (last change {residuals[-1]:.3g})"
    )
