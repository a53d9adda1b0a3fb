"""Exact policy evaluation and exact Q-factors on a tabular model.

`evaluate_policy` solves the linear system `J_mu = g_mu + alpha P_mu J_mu` (Bellman's equation
for mu, `T_mu J_mu = J_mu` of Section IV-C) with `scipy.sparse`; under alpha = 1 it first finds
the states where mu is improper and gives them infinite cost. `q_factors` is
`Q(x, u) = E{ g(x, u, w) + alpha J(f(x, u, w)) }` for every state and joint control.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla
import torch

from marl_api.exact.policy import policy_indices
from marl_api.exact.reachability import proper_states


def evaluate_policy(model, policy) -> torch.Tensor:
    """`float64[S]`: the cost J_mu of `policy` (indices or a callable, see `policy_indices`) at
    every model state; +inf where the policy is improper under alpha = 1."""
    indices = policy_indices(model, policy)
    S = model.num_states
    rows = torch.arange(S)
    nxt = model.next_state[rows, indices]  # [S, W]
    g = (model.cost[rows, indices] * model.prob).sum(-1)
    J = torch.zeros(S, dtype=torch.float64)
    if model.discount == 1.0:
        J[~proper_states(model, indices)] = float("inf")
    solve = torch.isfinite(J) & ~model.terminal
    n = int(solve.sum())
    if n == 0:
        return J
    local = torch.full((S,), -1, dtype=torch.long)
    local[solve] = torch.arange(n)
    # along a transition of positive probability a solved state leads to a solved or a terminal
    # state (J = 0 there), so the system involves the solved states only
    i, w = (solve[:, None] & (model.prob > 0)).nonzero(as_tuple=True)
    y = nxt[i, w]
    inner = ~model.terminal[y]
    P = sp.csr_matrix((model.prob[w[inner]].numpy(), (local[i[inner]].numpy(), local[y[inner]].numpy())), shape=(n, n))
    A = (sp.identity(n, format="csr") - model.discount * P).tocsc()
    J[solve] = torch.from_numpy(np.atleast_1d(spla.spsolve(A, g[solve].numpy())))
    return J


def q_factors(model, J: torch.Tensor) -> torch.Tensor:
    """`float64[S, U]`: `Q(x, u) = sum_w p(w) (g(x, u, w) + alpha J(next(x, u, w)))`; +inf for
    controls outside U(x)."""
    terms = model.prob * (model.cost + model.discount * J[model.next_state])
    Q = torch.where(model.prob > 0, terms, 0.0).sum(-1)
    return Q.masked_fill(~model.valid, float("inf"))
