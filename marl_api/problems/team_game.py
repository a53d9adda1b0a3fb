"""Team games: one state, one stage, a cost table over joint controls (Examples 3, 5, 6).

The state is `long[1]`: 0 before the agents act, 1 (terminal) after. Applying `u` at state 0 costs
`costs[u^1, ..., u^m]`, so the cost of a policy is the table entry of its joint control.
"""

from __future__ import annotations

import numbers
from collections.abc import Sequence

import torch

from marl_api.policies.base import ConstantPolicy
from marl_api import validation
from marl_api.problems.base import Problem


class TeamGame(Problem):
    """A one-stage game: `costs`, a nested list of shape (q,) * m, and the base joint control."""

    discount = 1.0
    state_shape = (1,)
    disturbance_shape = ()

    def __init__(self, costs, base: Sequence[int] | None = None):
        table = torch.as_tensor(costs, dtype=torch.float32)
        if table.dim() < 1 or any(s != table.shape[0] for s in table.shape) or table.shape[0] < 1:
            raise ValueError(f"costs must be a table of shape (q,) * m with q >= 1, got shape {tuple(table.shape)}")
        if not torch.isfinite(table).all():
            raise ValueError(f"costs must be finite, got {costs!r}")
        self.costs = table
        self.num_agents = table.dim()
        self.num_controls = table.shape[0]
        if base is None:
            base = [0] * self.num_agents
        base = base.tolist() if isinstance(base, torch.Tensor) else list(base)
        if len(base) != self.num_agents or any(
            isinstance(b, bool) or not isinstance(b, numbers.Integral) or not 0 <= b < self.num_controls for b in base
        ):
            raise ValueError(f"base must hold {self.num_agents} controls in [0, {self.num_controls}), got {base!r}")
        self.base = [int(b) for b in base]

    @classmethod
    def random(cls, agents: int, controls: int, generator: torch.Generator | None = None, levels: int = 4):
        """A game with integer costs in [0, levels) (ties are common, which tests the tie rules)."""
        agents = validation.positive_int("agents", agents)
        controls = validation.positive_int("controls", controls)
        levels = validation.positive_int("levels", levels)
        costs = torch.randint(levels, (controls,) * agents, generator=generator)
        base = torch.randint(controls, (agents,), generator=generator)
        return cls(costs, base=base.tolist())

    def config(self) -> dict:
        return {"name": "team_game", "costs": self.costs.tolist(), "base": self.base}

    def initial_states(self, n: int, generator: torch.Generator | None = None) -> torch.Tensor:
        return torch.zeros(validation.positive_int("n", n), 1, dtype=torch.long)

    def control_mask(self, x: torch.Tensor) -> torch.Tensor:
        return torch.ones(*x.shape[:-1], self.num_agents, self.num_controls, dtype=torch.bool, device=x.device)

    def disturbance_from_uniform(self, uniform: torch.Tensor) -> torch.Tensor:
        return torch.zeros(uniform.shape, dtype=torch.long, device=uniform.device)

    def disturbance_support(self):
        return torch.zeros(1, dtype=torch.long, device=self.device), torch.ones(
            1, dtype=torch.float64, device=self.device
        )

    def is_terminal(self, x: torch.Tensor) -> torch.Tensor:
        return x[..., 0] == 1

    def step(self, x: torch.Tensor, u: torch.Tensor, w: torch.Tensor):
        validation.step_controls(self, x, u)
        index = u[..., 0]
        for l in range(1, self.num_agents):
            index = index * self.num_controls + u[..., l]
        cost = torch.where(self.is_terminal(x), 0.0, self.costs.reshape(-1)[index])
        return torch.ones_like(x), cost

    def features(self, x: torch.Tensor) -> torch.Tensor:
        return x.to(torch.float32)

    def base_policy(self) -> ConstantPolicy:
        return ConstantPolicy(self.base)

    def __repr__(self) -> str:
        return f"TeamGame(costs={self.costs.tolist()}, base={self.base})"
