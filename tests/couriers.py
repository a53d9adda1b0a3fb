"""A team problem the library does not ship, written as a user would after docs/extending.md:
couriers on a grid carry packages to a depot. The trainer's defaults are checked on it
(tests/test_defaults_elsewhere.py, scripts/defaults_table.py), so that they are not tuned to
the problems that are shipped.

m couriers on a `size` x `size` grid carry `packages` packages, one at a time, to the depot in
the corner (0, 0). Each stage a courier stays or moves one cell (up, down, left, right), but
slips (stays where it is) with probability `slip`; an empty courier on a waiting package's cell
picks it up (the lowest-numbered courier first), a loaded courier on the depot delivers. The
shared cost is `cost` a stage until every package is delivered (1 by default; another value is
the same problem in other units).

State (long): the couriers' rows and columns `[2m]`, their loads `[m]` (1 while carrying), the
packages' rows and columns `[2P]` (-1, -1 once picked up).
"""

from __future__ import annotations

import itertools

import torch

from marl_api.problems import Problem
from marl_api.problems.scene import Scene

STAY, UP, DOWN, LEFT, RIGHT = range(5)
MOVES = torch.tensor([[0, 0], [-1, 0], [1, 0], [0, -1], [0, 1]])


class Couriers(Problem):
    num_controls = 5
    discount = 1.0
    state_dtype = torch.long

    def __init__(self, size: int = 5, couriers: int = 3, packages: int = 4, slip: float = 0.1, cost: float = 1.0):
        self.size, self.num_agents, self.packages, self.slip, self.cost = size, couriers, packages, slip, cost
        self.state_shape = (3 * couriers + 2 * packages,)
        self.disturbance_shape = (couriers,)
        self.moves = MOVES.clone()  # an attribute: `to(device)` moves it with the problem

    def config(self) -> dict:
        return {
            "size": self.size,
            "couriers": self.num_agents,
            "packages": self.packages,
            "slip": self.slip,
            "cost": self.cost,
        }

    def parts(self, x):
        m = self.num_agents
        where = x[..., : 2 * m].unflatten(-1, (m, 2))
        return where, x[..., 2 * m : 3 * m], x[..., 3 * m :].unflatten(-1, (self.packages, 2))

    def initial_states(self, n, generator=None):
        couriers = torch.zeros(n, 2 * self.num_agents, dtype=torch.long)
        loads = torch.zeros(n, self.num_agents, dtype=torch.long)
        packages = torch.randint(self.size, (n, 2 * self.packages), generator=generator)
        return torch.cat([couriers, loads, packages], -1)

    def control_mask(self, x):
        where, _, _ = self.parts(x)
        after = where.unsqueeze(-2) + self.moves
        return ((after >= 0) & (after < self.size)).all(-1)

    def disturbance_from_uniform(self, uniform):
        return (uniform < self.slip).long()

    def disturbance_support(self):
        values = torch.tensor(
            list(itertools.product((0, 1), repeat=self.num_agents)), dtype=torch.long, device=self.device
        )
        slips = values.sum(-1).double()
        return values, self.slip**slips * (1 - self.slip) ** (self.num_agents - slips)

    def is_terminal(self, x):
        _, loads, packages = self.parts(x)
        return (packages[..., 0] < 0).all(-1) & (loads == 0).all(-1)

    def step(self, x, u, w):
        live = ~self.is_terminal(x)
        where, loads, packages = (part.clone() for part in self.parts(x))
        moving = (live.unsqueeze(-1) & (w == 0)).unsqueeze(-1)
        where = torch.where(moving, where + self.moves[u], where).clamp(0, self.size - 1)
        loads = torch.where((where == 0).all(-1), 0, loads)
        for l in range(self.num_agents):
            here = (packages == where[..., l : l + 1, :]).all(-1) & (loads[..., l : l + 1] == 0)
            first = here & (here.cumsum(-1) == 1)
            packages = packages.masked_fill(first.unsqueeze(-1), -1)
            loads[..., l] = torch.where(first.any(-1), 1, loads[..., l])
        state = torch.cat([where.flatten(-2), loads, packages.flatten(-2)], -1)
        return state, live.to(torch.float32) * self.cost

    def features(self, x):
        where, loads, packages = self.parts(x)
        waiting = (packages[..., 0] >= 0).to(torch.float32)
        cells = packages.clamp(min=0).to(torch.float32) / (self.size - 1)
        return torch.cat(
            [where.flatten(-2).to(torch.float32) / (self.size - 1), loads.float(), cells.flatten(-2), waiting], -1
        )

    def agent_features(self, x):
        """Courier l's own view: its cell and load, every package's offset from it with its waiting
        flag, and the other couriers' offsets and loads."""
        m, scale = self.num_agents, self.size - 1
        where, loads, packages = self.parts(x)
        waiting = (packages[..., 0] >= 0).unsqueeze(-2).expand(*where.shape[:-1], self.packages)
        offset = (packages.unsqueeze(-3) - where.unsqueeze(-2)).masked_fill(~waiting.unsqueeze(-1), 0)
        mates = where.unsqueeze(-3) - where.unsqueeze(-2)
        other = ~torch.eye(m, dtype=torch.bool, device=x.device)
        others = mates[..., other, :].reshape(*where.shape[:-1], 2 * (m - 1))
        other_loads = loads.unsqueeze(-2).expand(*loads.shape, m)[..., other]
        return torch.cat(
            [
                where.float() / scale,
                loads.unsqueeze(-1).float(),
                offset.flatten(-2).float() / scale,
                waiting.float(),
                others.float() / scale,
                other_loads.reshape(*loads.shape, m - 1).float(),
            ],
            -1,
        )

    def base_policy(self):
        return NearestPackage(self)

    def scene(self, x):
        where, _, packages = self.parts(x)
        waiting = packages[packages[:, 0] >= 0]
        return Scene.of((self.size, self.size), where.tolist(), waiting.tolist())


class NearestPackage:
    """An empty courier heads for the nearest waiting package (the first on a tie), a loaded one
    for the depot; rows first, then columns. With nothing left to fetch it stays."""

    def __init__(self, problem):
        self.problem = problem

    def __call__(self, x):
        where, loads, packages = self.problem.parts(x)
        waiting = packages[..., 0] >= 0
        distance = (packages.unsqueeze(-3) - where.unsqueeze(-2)).abs().sum(-1)
        distance = distance.masked_fill(~waiting.unsqueeze(-2), 1 << 20)
        nearest = packages.gather(-2, distance.argmin(-1).unsqueeze(-1).expand(*where.shape))
        goal = torch.where((loads == 1).unsqueeze(-1), 0, nearest)
        idle = (loads == 0) & ~waiting.any(-1, keepdim=True)
        gap = goal - where
        rows = torch.where(gap[..., 0] < 0, UP, DOWN)
        cols = torch.where(gap[..., 1] < 0, LEFT, RIGHT)
        u = torch.where(gap[..., 0] != 0, rows, torch.where(gap[..., 1] != 0, cols, STAY))
        return torch.where(idle, STAY, u)
