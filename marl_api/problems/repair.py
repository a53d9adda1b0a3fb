"""Multi-robot repair: the application of the paper's reference [64], fully observed (Sections
II-D, III and V cite its results for multiagent and autonomous rollout).

m robots move on a graph of N sites, given as a grid (`layout=(rows, cols)`, sites numbered row by
row: site r * cols + c) or as an edge list (`sites=N, edges=[[a, b], ...]`, undirected). Each site
has a damage level in 0..D (`levels=D`).

State: `int16[m + N]`, the sites of the m robots, then the N damage levels.
Controls: 0 stays; on a grid 1 +row, 2 -row, 3 +col, 4 -col (q = 5); on an edge list control k
moves to the k-th neighbour in increasing site order (q = max degree + 1). `U^l(x)` holds the
controls that lead somewhere from robot l's site, so it depends on the state (corners and edges
of a grid, sites of low degree); a control outside `U^l(x)` leaves the robot where it is.
Disturbance: `w` in {0, 1}^N, `w_i = 1` (site i would deteriorate) with probability
`deterioration[i]`.
A stage, in this order: the robots move; every site with a robot on it is repaired (level 0);
every other site i rises by `w_i`, capped at D. Stage cost: the total damage at the end of the
stage, `g(x_k, u_k, w_k) = sum_i level_i(x_{k+1})`, discounted by alpha in (0, 1): the problem
never terminates, so rollout on it needs a truncation (Section II-F).
"""

from __future__ import annotations

import itertools
import numbers
from collections.abc import Sequence

import torch

from marl_api.policies.nearest_damage import NearestDamagePolicy
from marl_api import validation
from marl_api.problems.base import Problem
from marl_api.problems.scene import Scene

GRID_MOVES = [(0, 0), (1, 0), (-1, 0), (0, 1), (0, -1)]
MAX_SITES = 1024  # the base policy's shortest-path tables hold N^2 entries
MAX_SUPPORT = 1 << 20


def _sequence(value) -> bool:
    return isinstance(value, Sequence) and not isinstance(value, str)


def _int_list(name: str, value, count: int, low: int, high: int, what: str) -> torch.Tensor:
    """`value` as `int16[count]`, every entry an integer in [low, high], or a ValueError naming it."""
    items = value.tolist() if isinstance(value, torch.Tensor) else value
    ok = (
        _sequence(items)
        and len(items) == count
        and all(isinstance(v, numbers.Integral) and not isinstance(v, bool) and low <= v <= high for v in items)
    )
    if not ok:
        raise ValueError(f"{name} must hold {count} {what} in [{low}, {high}], got {value!r}")
    return torch.tensor([int(v) for v in items], dtype=torch.int16)


