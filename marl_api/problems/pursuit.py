"""Pursuit: a batched model of PettingZoo's SISL `pursuit_v5`.

The order of events follows `pettingzoo/sisl/pursuit/pursuit_base.py` (PettingZoo 1.27) for one
parallel step, i.e. one AEC cycle of `raw_env.step` over the pursuers in order:

1. Pursuer j moves (action 0: x-1, 1: x+1, 2: y+1, 3: y-1, 4: stay; a move off the grid or
   into an obstacle stays, `DiscreteAgent.step`), and after each move `Pursuit.reward()` pays
   every pursuer `tag_reward` times the number of evaders on its 4 neighbour cells, each
   neighbour clipped into the grid (so on a border a pursuer's own cell counts once, in a corner
   twice). The evaders have not moved yet; evaders to be caught this step still count.
2. After the last pursuer, `remove_agents` checks captures: with `surround` an evader is caught
   when the number of its 4 neighbour positions holding a pursuer equals `need_to_surround` (4,
   less one a grid border, less one an obstacle neighbour, where PettingZoo skips neighbours on
   row x = 0 or column y = 0; `n_catch` is ignored); without `surround` when at least `n_catch`
   pursuers stand on its cell. Every pursuer on a surround position (or on the cell) of a caught
   evader is credited once, however many evaders it helps catch.
3. The surviving evaders move in list order, each with one draw `np_random.integers(5)`.
4. The last pursuer's payment gets `catch_reward` a credited pursuer and `urgency_reward`; each
   payment is averaged over the pursuers (`shared_reward`); the parallel API sums the n payments.

Hence the shared reward of a step, with pursuer j (0-based) on cell p_j before and p'_j after,
tag(c) the evaders on the clipped neighbours of c, C the credited pursuers and n the pursuers:

    r = tag_reward * sum_j [(n - j) tag(p'_j) + j tag(p_j)] / n^2 + catch_reward * C / n + urgency_reward

and the stage cost is `g = -r`. With `shared_reward=False` PettingZoo pays the pursuers different
amounts whose mean is r; `obs_range` shapes only observations: neither enters the model.

State: `int16[n + E + 1]`: the cells `x * y_size + y` of the pursuers, of the E evaders in
PettingZoo's original order (-1 once caught) and the frame count. Terminal: every evader caught or
`frames >= max_cycles` (PettingZoo's truncation, which it reports instead of termination when both
happen at once).

Disturbance: `long[E]`, PettingZoo's draws in the order it makes them: draw k moves the k-th
surviving evader (in evader order), so the first E draws of PettingZoo's generator reproduce its
evader moves whatever the captures, and after the step the generator has advanced by exactly the
number of survivors (`marl_api.pettingzoo.bridge.evader_draws`). `disturbance_from_uniform` maps
uniforms to the same law, uniform on the 5 moves. With `freeze_evaders` the evaders stay and
nothing is drawn. Initial states: PettingZoo's law (a window of relative size
`constraint_window` at a uniform offset; pursuers, then evaders, each on a uniform free cell not
on or next to an earlier agent of its own kind), drawn with torch; PettingZoo's own initial
states come through the bridge (`read_state` after `reset(seed)`).
"""

from __future__ import annotations

import functools
from collections.abc import Sequence
import numbers

import torch

from marl_api.policies.entities import Entities
from marl_api.policies.pursuit import GreedyPursuitPolicy, SurroundPursuitPolicy, grid_paths
from marl_api import validation
from marl_api.problems.base import Problem
from marl_api.problems.scene import Scene
from marl_api.tables import lookup

MOVES = [(-1, 0), (1, 0), (0, 1), (0, -1), (0, 0)]  # PettingZoo's DiscreteAgent.motion_range
STAY = 4
SURROUND = MOVES[:4]  # Pursuit.surround_mask
MAX_CELLS = 4096  # path tables hold cells^2 entries
BASE_POLICIES = {"greedy": GreedyPursuitPolicy, "surround": SurroundPursuitPolicy}


def rectangle_map(x_size: int, y_size: int, xb: float = 0.3, yb: float = 0.2) -> list[list[int]]:
    """The obstacle cells `[x, y]` of PettingZoo's default map (`two_d_maps.rectangle_map`)."""
    return [
        [i, j]
        for i in range(x_size)
        for j in range(y_size)
        if xb < float(i) / x_size < 1.0 - xb and yb < float(j) / y_size < 1.0 - yb
    ]


