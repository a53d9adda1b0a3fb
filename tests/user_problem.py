"""A problem that is not one of the shipped ones, as a user writes it in a module of their own:
m pickers on a line of `length` cells collect `items` items; each stage a picker stays or steps
left or right, but slips (stays) with probability `slip`; an item is collected when a picker
stands on it; the cost is 1 a stage while an item is left. The tests run it through the whole
product (check_problem, marl-eval, marl-train, marl-export, marl-eval checkpoint=, marl_api.train)
without any change to the library."""
from __future__ import annotations

import itertools

import torch

from marl_api.problems import Problem

STAY, LEFT, RIGHT = 0, 1, 2


class Pickers(Problem):
    num_controls = 3
    discount = 1.0
    state_dtype = torch.long

    def __init__(self, length: int = 8, pickers: int = 2, items: int = 3, slip: float = 0.2):
        self.length, self.num_agents, self.items, self.slip = length, pickers, items, slip
        self.state_shape = (pickers + items,)
        self.disturbance_shape = (pickers,)

    def config(self) -> dict:
        return {"length": self.length, "pickers": self.num_agents, "items": self.items, "slip": self.slip}

    def initial_states(self, n: int, generator: torch.Generator | None = None) -> torch.Tensor:
        return torch.randint(self.length, (n, self.num_agents + self.items), generator=generator)

    def control_mask(self, x: torch.Tensor) -> torch.Tensor:
        return torch.ones(*x.shape[:-1], self.num_agents, self.num_controls, dtype=torch.bool)

    def disturbance_from_uniform(self, uniform: torch.Tensor) -> torch.Tensor:
        return (uniform < self.slip).long()

    def disturbance_support(self):
        values = torch.tensor(list(itertools.product((0, 1), repeat=self.num_agents)), dtype=torch.long)
        slips = values.sum(-1).double()
        return values, self.slip ** slips * (1 - self.slip) ** (self.num_agents - slips)

    def is_terminal(self, x: torch.Tensor) -> torch.Tensor:
        return (x[..., self.num_agents:] < 0).all(-1)

    def step(self, x: torch.Tensor, u: torch.Tensor, w: torch.Tensor):
        m = self.num_agents
        live = ~self.is_terminal(x)
        delta = torch.where(u == LEFT, -1, torch.where(u == RIGHT, 1, 0)) * (1 - w) * live.unsqueeze(-1)
        pickers = (x[..., :m] + delta).clamp(0, self.length - 1)
        items = x[..., m:]
        collected = (items.unsqueeze(-1) == pickers.unsqueeze(-2)).any(-1)
        return torch.cat([pickers, items.masked_fill(collected, -1)], -1), live.to(torch.float32)

    def features(self, x: torch.Tensor) -> torch.Tensor:
        alive = (x[..., self.num_agents:] >= 0).to(torch.float32)
        cells = x.to(torch.float32) / (self.length - 1)
        return torch.cat([cells[..., :self.num_agents], cells[..., self.num_agents:] * alive, alive], -1)

    def base_policy(self):
        return NearestItem(self)


class NearestItem:
    """Each picker steps toward its nearest item left (the left one on a tie), or stays."""

    def __init__(self, problem: Pickers):
        self.problem = problem

    def __call__(self, x: torch.Tensor) -> torch.Tensor:
        m = self.problem.num_agents
        pickers, items = x[..., :m], x[..., m:]
        gap = items.unsqueeze(-2) - pickers.unsqueeze(-1)                      # [*, m, items]
        distance = torch.where(items.unsqueeze(-2) >= 0, gap.abs() * 2 + (gap > 0), 1 << 20)
        target = gap.gather(-1, distance.argmin(-1, keepdim=True)).squeeze(-1)
        done = (items < 0).all(-1, keepdim=True)
        return torch.where(done | (target == 0), STAY, torch.where(target < 0, LEFT, RIGHT))
