"""Spiders and flies (the paper's Examples 1, 2, 4, 7) on a line or a grid.

State: `int16[m + f, d]`, the cells of the m spiders then of the f flies; a caught fly has every
coordinate -1. Controls: on a grid 0 stay, 1 +row, 2 -row, 3 +col, 4 -col; on a line 0 left,
1 right (Example 2), or with `stay=True` 0 stay, 1 left, 2 right. Moves are clamped at the border.

A stage: the spiders move; every fly on a spider's cell is caught; the surviving flies move
(`stationary`, `random`: one of the 5 grid moves or 3 line moves uniformly, `evasive`: to the
neighbouring cell farthest from the nearest spider, ties at random); a fly that lands on a
spider's cell is caught. Stage cost `time`: 1 while a fly is alive (the paper); `moves`: the
number of spiders whose cell changed. The state with every fly caught is terminal.
"""
from __future__ import annotations

import itertools

import torch

from marl_api.policies.nearest_fly import NearestFlyPolicy
from marl_api.problems import validation
from marl_api.problems.base import Problem

GRID_MOVES = [(0, 0), (1, 0), (-1, 0), (0, 1), (0, -1)]
LINE_MOVES = {False: [(-1,), (1,)], True: [(0,), (-1,), (1,)]}
LINE_FLY_MOVES = [(0,), (-1,), (1,)]
# The fly disturbance is an integer in [0, 60): 60 is divisible by every tie count 1..5 and by the
# number of fly moves, so `w % n` is uniform on n choices.
DISTURBANCE_LEVELS = 60
MAX_SUPPORT = 1_000_000


