"""The tabular model of a small problem.

`TabularModel.from_problem` explores the states reachable from given initial states with the
problem's own batched `step`, applying every joint control `u = (u^1, ..., u^m)` (all `q^m` of
them; those outside `U(x) = U^1(x) x ... x U^m(x)` are marked invalid and not applied) under every
disturbance of the finite support. Exploration runs layer by layer: a layer's new states are
stepped in batches of at most `max_batch` transitions, and the next states are matched to
indices through a dictionary keyed by the bytes of each state.

The result is the finite MDP of Section IV: transition `x -> next_state[x, u, w]` with probability
`prob[w]` at cost `cost[x, u, w]`, discount alpha. Terminal states are absorbing and cost-free.
"""

from __future__ import annotations

import itertools

import numpy as np
import torch

from marl_api import validation


class TabularModel:
    """States `[S, *state_shape]`, `next_state long[S, U, W]`, `cost float64[S, U, W]`,
    `prob float64[W]`, `valid bool[S, U]`, `terminal bool[S]`, `discount`, and the joint control
    table `joint long[U, m]` (lexicographic, agent 1 the most significant digit)."""

    def __init__(self, states, next_state, cost, prob, valid, terminal, discount, joint, num_controls, index):
        self.states = states
        self.next_state = next_state
        self.cost = cost
        self.prob = prob
        self.valid = valid
        self.terminal = terminal
        self.discount = float(discount)
        self.joint = joint
        self.num_agents = joint.shape[1]
        self.num_controls = num_controls
        self._index = index

    @property
    def num_states(self) -> int:
        return len(self.states)

    @classmethod
    def from_problem(
        cls, problem, initial_states: torch.Tensor, max_states: int = 200_000, max_batch: int = 1 << 18
    ) -> "TabularModel":
        """Explore the states reachable from `initial_states[n, *state_shape]` under every joint
        control and every disturbance of `problem.disturbance_support()`."""
        max_states = validation.positive_int("max_states", max_states)
        max_batch = validation.positive_int("max_batch", max_batch)
        support = problem.disturbance_support()
        if support is None:
            raise ValueError(f"{problem!r} has no finite disturbance support: exact DP needs one")
        values, prob = support
        m, q = problem.num_agents, problem.num_controls
        joint = torch.tensor(list(itertools.product(range(q), repeat=m)), dtype=torch.long).reshape(q**m, m)
        U, W = len(joint), len(prob)
        state_ndim = len(problem.state_shape)
        x0 = torch.as_tensor(initial_states).to(problem.state_dtype)
        if x0.dim() != state_ndim + 1 or tuple(x0.shape[1:]) != tuple(problem.state_shape):
            raise ValueError(
                f"initial_states must have shape [n, {', '.join(map(str, problem.state_shape))}], got {tuple(x0.shape)}"
            )

        index: dict[bytes, int] = {}
        frontier, _ = _register(index, x0, max_states)
        layers, next_rows, cost_rows, valid_rows, terminal_rows = [], [], [], [], []
        chunk = max(1, max_batch // (U * W))
        layer_start = 0
        while len(frontier):
            layers.append(frontier)
            found = []
            for start in range(0, len(frontier), chunk):
                x = frontier[start : start + chunk]
                nxt, cost, valid, terminal, new = _expand(
                    problem, x, joint, values, index, layer_start + start, max_states
                )
                next_rows.append(nxt)
                cost_rows.append(cost)
                valid_rows.append(valid)
                terminal_rows.append(terminal)
                found.append(new)
            layer_start += len(frontier)
            frontier = torch.cat(found)
        return cls(
            torch.cat(layers),
            torch.cat(next_rows),
            torch.cat(cost_rows),
            prob.to(torch.float64),
            torch.cat(valid_rows),
            torch.cat(terminal_rows),
            problem.discount,
            joint,
            q,
            index,
        )

    def index_of(self, x: torch.Tensor) -> torch.Tensor:
        """`long[*batch]`: the model index of each state of `x[*batch, *state_shape]`."""
        state_ndim = self.states.dim() - 1
        batch = x.shape[: x.dim() - state_ndim]
        flat = x.to(self.states.dtype).reshape(-1, *self.states.shape[1:])
        keys = _keys(flat)
        found = [self._index.get(k, -1) for k in keys]
        missing = [i for i, f in enumerate(found) if f < 0]
        if missing:
            raise KeyError(
                f"state {flat[missing[0]].tolist()} is not in the model (not reachable from its initial states)"
            )
        return torch.tensor(found, dtype=torch.long, device=x.device).reshape(batch)

    def joint_index(self, u: torch.Tensor) -> torch.Tensor:
        """`long[*batch]`: the index in `joint` of each joint control `u[*batch, m]`."""
        q, m = self.num_controls, self.num_agents
        if u.shape[-1] != m or ((u < 0) | (u >= q)).any():
            raise ValueError(f"joint controls must have {m} components in [0, {q}), got shape {tuple(u.shape)}")
        return (u.long() * q ** torch.arange(m - 1, -1, -1)).sum(-1)

    def __repr__(self) -> str:
        return (
            f"TabularModel(states={self.num_states}, joint_controls={len(self.joint)}, "
            f"disturbances={len(self.prob)}, discount={self.discount})"
        )


def _keys(x: torch.Tensor) -> list[bytes]:
    rows = np.ascontiguousarray(x.flatten(1).numpy())
    return [r.tobytes() for r in rows]


def _register(index: dict, x: torch.Tensor, max_states: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Number the states of `x` not yet in `index`; return them (first occurrences, in order)
    and the index of every row of `x`."""
    new, ids = [], []
    for i, k in enumerate(_keys(x)):
        j = index.get(k)
        if j is None:
            j = index[k] = len(index)
            new.append(i)
        ids.append(j)
    if len(index) > max_states:
        raise ValueError(
            f"more than max_states={max_states} states are reachable: the problem is too large "
            f"for exact DP (raise max_states if memory allows)"
        )
    return x[new], torch.tensor(ids, dtype=torch.long)


def _expand(problem, x, joint, values, index, first, max_states):
    """Transitions of the states `x` (model indices `first, first + 1, ...`) under every valid
    joint control and disturbance; the next states not seen before are numbered and returned."""
    n, (U, m), W = len(x), joint.shape, len(values)
    terminal = problem.is_terminal(x)
    valid = problem.control_mask(x)[:, torch.arange(m), joint].all(-1)  # [n, U]
    lost = ~terminal & ~valid.any(-1)
    if lost.any():
        raise ValueError(
            f"state {x[lost.nonzero()[0, 0]].tolist()} is not terminal and has no admissible joint control"
        )
    nxt = torch.arange(first, first + n)[:, None, None].expand(n, U, W).clone()  # terminal, invalid: stay
    cost = torch.zeros(n, U, W, dtype=torch.float64)
    pairs = (valid & ~terminal[:, None]).nonzero()
    xs = x[pairs[:, 0]].repeat_interleave(W, dim=0)
    us = joint[pairs[:, 1]].repeat_interleave(W, dim=0)
    ws = values.repeat(len(pairs), *([1] * (values.dim() - 1)))
    y, g = problem.step(xs, us, ws)
    found, ids = _register(index, y, max_states)
    nxt[pairs[:, 0], pairs[:, 1]] = ids.reshape(len(pairs), W)
    cost[pairs[:, 0], pairs[:, 1]] = g.to(torch.float64).reshape(len(pairs), W)
    return nxt, cost, valid, terminal, found
