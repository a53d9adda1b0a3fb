"""Which states terminate with probability 1: proper policies (alpha = 1, Section IV and
Bertsekas's stochastic shortest path theory).

A policy is proper at x when, started at x, it reaches the terminal states with probability 1.
Under alpha = 1 an improper policy is given infinite cost (the SSP convention: every cycle that
avoids termination costs something), so exact evaluation must first find the proper states.
Both questions are graph searches in the transition graph (edges of positive probability),
done with `scipy.sparse.csgraph` breadth-first search from a virtual node.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
import torch
from scipy.sparse.csgraph import breadth_first_order


def reach(num_states: int, source: torch.Tensor, target: torch.Tensor, goal: torch.Tensor):
    """States with a path along the edges `source[e] -> target[e]` to a state of `goal bool[S]`,
    and for each such state the next state of one shortest path (-1 for goal and other states)."""
    goals = goal.nonzero().squeeze(1).numpy()
    virtual = num_states
    rows = np.concatenate([target.numpy(), np.full(len(goals), virtual)])  # reversed edges
    cols = np.concatenate([source.numpy(), goals])
    graph = sp.csr_matrix((np.ones(len(rows), dtype=np.int8), (rows, cols)), shape=(num_states + 1, num_states + 1))
    order, predecessor = breadth_first_order(graph, virtual, directed=True, return_predecessors=True)
    reached = np.zeros(num_states + 1, dtype=bool)
    reached[order] = True
    toward = predecessor[:num_states].astype(np.int64)
    toward[(toward == virtual) | (toward < 0)] = -1
    return torch.from_numpy(reached[:num_states]), torch.from_numpy(toward)


def _policy_edges(model, indices: torch.Tensor):
    S = model.num_states
    nxt = model.next_state[torch.arange(S), indices]  # [S, W]
    positive = (model.prob > 0).expand(S, -1)
    return torch.arange(S)[:, None].expand_as(nxt)[positive], nxt[positive]


def proper_states(model, indices: torch.Tensor) -> torch.Tensor:
    """`bool[S]`: the states from which the policy `indices[S]` terminates with probability 1.

    In a finite chain that holds exactly when no state reachable from x is cut off from
    termination."""
    source, target = _policy_edges(model, indices)
    can_terminate, _ = reach(model.num_states, source, target, model.terminal)
    improper, _ = reach(model.num_states, source, target, ~can_terminate)
    return ~improper


def proper_policy(model) -> tuple[torch.Tensor, torch.Tensor]:
    """`(has_proper bool[S], indices long[S])`: the states from which some policy terminates with
    probability 1, and one policy that does from all of them.

    The almost-sure reachability fixed point: keep the controls that stay inside the current set
    with probability 1, shrink the set to the states that can still reach termination with them,
    repeat. In the final set, stepping toward the terminal states along a shortest path of
    positive probability is proper."""
    S, U, W = model.next_state.shape
    positive = model.prob > 0
    inside = torch.ones(S, dtype=torch.bool)
    while True:
        safe = model.valid & inside[:, None] & (inside[model.next_state] | ~positive).all(-1)
        s, u, w = (safe[:, :, None] & positive).nonzero(as_tuple=True)
        reached, toward = reach(S, s, model.next_state[s, u, w], model.terminal)
        reached |= model.terminal
        if torch.equal(reached, inside):
            break
        inside = reached
    step_toward = safe & ((model.next_state == toward[:, None, None]) & positive).any(-1)
    choice = torch.where(step_toward.any(-1), step_toward.long().argmax(-1), model.valid.long().argmax(-1))
    return inside, choice