def _real(name: str, value) -> float:
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise ValueError(f"{name} must be a number, got {value!r}")
    return float(value)


class Pursuit(Problem):
    """`n_pursuers` pursuers surround `n_evaders` random evaders on an `x_size` by `y_size` grid
    (PettingZoo's `pursuit_v5` defaults); `obstacles=None` is PettingZoo's default map, a list of
    cells `[x, y]` another one (`[]`: none); `base`: `greedy` or `surround`."""

    discount = 1.0
    num_controls = len(MOVES)
    state_dtype = torch.int16

    def __init__(
        self,
        x_size: int = 16,
        y_size: int = 16,
        n_evaders: int = 30,
        n_pursuers: int = 8,
        n_catch: int = 2,
        surround: bool = True,
        freeze_evaders: bool = False,
        tag_reward: float = 0.01,
        catch_reward: float = 5.0,
        urgency_reward: float = -0.1,
        max_cycles: int = 500,
        constraint_window: float = 1.0,
        obstacles: Sequence[Sequence[int]] | None = None,
        base: str = "surround",
    ):
        self.x_size = validation.positive_int("x_size", x_size)
        self.y_size = validation.positive_int("y_size", y_size)
        self.num_cells = self.x_size * self.y_size
        if self.num_cells > MAX_CELLS:
            raise ValueError(f"x_size * y_size = {self.num_cells} cells; at most {MAX_CELLS} are supported")
        self.n_evaders = validation.positive_int("n_evaders", n_evaders)
        self.n_pursuers = validation.positive_int("n_pursuers", n_pursuers)
        self.n_catch = validation.positive_int("n_catch", n_catch)
        for name, flag in (("surround", surround), ("freeze_evaders", freeze_evaders)):
            if not isinstance(flag, bool):
                raise ValueError(f"{name} must be a bool, got {flag!r}")
        self.surround, self.freeze_evaders = surround, freeze_evaders
        self.tag_reward = _real("tag_reward", tag_reward)
        self.catch_reward = _real("catch_reward", catch_reward)
        self.urgency_reward = _real("urgency_reward", urgency_reward)
        self.max_cycles = validation.positive_int("max_cycles", max_cycles)
        if self.max_cycles > torch.iinfo(self.state_dtype).max - 1:
            raise ValueError(f"max_cycles must be below {torch.iinfo(self.state_dtype).max}, got {max_cycles!r}")
        self.constraint_window = validation.probability("constraint_window", constraint_window)
        if self.constraint_window == 0.0:
            raise ValueError("constraint_window must lie in (0, 1]: PettingZoo draws from an empty window at 0")
        self.obstacles = self._obstacles(obstacles)
        self.base = validation.choice("base", base, set(BASE_POLICIES))
        self.num_agents = self.n_pursuers
        self.state_shape = (self.n_pursuers + self.n_evaders + 1,)
        self.disturbance_shape = (self.n_evaders,)
        self._build_tables()

    def _obstacles(self, obstacles) -> list[list[int]]:
        if obstacles is None:
            return rectangle_map(self.x_size, self.y_size)
        cells = obstacles.tolist() if isinstance(obstacles, torch.Tensor) else obstacles
        ok = isinstance(cells, (list, tuple)) and all(
            isinstance(c, (list, tuple))
            and len(c) == 2
            and all(isinstance(v, numbers.Integral) and not isinstance(v, bool) for v in c)
            and 0 <= c[0] < self.x_size
            and 0 <= c[1] < self.y_size
            for c in cells
        )
        if not ok:
            raise ValueError(
                f"obstacles must be null (PettingZoo's default map) or a list of cells [x, y] inside "
                f"the {self.x_size} x {self.y_size} grid, got {obstacles!r}"
            )
        return [[a, b] for a, b in sorted({(int(a), int(b)) for a, b in cells})]

    def _build_tables(self) -> None:
        """Lookup tables over cells, each with one extra last row, index N, for a caught evader (and
        for 'nowhere' in the surround table; a caught evader's move leads to -1), so that a step is
        lookups, gathers and scatters."""
        X, Y, N = self.x_size, self.y_size, self.num_cells
        self.wall = torch.zeros(X, Y, dtype=torch.bool)
        for a, b in self.obstacles:
            self.wall[a, b] = True
        xs, ys = torch.arange(X).repeat_interleave(Y), torch.arange(Y).repeat(X)
        moves, surround = torch.tensor(MOVES), torch.tensor(SURROUND)
        tx, ty = xs[:, None] + moves[:, 0], ys[:, None] + moves[:, 1]
        inside = (tx >= 0) & (tx < X) & (ty >= 0) & (ty < Y)
        free = inside & ~self.wall[tx.clamp(0, X - 1), ty.clamp(0, Y - 1)]
        here = torch.arange(N)[:, None]
        self.move_table = torch.cat([torch.where(free, tx * Y + ty, here), torch.full((1, len(MOVES)), -1)])
        cx, cy = (xs[:, None] + surround[:, 0]).clamp(0, X - 1), (ys[:, None] + surround[:, 1]).clamp(0, Y - 1)
        self.tag_cells = cx * Y + cy  # [N, 4], clipped
        self.surround_cells = torch.cat(
            [torch.where(free[:, :4], tx[:, :4] * Y + ty[:, :4], N), torch.full((1, 4), N)]
        )  # [N + 1, 4], N: nowhere
        self.need = torch.tensor([self._need_to_surround(x, y) for x in range(X) for y in range(Y)] + [0])
        self.coords = torch.cat([torch.stack([xs, ys], 1), torch.full((1, 2), -1)])
        self.position_weights = torch.arange(self.n_pursuers)  # sub-steps before pursuer j moves

    def _need_to_surround(self, x: int, y: int) -> int:
        """`Pursuit.need_to_surround`, including its skip of neighbours on x = 0 or y = 0."""
        need = 4 - (x in (0, self.x_size - 1)) - (y in (0, self.y_size - 1))
        for dx, dy in SURROUND:
            xn, yn = x + dx, y + dy
            if 0 < xn < self.x_size and 0 < yn < self.y_size and bool(self.wall[xn, yn]):
                need -= 1
        return need

    @functools.cached_property
    def paths(self) -> tuple[torch.Tensor, torch.Tensor]:
        """`(distance, toward)` over cells (`marl_api.policies.pursuit.grid_paths`), for the base policies."""
        return grid_paths(self.move_table[:-1], STAY)

    def config(self) -> dict:
        return {
            "name": "pursuit",
            "x_size": self.x_size,
            "y_size": self.y_size,
            "n_evaders": self.n_evaders,
            "n_pursuers": self.n_pursuers,
            "n_catch": self.n_catch,
            "surround": self.surround,
            "freeze_evaders": self.freeze_evaders,
            "tag_reward": self.tag_reward,
            "catch_reward": self.catch_reward,
            "urgency_reward": self.urgency_reward,
            "max_cycles": self.max_cycles,
            "constraint_window": self.constraint_window,
            "obstacles": [list(c) for c in self.obstacles],
            "base": self.base,
        }

    def make_state(self, pursuers, evaders, frames: int = 0) -> torch.Tensor:
        """One state from cells `[x, y]`: pursuers, then evaders (None for a caught one), and the frame count."""

        def cell(name, c):
            ok = isinstance(c, (list, tuple)) and len(c) == 2 and 0 <= c[0] < self.x_size and 0 <= c[1] < self.y_size
            if not ok or bool(self.wall[c[0], c[1]]):
                raise ValueError(f"{name} must be a free cell [x, y] of the grid, got {c!r}")
            return c[0] * self.y_size + c[1]

        if len(pursuers) != self.n_pursuers or len(evaders) != self.n_evaders:
            raise ValueError(
                f"give {self.n_pursuers} pursuers and {self.n_evaders} evaders, got {len(pursuers)} and {len(evaders)}"
            )
        frames = validation.nonnegative_int("frames", frames)
        if frames > self.max_cycles:
            raise ValueError(f"frames must be at most max_cycles={self.max_cycles}, got {frames}")
        cells = [cell("pursuers", c) for c in pursuers] + [-1 if c is None else cell("evaders", c) for c in evaders]
        return torch.tensor(cells + [frames], dtype=self.state_dtype)

    def positions(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """`(pursuers long[*, n, 2], evaders long[*, E, 2])` coordinates `[x, y]`; a caught evader's are -1."""
        c = self.coords[x[..., :-1].long()]
        return c[..., : self.n_pursuers, :], c[..., self.n_pursuers :, :]

    def scene(self, x: torch.Tensor) -> Scene:
        """Pursuers, the surviving evaders and the obstacles; grid row x, column y."""
        pursuers, evaders = self.positions(x)
        return Scene.of((self.x_size, self.y_size), pursuers, evaders[evaders[:, 0] >= 0], self.obstacles)

    # -- the Problem contract --------------------------------------------------------------
    def initial_states(self, n: int, generator: torch.Generator | None = None) -> torch.Tensor:
        """PettingZoo's initial law (`Pursuit.reset`, `agent_utils.create_agents`), batched."""
        n = validation.positive_int("n", n)
        X, Y = self.x_size, self.y_size
        start = torch.rand(n, 2, generator=generator, dtype=torch.float64) * (1.0 - self.constraint_window)
        size = torch.tensor([X, Y], dtype=torch.float64)
        low, high = (size * start).long(), (size * (start + self.constraint_window)).long()
        xs, ys = self.coords[:-1, 0], self.coords[:-1, 1]
        window = (
            (xs >= low[:, :1]) & (xs < high[:, :1]) & (ys >= low[:, 1:]) & (ys < high[:, 1:]) & ~self.wall.reshape(-1)
        )
        pursuers = self._place(self.n_pursuers, window, generator, "pursuers")
        evaders = self._place(self.n_evaders, window, generator, "evaders")
        return torch.cat([pursuers, evaders, torch.zeros(n, 1, dtype=torch.long)], 1).to(self.state_dtype)

    def _place(self, count: int, allowed: torch.Tensor, generator, kind: str) -> torch.Tensor:
        """`count` agents one after another, each on a uniform allowed cell not on or next to an earlier one."""
        allowed = allowed.clone()
        rows = torch.arange(len(allowed))
        cells = []
        for _ in range(count):
            keys = torch.rand(allowed.shape, generator=generator).masked_fill_(~allowed, 2.0)
            low, cell = keys.min(-1)
            if bool((low >= 2.0).any()):
                raise ValueError(
                    f"no free cell is left for the {kind} (n_{kind}, the obstacles and constraint_window "
                    f"leave too little room; PettingZoo would search forever)"
                )
            cells.append(cell)
            allowed[rows, cell] = False
            around = self.surround_cells[cell]  # the 4 neighbours, N where off the grid or an obstacle
            allowed[rows[:, None].expand_as(around)[around < self.num_cells], around[around < self.num_cells]] = False
        return torch.stack(cells, 1)

    def control_mask(self, x: torch.Tensor) -> torch.Tensor:
        return torch.ones(*x.shape[:-1], self.num_agents, self.num_controls, dtype=torch.bool, device=x.device)

    def disturbance_from_uniform(self, uniform: torch.Tensor) -> torch.Tensor:
        return (uniform * len(MOVES)).long().clamp_(max=len(MOVES) - 1)

    @property
    def is_deterministic(self) -> bool:
        return self.freeze_evaders

    def disturbance_support(self):
        if self.freeze_evaders:
            return (
                torch.zeros(1, self.n_evaders, dtype=torch.long, device=self.device),
                torch.ones(1, dtype=torch.float64, device=self.device),
            )
        return None

    def is_terminal(self, x: torch.Tensor) -> torch.Tensor:
        return (x[..., self.n_pursuers : -1] < 0).all(-1) | (x[..., -1] >= self.max_cycles)

    def step(self, x: torch.Tensor, u: torch.Tensor, w: torch.Tensor):
        validation.step_controls(self, x, u)
        batch = x.shape[:-1]
        x, u, w = x.reshape(-1, x.shape[-1]), u.reshape(-1, self.n_pursuers), w.reshape(-1, self.n_evaders)
        B, n, N = len(x), self.n_pursuers, self.num_cells
        pursuers, evaders, frames = x[:, :n].long(), x[:, n:-1].long(), x[:, -1:].long()
        live = ~self.is_terminal(x)
        moved = torch.where(live[:, None], lookup(self.move_table, pursuers, u), pursuers)
        alive = evaders >= 0
        on = torch.where(alive, evaders, N)  # N: the tables' last row, a caught evader
        count = torch.zeros(B, N + 1, device=x.device).scatter_add_(
            1, on, torch.ones(B, self.n_evaders, device=x.device)
        )
        neighbours = lookup(self.tag_cells, torch.cat([moved, pursuers], 1)).reshape(B, -1)
        tag = count.gather(1, neighbours).reshape(B, 2, n, 4).sum(-1)  # [B, after/before, pursuer]
        j = self.position_weights
        tags = (tag[:, 0] * (n - j) + tag[:, 1] * j).sum(-1).to(torch.float64)
        caught, credited = self._captures(moved, on, alive)
        survivors = alive & ~caught
        if self.freeze_evaders:
            evaders = torch.where(survivors, evaders, -1)
        else:
            draw = w.gather(1, (survivors.long().cumsum(1) - 1).clamp_(min=0))
            evaders = torch.where(survivors, lookup(self.move_table, on, draw), -1)
        reward = (
            self.tag_reward * tags / (n * n)
            + self.catch_reward * credited.sum(-1).to(torch.float64) / n
            + self.urgency_reward
        )
        cost = torch.where(live, -reward, 0.0)
        evaders = torch.where(live[:, None], evaders, x[:, n:-1].long())
        frames = frames + live[:, None].long()
        next_x = torch.cat([moved, evaders, frames], 1).to(self.state_dtype)
        return next_x.reshape(*batch, -1), cost.reshape(batch)

    def _captures(self, pursuers, on, alive):
        """`(caught bool[B, E], credited bool[B, n])` after the pursuers' moves (`remove_agents`);
        `on[B, E]`: the evaders' cells, N for a caught one. Credits are marked only in the rows
        where something was caught, rare in a step."""
        B, N = len(pursuers), self.num_cells
        occupied = torch.zeros(B, N + 1, dtype=torch.int32, device=pursuers.device).scatter_add_(
            1, pursuers, torch.ones(pursuers.shape, dtype=torch.int32, device=pursuers.device)
        )
        if self.surround:
            around = lookup(self.surround_cells, on)  # [B, E, 4]
            held = occupied.gather(1, around.reshape(B, -1)).reshape(around.shape) > 0
            caught = alive & (held.sum(-1) == lookup(self.need, on))
            credit = torch.where(caught[..., None], around, N).reshape(B, -1)
        else:
            caught = alive & (occupied.gather(1, on) >= self.n_catch)
            credit = torch.where(caught, on, N)
        credited = torch.zeros(pursuers.shape, dtype=torch.bool, device=pursuers.device)
        rows = caught.any(1).nonzero().squeeze(1)
        if len(rows):
            mark = torch.zeros(len(rows), N + 1, dtype=torch.bool, device=pursuers.device).scatter_(
                1, credit[rows], True
            )
            credited[rows] = mark.gather(1, pursuers[rows])  # a pursuer is never on N
        return caught, credited

    def features(self, x: torch.Tensor) -> torch.Tensor:
        """Pursuer and evader coordinates scaled to [0, 1] (0 for a caught evader), the evaders'
        alive flags and the fraction of `max_cycles` left."""
        pursuers, evaders = self.positions(x)
        scale = (torch.tensor([self.x_size, self.y_size], device=x.device) - 1).clamp(min=1).to(torch.float32)
        alive = (evaders[..., :1] >= 0).to(torch.float32)
        batch = x.shape[:-1]
        left = 1.0 - x[..., -1:].to(torch.float32) / self.max_cycles
        return torch.cat(
            [
                (pursuers / scale).reshape(*batch, -1),
                (evaders / scale * alive).reshape(*batch, -1),
                alive.reshape(*batch, -1),
                left,
            ],
            -1,
        )

    def entities(self, x: torch.Tensor) -> Entities:
        """The pursuers, then the evaders (present until caught): positions, the coordinates `[x, y]`
        scaled to [0, 1]; features, the same coordinates (where the borders and the fixed
        obstacles are: the obstacles are not entities) and the fraction of `max_cycles` left."""
        pursuers, evaders = self.positions(x)
        scale = (torch.tensor([self.x_size, self.y_size], device=x.device) - 1).clamp(min=1).to(torch.float32)
        cells = torch.cat([pursuers, evaders], dim=-2).to(torch.float32) / scale
        left = (1.0 - x[..., -1:].to(torch.float32) / self.max_cycles).unsqueeze(-2).expand(*cells.shape[:-1], 1)
        present = torch.cat([torch.ones_like(pursuers[..., 0], dtype=torch.bool), evaders[..., 0] >= 0], dim=-1)
        return Entities(cells, torch.cat([cells, left], dim=-1), present)

    def base_policy(self):
        """`base="surround"` (the default): toward distinct cells next to evaders, the greedy policy that
        can catch under `surround=True`; `"greedy"`: toward the nearest evader's cell, which catches
        only under `surround=False` (`marl_api.policies.pursuit`)."""
        return BASE_POLICIES[self.base](self)

    def __repr__(self) -> str:
        return (
            f"Pursuit({self.x_size}x{self.y_size}, n_pursuers={self.n_pursuers}, n_evaders={self.n_evaders}, "
            f"surround={self.surround}, n_catch={self.n_catch}, max_cycles={self.max_cycles}, base={self.base!r})"
        )
