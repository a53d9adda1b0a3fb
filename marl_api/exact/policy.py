"""Policies on a tabular model: joint-control indices `long[S]`, one per model state.

Exact DP takes a policy in either form: indices, or any callable `policy(x) -> long[B, m]` (a
heuristic, a network, or a controller such as `MultiagentRollout`, which is then applied to every
model state in one batch and so evaluated exactly as the policy it defines). `TabularPolicy` turns
indices back into a callable, so that an exact result (an optimal policy, say) can serve as a base
or signaling policy.
"""

from __future__ import annotations

import torch


def policy_indices(model, policy) -> torch.Tensor:
    """`long[S]` joint-control indices of `policy` at every model state; refuses a control outside
    `U(x)` at a non-terminal state."""
    if callable(policy):
        indices = model.joint_index(policy(model.states))
    else:
        indices = torch.as_tensor(policy, dtype=torch.long)
        if indices.shape != (model.num_states,):
            raise ValueError(
                f"a policy given as indices must have shape [{model.num_states}], got {tuple(indices.shape)}"
            )
        if ((indices < 0) | (indices >= len(model.joint))).any():
            raise ValueError(f"joint-control indices must lie in [0, {len(model.joint)})")
    bad = ~model.valid[torch.arange(model.num_states), indices] & ~model.terminal
    if bad.any():
        s = int(bad.nonzero()[0, 0])
        raise ValueError(
            f"the policy applies {model.joint[indices[s]].tolist()} at state {model.states[s].tolist()}, "
            f"outside its control set U(x)"
        )
    return indices


class TabularPolicy:
    """`policy(x) -> long[*batch, m]`: the joint controls `model.joint[indices]` at model states."""

    def __init__(self, model, indices):
        self.model = model
        self.indices = policy_indices(model, indices)

    def __call__(self, x: torch.Tensor, generator: torch.Generator | None = None) -> torch.Tensor:
        return self.model.joint[self.indices[self.model.index_of(x.cpu())]].to(x.device)

    def __repr__(self) -> str:
        return f"TabularPolicy({self.model!r})"
