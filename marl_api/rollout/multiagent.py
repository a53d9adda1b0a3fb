"""Multiagent (one-agent-at-a-time) rollout, eq. 8, with agent-order optimisation (Section II-E)
and multipass (Section IV-B).

Agent l minimises `Q_mu(x, (u~^1, ..., u~^{l-1}, u^l, mu^{l+1}(x), ..., mu^m(x)))`: `m q` Q-factors
a decision where standard rollout needs `q^m`, and the cost improvement of Proposition 1 holds.
Agent l's candidate `u^l = mu^l(x)` is the joint control `(u~^1, ..., u~^{l-1}, mu^l(x), ...)` that
agent l-1 settled on, whose Q-factor that minimisation computed with the same samples: it carries
over (`q_factors(known=...)`), so a round simulates `m (q - 1) + 1` Q-factors, not `m q`, and
decides exactly as it would by simulating all of them; with the optimised order,
`(q - 1) m (m + 1) / 2 + 1` instead of `q m (m + 1) / 2`.
"""

from __future__ import annotations

import numbers
from collections.abc import Sequence

import torch

from marl_api import validation
from marl_api.rollout.settings import DEFAULTS
from marl_api.rollout.base import RolloutController, argmin_prefer, weighed
from marl_api.rollout.qfactors import Simulated


class MultiagentRollout(RolloutController):
    """`order`: None (1..m), a permutation of the agents, or "optimized" (at each step the
    remaining agent with the smallest Q-factor goes next: (q-1) m(m+1)/2 + 1 Q-factors). `passes=k`
    repeats the round k times, each starting from the previous round's controls."""

    def __init__(self, problem, base_policy, order=DEFAULTS["order"], passes: int = DEFAULTS["passes"], **settings):
        super().__init__(problem, base_policy, **settings)
        m = problem.num_agents
        if order is None:
            order = list(range(m))
        if order != "optimized":
            agents = order.tolist() if isinstance(order, torch.Tensor) else order
            is_permutation = (
                isinstance(agents, Sequence)
                and not isinstance(agents, str)
                and all(isinstance(a, numbers.Integral) and not isinstance(a, bool) for a in agents)
                and sorted(agents) == list(range(m))
            )
            if not is_permutation:
                raise ValueError(f"order must be None, 'optimized' or a permutation of 0..{m - 1}, got {order!r}")
            order = [int(a) for a in agents]
        self.order = order
        self.passes = validation.positive_int("passes", passes)

    def decide(self, x: torch.Tensor, seed: int) -> torch.Tensor:
        return self.decide_with_q_factors(x, seed)[0]

    def decide_with_q_factors(
        self, x: torch.Tensor, seed: int, weigh: bool = False, memo: Simulated | None = None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """`(u~[B, m], Q[B, m, q])`: the decision and, for each agent, the Q-factors of its last
        minimisation (agent l's controls given the agents before it at their rollout controls and
        the agents after it at the base policy's; +inf outside U^l(x)); with `weigh`, as the
        significance rule weighs them (`weighed`). `memo`: the trajectories simulated at `x` with
        `seed` by a controller of the same base policy and Q-factor settings (`Simulated`), read
        where this decision meets their joint controls again."""
        u = self.base_policy(x).clone()
        mask = self.problem.control_mask(x)
        table = torch.full(mask.shape, float("inf"), dtype=torch.float64, device=x.device)
        settled = None
        significance = self.significance if weigh else 0.0
        for _ in range(self.passes):
            round_ = self._optimized_round if self.order == "optimized" else self._round
            settled = round_(x, u, mask, seed, table, settled, significance, memo)
        return u, table

    def _round(self, x, u, mask, seed, table, settled, significance, memo):
        """One agent at a time in `self.order`. `settled[B, n]`: the per-sample costs of the joint
        control `u` so far (None before a decision's first minimisation), which is the next
        agent's candidate `u[:, l]`; returns them after the round's last agent. `table` takes each
        agent's Q-factors weighed under `significance` (`weighed`)."""
        rows = torch.arange(len(x), device=x.device)
        for agent in self.order:
            candidates = self.one_agent_candidates(u.unsqueeze(1), torch.tensor([agent], device=x.device))
            known = None if settled is None else (u[:, agent], settled)
            q = self.q_factors(x, candidates, mask[:, agent], seed, reference=u[:, agent], known=known, memo=memo)
            table[:, agent] = weighed(q, significance)
            u[:, agent] = self.choose(q, u[:, agent])
            settled = q.per_sample[rows, u[:, agent]]
        return settled

    def _optimized_round(self, x, u, mask, seed, table, settled, significance, memo):
        """Section II-E: each step, every remaining agent's q candidates, and the best goes next.
        The remaining agents' current controls all give the joint control `u`: it is simulated
        once (or carried over, `settled`) and its Q-factor copied to the others."""
        q, m = self.problem.num_controls, self.problem.num_agents
        agents, rows = torch.arange(m, device=x.device), torch.arange(len(x), device=x.device)
        done = torch.zeros(len(x), m, dtype=torch.bool, device=x.device)
        for _ in range(m):
            candidates = self.one_agent_candidates(u.unsqueeze(1).expand(-1, m, -1), agents)
            valid = (mask & ~done.unsqueeze(-1)).reshape(len(x), m * q)
            first = (~done).long().argmax(-1)  # ties: keep the current controls, first remaining agent
            current = first * q + u[rows, first]
            # the other remaining agents' current controls, where u itself is a valid candidate
            copies = (~done & (agents != first.unsqueeze(1)) & valid[rows, current].unsqueeze(1)).nonzero()
            copy_index = copies[:, 1] * q + u[copies[:, 0], copies[:, 1]]
            valid[copies[:, 0], copy_index] = False
            known = None if settled is None else (current, settled)
            factors = self.q_factors(x, candidates, valid, seed, reference=current, known=known, memo=memo)
            mean = factors.mean
            mean[copies[:, 0], copy_index] = mean[copies[:, 0], current[copies[:, 0]]]
            row = weighed(factors, significance)  # a copy's stderr is 0: it is the joint control `current`
            pick = argmin_prefer(mean, current)
            agent, control = pick // q, pick % q
            u[rows, agent] = control
            table[rows, agent] = row.view(len(x), m, q)[rows, agent]
            done[rows, agent] = True
            settled = factors.per_sample[rows, pick]  # never a copy: a tie with u keeps `current`
        return settled