class SpidersAndFlies(Problem):
    """m spiders catch f flies on a line (`size=n` or `(n,)`) or a grid (`size=(rows, cols)`)."""

    discount = 1.0
    state_dtype = torch.int16

    def __init__(self, size=(10, 10), spiders: int = 3, flies: int = 6, fly_motion: str = "random",
                 stage_cost: str = "time", stay: bool | None = None, spider_start=None, fly_start=None):
        size = (size,) if isinstance(size, int) else tuple(size)
        if len(size) not in (1, 2):
            raise ValueError(f"size must be an int (a line) or a pair (a grid), got {size!r}")
        for i, s in enumerate(size):
            validation.positive_int(f"size[{i}]", s)
        self.size = size
        self.num_spiders = validation.positive_int("spiders", spiders)
        self.num_flies = validation.positive_int("flies", flies)
        cells = 1
        for s in size:
            cells *= s
        if self.num_spiders + self.num_flies > cells:
            raise ValueError(f"spiders + flies = {spiders + flies} exceeds the {cells} cells of size={size!r}")
        self.fly_motion = validation.choice("fly_motion", fly_motion, {"stationary", "random", "evasive"})
        self.stage_cost = validation.choice("stage_cost", stage_cost, {"time", "moves"})
        if stay is None:
            stay = len(size) == 2
        if not isinstance(stay, bool) or (len(size) == 2 and not stay):
            raise ValueError(f"stay must be a bool, and True on a grid (its controls include stay), got {stay!r}")
        self.stay = stay
        self.dim = len(size)
        moves = GRID_MOVES if self.dim == 2 else LINE_MOVES[self.stay]
        self.moves = torch.tensor(moves, dtype=self.state_dtype)
        self.fly_moves = torch.tensor(GRID_MOVES if self.dim == 2 else LINE_FLY_MOVES, dtype=self.state_dtype)
        self.upper = torch.tensor(size, dtype=self.state_dtype) - 1
        self.num_agents = self.num_spiders
        self.num_controls = len(moves)
        self.state_shape = (self.num_spiders + self.num_flies, self.dim)
        self.disturbance_shape = (self.num_flies,)
        self.spider_start = self._positions("spider_start", spider_start, self.num_spiders)
        self.fly_start = self._positions("fly_start", fly_start, self.num_flies)
        if self.fly_start is not None:
            self._check_flies(self.fly_start, self.spider_start)

    # -- construction helpers -------------------------------------------------------------
    def _positions(self, name: str, positions, count: int) -> torch.Tensor | None:
        if positions is None:
            return None
        t = torch.as_tensor(positions, dtype=torch.long)
        if self.dim == 1 and t.dim() == 1:
            t = t.unsqueeze(-1)
        if t.shape != (count, self.dim):
            raise ValueError(f"{name} must hold {count} positions of {self.dim} coordinates, got {positions!r}")
        bad = (t < 0) | (t > self.upper.long())
        if bad.any():
            raise ValueError(f"{name} has a position outside size={self.size!r}: {positions!r}")
        return t.to(self.state_dtype)

    def _check_flies(self, flies: torch.Tensor, spiders: torch.Tensor | None) -> None:
        if len({tuple(p) for p in flies.tolist()}) < len(flies):
            raise ValueError(f"flies must start on distinct cells, got {flies.tolist()}")
        if spiders is not None:
            under = {tuple(p) for p in flies.tolist()} & {tuple(p) for p in spiders.tolist()}
            if under:
                raise ValueError(f"a fly starts under a spider at {sorted(under)}")

    def config(self) -> dict:
        return {"name": "spiders_flies", "size": list(self.size), "spiders": self.num_spiders,
                "flies": self.num_flies, "fly_motion": self.fly_motion, "stage_cost": self.stage_cost,
                "stay": self.stay,
                "spider_start": None if self.spider_start is None else self.spider_start.tolist(),
                "fly_start": None if self.fly_start is None else self.fly_start.tolist()}

    def make_state(self, spiders, flies) -> torch.Tensor:
        """One state from positions; a fly given as None is already caught."""
        s = self._positions("spiders", spiders, self.num_spiders)
        if len(flies) != self.num_flies:
            raise ValueError(f"flies must hold {self.num_flies} positions, got {flies!r}")
        alive = [p for p in flies if p is not None]
        f = torch.full((self.num_flies, self.dim), -1, dtype=self.state_dtype)
        if alive:
            positions = self._positions("flies", alive, len(alive))
            self._check_flies(positions, s)
            f[[i for i, p in enumerate(flies) if p is not None]] = positions
        return torch.cat([s, f], dim=0)

    # -- the Problem contract --------------------------------------------------------------
    def initial_states(self, n: int, generator: torch.Generator | None = None) -> torch.Tensor:
        n = validation.positive_int("n", n)
        cells = torch.tensor(list(itertools.product(*[range(s) for s in self.size])), dtype=self.state_dtype)
        if self.spider_start is not None:
            spiders = self.spider_start.expand(n, -1, -1)
        else:  # uniform over the cells, or over the cells free of the given flies
            keys = torch.rand(n, self.num_spiders, len(cells), generator=generator)
            if self.fly_start is not None:
                keys[:, :, self._cell_index(self.fly_start)] = 2.0
            spiders = cells[keys.argmin(-1)]
        if self.fly_start is not None:
            flies = self.fly_start.expand(n, -1, -1)
        else:  # distinct cells not under a spider: the f smallest keys, spider cells excluded
            spider_cells = self._cell_index(spiders)
            keys = torch.rand(n, len(cells), generator=generator)
            keys.scatter_(1, spider_cells, 2.0)
            flies = cells[keys.topk(self.num_flies, dim=1, largest=False).indices]
        return torch.cat([spiders, flies], dim=1).contiguous()

    def _cell_index(self, p: torch.Tensor) -> torch.Tensor:
        index = p[..., 0].long()
        for i in range(1, self.dim):
            index = index * self.size[i] + p[..., i].long()
        return index

    def control_mask(self, x: torch.Tensor) -> torch.Tensor:
        batch = x.shape[:-2]
        return torch.ones(*batch, self.num_agents, self.num_controls, dtype=torch.bool)

    def disturbance_from_uniform(self, uniform: torch.Tensor) -> torch.Tensor:
        return (uniform * DISTURBANCE_LEVELS).long().clamp_(max=DISTURBANCE_LEVELS - 1)

    @property
    def is_deterministic(self) -> bool:
        return self.fly_motion == "stationary"

    def disturbance_support(self):
        if self.fly_motion == "stationary":
            return torch.zeros(1, self.num_flies, dtype=torch.long), torch.ones(1, dtype=torch.float64)
        levels = len(self.fly_moves) if self.fly_motion == "random" else DISTURBANCE_LEVELS
        if levels ** self.num_flies > MAX_SUPPORT:
            raise ValueError(f"the disturbance support of {self.num_flies} {self.fly_motion} flies has "
                             f"{levels ** self.num_flies} elements, more than {MAX_SUPPORT}: too large for exact DP")
        values = torch.tensor(list(itertools.product(range(levels), repeat=self.num_flies)), dtype=torch.long)
        return values, torch.full((len(values),), 1.0 / len(values), dtype=torch.float64)

    def is_terminal(self, x: torch.Tensor) -> torch.Tensor:
        return (x[..., self.num_spiders:, 0] < 0).all(-1)

    def _clamp(self, p: torch.Tensor) -> torch.Tensor:
        return torch.minimum(p.clamp(min=0), self.upper)

    def step(self, x: torch.Tensor, u: torch.Tensor, w: torch.Tensor):
        m = self.num_spiders
        spiders, flies = x[..., :m, :], x[..., m:, :]
        alive = flies[..., 0] >= 0
        live = alive.any(-1)
        moved = self._clamp(spiders + self.moves[u])
        moved = torch.where(live[..., None, None], moved, spiders)
        alive = alive & ~self._on_spider(flies, moved)
        if self.fly_motion != "stationary":
            flown = self._fly(flies, moved, w)
            alive = alive & ~self._on_spider(flown, moved)
            flies = flown
        flies = torch.where(alive.unsqueeze(-1), flies, torch.full_like(flies, -1))
        if self.stage_cost == "time":
            cost = live.to(torch.float32)
        else:
            cost = (moved != spiders).any(-1).sum(-1).to(torch.float32)
        return torch.cat([moved, flies], dim=-2), cost

    @staticmethod
    def _on_spider(flies: torch.Tensor, spiders: torch.Tensor) -> torch.Tensor:
        return (flies.unsqueeze(-2) == spiders.unsqueeze(-3)).all(-1).any(-1)

    def _fly(self, flies: torch.Tensor, spiders: torch.Tensor, w: torch.Tensor) -> torch.Tensor:
        n_moves = len(self.fly_moves)
        if self.fly_motion == "random":
            return self._clamp(flies + self.fly_moves[w % n_moves])
        options = self._clamp(flies.unsqueeze(-2) + self.fly_moves)  # [*, f, n_moves, d]
        gap = (options.unsqueeze(-2) - spiders.unsqueeze(-3).unsqueeze(-3)).abs().sum(-1).amin(-1)
        best = gap == gap.amax(-1, keepdim=True)
        rank = best.long().cumsum(-1)
        pick = (w % best.sum(-1)).unsqueeze(-1) + 1
        choice = (best & (rank == pick)).long().argmax(-1)
        return options.gather(-2, choice[..., None, None].expand(*choice.shape, 1, self.dim)).squeeze(-2)

    def features(self, x: torch.Tensor) -> torch.Tensor:
        """Spider cells, fly cells with alive flags, and spider-to-fly offsets, scaled to [-1, 1]."""
        m = self.num_spiders
        scale = self.upper.clamp(min=1).to(torch.float32)
        spiders = x[..., :m, :].to(torch.float32) / scale
        alive = (x[..., m:, :1] >= 0).to(torch.float32)
        flies = x[..., m:, :].to(torch.float32) / scale * alive
        offsets = (flies.unsqueeze(-3) - spiders.unsqueeze(-2)) * alive.unsqueeze(-3)
        batch = x.shape[:-2]
        return torch.cat([spiders.reshape(*batch, -1), flies.reshape(*batch, -1),
                          alive.reshape(*batch, -1), offsets.reshape(*batch, -1)], dim=-1)

    def base_policy(self) -> NearestFlyPolicy:
        return NearestFlyPolicy(self)

    def __repr__(self) -> str:
        return (f"SpidersAndFlies(size={self.size}, spiders={self.num_spiders}, flies={self.num_flies}, "
                f"fly_motion={self.fly_motion!r}, stage_cost={self.stage_cost!r})")