class Repair(Problem):
    """`robots` robots repair the sites of a grid (`layout: [rows, cols]`) or a graph (`sites`,
    with an edge list `edges`); `deterioration` is one probability or one a site; `None` starts
    are drawn at random."""

    state_dtype = torch.int16

    def __init__(
        self,
        layout: Sequence[int] | None = None,
        sites: int | None = None,
        edges: Sequence[Sequence[int]] | None = None,
        robots: int = 2,
        levels: int = 3,
        deterioration: float | Sequence[float] = 0.1,
        discount: float = 0.9,
        robot_start: Sequence[int] | None = None,
        damage_start: Sequence[int] | None = None,
    ):
        if (layout is None) == (sites is None and edges is None):
            raise ValueError(
                f"give layout=(rows, cols) or sites=N with edges=[[a, b], ...], not both or neither; "
                f"got layout={layout!r}, sites={sites!r}, edges={edges!r}"
            )
        if layout is not None:
            self.layout = self._layout(layout)
            self.num_sites = self.layout[0] * self.layout[1]
            self.edges = None
            self.neighbours, self.has_neighbour = self._grid_neighbours()
        else:
            self.layout = None
            self.num_sites = validation.positive_int("sites", sites)
            if self.num_sites > MAX_SITES:
                raise ValueError(f"sites must be at most {MAX_SITES}, got {sites!r}")
            self.edges = self._edges(edges)
            self.neighbours, self.has_neighbour = self._graph_neighbours()
        self.num_robots = validation.positive_int("robots", robots)
        self.levels = validation.positive_int("levels", levels)
        if self.levels > torch.iinfo(self.state_dtype).max:
            raise ValueError(f"levels must be at most {torch.iinfo(self.state_dtype).max}, got {levels!r}")
        self.deterioration = self._deterioration(deterioration)
        self.rise = torch.tensor(self.deterioration, dtype=torch.float64).expand(self.num_sites).clone()
        self.discount = validation.discount("discount", discount, allow_one=False)
        self.num_agents = self.num_robots
        self.num_controls = self.neighbours.shape[1]
        self.state_shape = (self.num_robots + self.num_sites,)
        self.disturbance_shape = (self.num_sites,)
        self.robot_start = None if robot_start is None else self._robots("robot_start", robot_start)
        self.damage_start = None if damage_start is None else self._damage("damage_start", damage_start)

    # -- construction helpers -------------------------------------------------------------
    @staticmethod
    def _layout(layout) -> tuple[int, int]:
        if not _sequence(layout) or len(layout) != 2:
            raise ValueError(f"layout must be a pair (rows, cols), got {layout!r}")
        rows, cols = (validation.positive_int(f"layout[{i}]", s) for i, s in enumerate(layout))
        if rows * cols > MAX_SITES:
            raise ValueError(f"layout={layout!r} has {rows * cols} sites, more than {MAX_SITES}")
        return rows, cols

    def _grid_neighbours(self) -> tuple[torch.Tensor, torch.Tensor]:
        """`neighbours[N, 5]` (the site each move leads to, the site itself off the grid), `has[N, 5]`."""
        rows, cols = self.layout
        r = torch.arange(rows).repeat_interleave(cols).unsqueeze(1) + torch.tensor([dr for dr, _ in GRID_MOVES])
        c = torch.arange(cols).repeat(rows).unsqueeze(1) + torch.tensor([dc for _, dc in GRID_MOVES])
        has = (r >= 0) & (r < rows) & (c >= 0) & (c < cols)
        here = torch.arange(self.num_sites).unsqueeze(1).expand(-1, len(GRID_MOVES))
        return torch.where(has, r * cols + c, here), has

    def _edges(self, edges) -> list[list[int]]:
        n = self.num_sites
        if not _sequence(edges):
            raise ValueError(f"edges must be a list of pairs [a, b] of sites in [0, {n - 1}], got {edges!r}")
        seen = set()
        for edge in edges:
            ok = (
                _sequence(edge)
                and len(edge) == 2
                and all(isinstance(v, numbers.Integral) and not isinstance(v, bool) and 0 <= v < n for v in edge)
            )
            if not ok:
                raise ValueError(f"edges must be pairs [a, b] of sites in [0, {n - 1}], got the edge {edge!r}")
            a, b = int(edge[0]), int(edge[1])
            if a == b:
                raise ValueError(f"the edge {edge!r} joins site {a} to itself")
            if (min(a, b), max(a, b)) in seen:
                raise ValueError(f"the edge {edge!r} is listed twice")
            seen.add((min(a, b), max(a, b)))
        return [[a, b] for a, b in sorted(seen)]

    def _graph_neighbours(self) -> tuple[torch.Tensor, torch.Tensor]:
        """`neighbours[N, q]`: column 0 the site itself, column k its k-th neighbour in increasing
        order (the site itself where it has fewer); `has[N, q]`."""
        adjacent = [[s] for s in range(self.num_sites)]
        for a, b in self.edges:
            adjacent[a].append(b)
            adjacent[b].append(a)
        q = max(len(a) for a in adjacent)
        neighbours = torch.tensor([[s] + sorted(a[1:]) + [s] * (q - len(a)) for s, a in enumerate(adjacent)])
        has = torch.arange(q) < torch.tensor([len(a) for a in adjacent]).unsqueeze(1)
        return neighbours, has

    def _deterioration(self, deterioration):
        if isinstance(deterioration, numbers.Real) and not isinstance(deterioration, bool):
            return validation.probability("deterioration", deterioration)
        if not _sequence(deterioration) or len(deterioration) != self.num_sites:
            raise ValueError(
                f"deterioration must be a probability or a list of {self.num_sites} probabilities "
                f"(one a site), got {deterioration!r}"
            )
        return [validation.probability(f"deterioration[{i}]", p) for i, p in enumerate(deterioration)]

    def _robots(self, name: str, robots) -> torch.Tensor:
        return _int_list(name, robots, self.num_robots, 0, self.num_sites - 1, "site indices")

    def _damage(self, name: str, damage) -> torch.Tensor:
        return _int_list(name, damage, self.num_sites, 0, self.levels, "damage levels")

    def config(self) -> dict:
        return {
            "name": "repair",
            "layout": None if self.layout is None else list(self.layout),
            "sites": None if self.layout is not None else self.num_sites,
            "edges": self.edges,
            "robots": self.num_robots,
            "levels": self.levels,
            "deterioration": self.deterioration,
            "discount": self.discount,
            "robot_start": None if self.robot_start is None else self.robot_start.tolist(),
            "damage_start": None if self.damage_start is None else self.damage_start.tolist(),
        }

    def make_state(self, robots, damage) -> torch.Tensor:
        """One state from the robots' sites and the sites' damage levels."""
        return torch.cat([self._robots("robots", robots), self._damage("damage", damage)])

    def scene(self, x: torch.Tensor) -> Scene | None:
        """On a grid layout: the robots and the damaged sites; an edge-list graph has no picture."""
        if self.layout is None:
            return None
        cols = self.layout[1]
        robots, damage = x[: self.num_robots].long(), x[self.num_robots :]
        damaged = damage.nonzero().squeeze(1)
        return Scene.of(
            self.layout,
            torch.stack([robots // cols, robots % cols], 1),
            torch.stack([damaged // cols, damaged % cols], 1),
        )

    # -- the Problem contract --------------------------------------------------------------
    def initial_states(self, n: int, generator: torch.Generator | None = None) -> torch.Tensor:
        """Robots at `robot_start` or on independent uniform sites; damage `damage_start` or
        independent uniform levels in 0..D."""
        n = validation.positive_int("n", n)
        if self.robot_start is not None:
            robots = self.robot_start.expand(n, -1)
        else:
            robots = torch.randint(self.num_sites, (n, self.num_robots), generator=generator, dtype=self.state_dtype)
        if self.damage_start is not None:
            damage = self.damage_start.expand(n, -1)
        else:
            damage = torch.randint(self.levels + 1, (n, self.num_sites), generator=generator, dtype=self.state_dtype)
        return torch.cat([robots, damage], dim=1)

    def control_mask(self, x: torch.Tensor) -> torch.Tensor:
        return self.has_neighbour[x[..., : self.num_robots].long()]

    def disturbance_from_uniform(self, uniform: torch.Tensor) -> torch.Tensor:
        return (uniform < self.rise).long()

    @property
    def is_deterministic(self) -> bool:
        return bool(((self.rise == 0) | (self.rise == 1)).all())

    def disturbance_support(self):
        """Every rise pattern of the sites whose deterioration lies strictly between 0 and 1 (the
        others always or never rise), with its probability."""
        random = ((self.rise > 0) & (self.rise < 1)).nonzero().squeeze(1)
        if 2 ** len(random) > MAX_SUPPORT:
            raise ValueError(
                f"the disturbance support of {len(random)} sites with deterioration in (0, 1) has "
                f"2^{len(random)} elements, more than {MAX_SUPPORT}: too large for exact DP"
            )
        bits = torch.tensor(
            list(itertools.product((0, 1), repeat=len(random))), dtype=torch.long, device=self.device
        )  # [2^k, k]
        values = (self.rise == 1).long().repeat(len(bits), 1)
        values[:, random] = bits
        p = self.rise[random]
        return values, torch.where(bits == 1, p, 1 - p).prod(-1)

    def is_terminal(self, x: torch.Tensor) -> torch.Tensor:
        return torch.zeros(x.shape[:-1], dtype=torch.bool, device=x.device)

    def step(self, x: torch.Tensor, u: torch.Tensor, w: torch.Tensor):
        validation.step_controls(self, x, u)
        m = self.num_robots
        moved = self.neighbours[x[..., :m].long(), u]
        occupied = torch.zeros(*x.shape[:-1], self.num_sites, dtype=torch.bool, device=x.device).scatter_(
            -1, moved, True
        )
        risen = (x[..., m:].long() + w).clamp_(max=self.levels)
        damage = torch.where(occupied, 0, risen).to(self.state_dtype)
        return torch.cat([moved.to(self.state_dtype), damage], dim=-1), damage.sum(-1).to(torch.float32)

    def features(self, x: torch.Tensor) -> torch.Tensor:
        """One-hot site of each robot, then the damage levels divided by D."""
        m = self.num_robots
        robots = torch.nn.functional.one_hot(x[..., :m].long(), self.num_sites).to(torch.float32)
        damage = x[..., m:].to(torch.float32) / self.levels
        return torch.cat([robots.reshape(*x.shape[:-1], -1), damage], dim=-1)

    def base_policy(self) -> NearestDamagePolicy:
        return NearestDamagePolicy(self)

    def __repr__(self) -> str:
        graph = f"layout={self.layout}" if self.layout is not None else f"sites={self.num_sites}, edges={self.edges}"
        return (
            f"Repair({graph}, robots={self.num_robots}, levels={self.levels}, "
            f"deterioration={self.deterioration}, discount={self.discount})"
        )
