"""A random finite multiagent MDP behind the `Problem` contract, for property tests of exact DP.

States 0..n-1 and a terminal state n (`long[1]`); m agents with q controls each and random
state-dependent control sets U^l(x); a disturbance w in 0..W-1 with random probabilities; random
next states and integer stage costs >= 1 per (state, joint control, disturbance). The base policy
is a random admissible joint control at each state. Under alpha = 1 the base policy's transition
under w = 0 is to the terminal state, so the base policy is proper, while other policies may
cycle (improper, of infinite cost).
"""

from __future__ import annotations

import torch

from marl_api.problems.base import Problem


class RandomMDP(Problem):
    state_shape = (1,)
    disturbance_shape = ()

    def __init__(
        self, states: int, agents: int, controls: int, disturbances: int, discount: float, generator: torch.Generator
    ):
        n, m, q, W = states, agents, controls, disturbances
        self.num_states, self.num_agents, self.num_controls, self.discount = n, m, q, discount
        keys = torch.rand(n + 1, m, q, generator=generator)
        self.mask = keys <= keys.amin(-1, keepdim=True) + 0.5  # at least one admissible control an agent
        self.probs = torch.rand(W, generator=generator, dtype=torch.float64) + 0.1
        self.probs /= self.probs.sum()
        self.next = torch.randint(n + 1, (n + 1, q**m, W), generator=generator)
        self.costs = torch.randint(1, 4, (n + 1, q**m, W), generator=generator).to(torch.float32)
        self.next[n], self.costs[n] = n, 0.0
        admissible = torch.multinomial(self.mask.reshape(-1, q).float(), 1, generator=generator).reshape(n + 1, m)
        self.base = admissible
        if discount == 1.0:
            self.next[torch.arange(n + 1), self._index(admissible), 0] = n

    def _index(self, u: torch.Tensor) -> torch.Tensor:
        return (u * self.num_controls ** torch.arange(self.num_agents - 1, -1, -1)).sum(-1)

    def initial_states(self, n: int, generator: torch.Generator | None = None) -> torch.Tensor:
        return torch.arange(self.num_states).unsqueeze(1)

    def control_mask(self, x: torch.Tensor) -> torch.Tensor:
        return self.mask[x[..., 0]]

    def disturbance_from_uniform(self, uniform: torch.Tensor) -> torch.Tensor:
        edges = self.probs.cumsum(0)[:-1].to(torch.float32)
        return torch.bucketize(uniform, edges, right=True)

    def disturbance_support(self):
        return torch.arange(len(self.probs)), self.probs

    def is_terminal(self, x: torch.Tensor) -> torch.Tensor:
        return x[..., 0] == self.num_states

    def step(self, x: torch.Tensor, u: torch.Tensor, w: torch.Tensor):
        s, a = x[..., 0], self._index(u)
        return self.next[s, a, w].unsqueeze(-1), self.costs[s, a, w]

    def features(self, x: torch.Tensor) -> torch.Tensor:
        return x.to(torch.float32)

    def base_policy(self):
        return lambda x: self.base[x[..., 0]]

    def config(self) -> dict:
        return {
            "name": "random_mdp",
            "states": self.num_states,
            "agents": self.num_agents,
            "controls": self.num_controls,
            "disturbances": len(self.probs),
            "discount": self.discount,
        }
