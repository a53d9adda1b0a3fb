"""Spiders and flies (the paper's Examples 1, 2, 4, 7) on a line or a grid.

State: `int16[m + f]`, the cells of the m spiders then of the f flies, a cell numbered
`row * cols + col` on a grid and by its position on a line; a caught fly has cell -1. Controls: on a
grid 0 stay, 1 +row, 2 -row, 3 +col, 4 -col; on a line 0 left, 1 right (Example 2), or with
`stay=True` 0 stay, 1 left, 2 right. Moves are clamped at the border.

A stage: the spiders move; every fly on a spider's cell is caught; the surviving flies move
(`stationary`; `random`: one of the 5 grid moves or 3 line moves uniformly; `evasive`: to the
neighbouring cell farthest from the nearest spider, ties at random); a fly that lands on a
spider's cell is caught. Stage cost `time`: 1 while a fly is alive (the paper); `moves`: that 1
plus the number of spiders whose cell changed (time and the spiders' effort). Every stage with a
live fly costs at least 1, so a policy that never catches the flies has infinite cost: a
stochastic shortest path problem (Section II), where a cost of the moves alone would make waiting
forever cost nothing. The state with every fly caught is terminal.

Moves, distances and the base policy's keys and directions are lookup tables over cells, so a
stage is a few gathers and comparisons on int16 and int32 tensors. The
tables of the hot path (`spider_moves`, `fly_moves`, `nearest_key`, `toward`) are flat, read with
`index_select` at computed offsets; those over a cell that may be a caught fly hold it at offset
0, so a cell c is read at c + 1. The tables of evasive flies (`fly_move_table`, `distance`) have
one extra last row (and column) for the caught cell -1, which indexing with -1 reaches. A stage's
captures are read from a board of the cells that the spiders occupy, one row a state.
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence

import torch

from marl_api.policies.entities import Entities
from marl_api.policies.nearest_fly import NearestFlyPolicy
from marl_api import validation
from marl_api.problems.base import Problem
from marl_api.problems.scene import Scene

GRID_MOVES = [(0, 0), (1, 0), (-1, 0), (0, 1), (0, -1)]
LINE_MOVES = {False: [(-1,), (1,)], True: [(0,), (-1,), (1,)]}
LINE_FLY_MOVES = [(0,), (-1,), (1,)]
# The fly disturbance is an integer in [0, 60): 60 is divisible by every tie count 1..5 and by the
# number of fly moves, so `w % n` is uniform on n choices.
DISTURBANCE_LEVELS = 60
MAX_SUPPORT = 1_000_000
FAR = 1 << 14  # the distance to a caught fly


def sorted_columns(columns: list[torch.Tensor]) -> list[torch.Tensor]:
    """The element-wise sorted order of equally shaped tensors: `out[0] <= out[1] <= ...` at every
    position. Up to 8 columns by odd-even transposition (compare-exchange rounds of `minimum` and
    `maximum`, many times faster than `torch.sort` along a short last dimension), else by sorting."""
    if len(columns) > 8:
        return list(torch.stack(columns, dim=-1).sort(dim=-1).values.unbind(-1))
    columns = list(columns)
    for round_ in range(len(columns)):
        for i in range(round_ % 2, len(columns) - 1, 2):
            low, high = columns[i], columns[i + 1]
            columns[i], columns[i + 1] = torch.minimum(low, high), torch.maximum(low, high)
    return columns


class SpidersAndFlies(Problem):
    """m spiders catch f flies on a line (`size=n` or `(n,)`) or a grid (`size=(rows, cols)`).

    On a line, positions have one coordinate each (`spider_start=[[6], [7]]`); `None` positions
    are drawn at random."""

    discount = 1.0
    state_dtype = torch.int16

    def __init__(
        self,
        size: Sequence[int] = (10, 10),
        spiders: int = 3,
        flies: int = 6,
        fly_motion: str = "random",
        stage_cost: str = "time",
        stay: bool | None = None,
        spider_start: Sequence[Sequence[int]] | None = None,
        fly_start: Sequence[Sequence[int]] | None = None,
    ):
        size = (size,) if isinstance(size, int) else tuple(size)
        if len(size) not in (1, 2):
            raise ValueError(f"size must be an int (a line) or a pair (a grid), got {size!r}")
        for i, s in enumerate(size):
            validation.positive_int(f"size[{i}]", s)
        self.size = size
        self.dim = len(size)
        self.num_cells = size[0] * (size[1] if self.dim == 2 else 1)
        if self.num_cells >= FAR:
            raise ValueError(f"size={size!r} has {self.num_cells} cells; at most {FAR - 1} are supported")
        self.num_spiders = validation.positive_int("spiders", spiders)
        self.num_flies = validation.positive_int("flies", flies)
        if self.num_spiders + self.num_flies > self.num_cells:
            raise ValueError(f"spiders + flies = {spiders + flies} exceeds the {self.num_cells} cells of size={size!r}")
        self.fly_motion = validation.choice("fly_motion", fly_motion, {"stationary", "random", "evasive"})
        self.stage_cost = validation.choice("stage_cost", stage_cost, {"time", "moves"})
        if stay is None:
            stay = self.dim == 2
        if not isinstance(stay, bool) or (self.dim == 2 and not stay):
            raise ValueError(f"stay must be a bool, and True on a grid (its controls include stay), got {stay!r}")
        self.stay = stay
        moves = GRID_MOVES if self.dim == 2 else LINE_MOVES[stay]
        self.num_agents = self.num_spiders
        self.num_controls = len(moves)
        self.state_shape = (self.num_spiders + self.num_flies,)
        self.disturbance_shape = (self.num_flies,)
        self._build_tables(moves, GRID_MOVES if self.dim == 2 else LINE_FLY_MOVES)
        self.spider_start = self._cells("spider_start", spider_start, self.num_spiders)
        self.fly_start = self._cells("fly_start", fly_start, self.num_flies)
        if self.fly_start is not None:
            self._check_flies(self.fly_start, self.spider_start)

    def _build_tables(self, moves, fly_moves) -> None:
        cells, width = self.num_cells, self.num_cells + 1
        upper = torch.tensor(self.size) - 1
        coords = torch.tensor(list(itertools.product(*[range(s) for s in self.size])))  # [cells, d]
        self.coords = torch.cat([coords, torch.full((1, self.dim), -1)])  # the caught cell last

        def moved(table):
            to = (coords.unsqueeze(1) + torch.tensor(table)).clamp(min=0)
            to = torch.minimum(to, upper)
            return torch.cat([self._index(to), torch.full((1, len(table)), -1)]).to(self.state_dtype)

        self.spider_moves = moved(moves)[:-1].flatten()  # at s q + u: the cell of spider s after u
        self.fly_move_table = moved(fly_moves)  # [cells + 1, fly moves], for evasive flies
        # at (c + 1) 60 + w: the cell of a fly at c after the random move of disturbance w
        levels = torch.arange(DISTURBANCE_LEVELS) % len(fly_moves)
        self.fly_moves = self.fly_move_table.roll(1, 0)[:, levels].flatten()
        self.random_move = levels  # at a level: the random move it makes, the disturbance value
        offset = coords.unsqueeze(0) - coords.unsqueeze(1)  # [from, to, d]
        distance = offset.abs().sum(-1)
        self.distance = torch.full((width, width), FAR, dtype=torch.long)
        self.distance[:-1, :-1] = distance
        # The base policy's tie rule as a key: on a line a fly to the right wins a tie (Example 2).
        tie = (offset[..., 0] < 0).long() if self.dim == 1 else torch.zeros_like(distance)
        if self.dim == 1:
            left, right = (1, 2) if self.stay else (0, 1)
            toward = torch.where(offset[..., 0] > 0, right, left)
        else:  # along the axis on which the target is farther, rows first on a tie
            rows = offset[..., 0].abs() >= offset[..., 1].abs()
            toward = torch.where(rows, torch.where(offset[..., 0] > 0, 1, 2), torch.where(offset[..., 1] > 0, 3, 4))
        # At j cells (cells + 1) + s (cells + 1) + c + 1: the key of the fly in slot j at c for the
        # spider at s, (2 distance + tie) fly_slots + j, so that the smallest key names the
        # nearest fly and, among equals, the first; a caught fly's is the largest.
        self.fly_slots = 1 << (self.num_flies - 1).bit_length()
        key = torch.cat([torch.full((cells, 1), 2 * FAR), 2 * distance + tie], dim=1)  # [cells, cells + 1]
        slot = torch.arange(self.num_flies)
        self.nearest_key = (key * self.fly_slots + slot[:, None, None]).to(torch.int32).flatten()
        self.slot_offsets = (slot * cells * width).to(torch.int32)
        # at s (cells + 1) + c + 1: the control toward c of a spider at s (0 toward a caught fly)
        self.toward = torch.cat([torch.zeros(cells, 1, dtype=torch.long), toward], dim=1).flatten()
        # Agent views: at s (cells + 1) + c + 1 the offset of c from s and their distance, scaled
        # to [-1, 1] (zeros for a caught c); the key of the distance, FAR for a caught c.
        scale = upper.clamp(min=1).to(torch.float32)
        view = torch.cat([offset / scale, distance.unsqueeze(-1) / scale.sum()], dim=-1)
        self.view_table = torch.cat([torch.zeros(cells, 1, self.dim + 1), view], dim=1).flatten(0, 1)
        self.view_key = torch.cat([torch.full((cells, 1), FAR), distance], dim=1).flatten()
        self.cell_position = coords / scale
        self.reach = float(scale.sum())
        self.view_columns = [self.view_table[:, c].contiguous() for c in range(self.dim + 1)]
        spiders = range(self.num_spiders)
        self.mate_index = torch.tensor([[j for j in spiders if j != l] for l in spiders], dtype=torch.long)
        # The fly sort key of the agent views: distance | slot | cell + 1 | nearest other spider's distance
        # (at most the reach, below FAR, a power of two: FAR & key_mask[1] is 0)
        other_bits, cell_bits = int(scale.sum()).bit_length(), width.bit_length()
        slot_bits = (self.num_flies - 1).bit_length()
        self.key_shift = (slot_bits + cell_bits + other_bits, cell_bits + other_bits, other_bits)
        self.key_mask = ((1 << cell_bits) - 1, (1 << other_bits) - 1)
        self.row_length = width
        self._scratch_cache = {}

    def _index(self, p: torch.Tensor) -> torch.Tensor:
        return p[..., 0] * self.size[1] + p[..., 1] if self.dim == 2 else p[..., 0]

    # -- construction helpers -------------------------------------------------------------
    def _cells(self, name: str, positions, count: int) -> torch.Tensor | None:
        if positions is None:
            return None
        try:
            t = torch.as_tensor(positions)
        except (TypeError, ValueError, RuntimeError):  # ragged or not numbers: refused below
            t = torch.empty(0)
        if self.dim == 1 and t.dim() == 1:
            t = t.unsqueeze(-1)
        if t.shape != (count, self.dim) or t.is_floating_point() or t.is_complex() or t.dtype == torch.bool:
            raise ValueError(f"{name} must hold {count} positions of {self.dim} integer coordinates, got {positions!r}")
        t = t.long()
        if ((t < 0) | (t >= torch.tensor(self.size))).any():
            raise ValueError(f"{name} has a position outside size={self.size!r}: {positions!r}")
        return self._index(t).to(self.state_dtype)

    def _check_flies(self, flies: torch.Tensor, spiders: torch.Tensor | None) -> None:
        if len(set(flies.tolist())) < len(flies):
            raise ValueError(f"flies must start on distinct cells, got {self.coords[flies.long()].tolist()}")
        if spiders is not None:
            under = set(flies.tolist()) & set(spiders.tolist())
            if under:
                raise ValueError(f"a fly starts under a spider at {self.coords[sorted(under)].tolist()}")

    def config(self) -> dict:
        def positions(cells):
            return None if cells is None else self.coords[cells.long()].tolist()

        return {
            "name": "spiders_flies",
            "size": list(self.size),
            "spiders": self.num_spiders,
            "flies": self.num_flies,
            "fly_motion": self.fly_motion,
            "stage_cost": self.stage_cost,
            "stay": self.stay,
            "spider_start": positions(self.spider_start),
            "fly_start": positions(self.fly_start),
        }

    def make_state(self, spiders, flies) -> torch.Tensor:
        """One state from positions (coordinates, or plain ints on a line); a fly given as None is
        already caught."""
        s = self._cells("spiders", spiders, self.num_spiders)
        if len(flies) != self.num_flies:
            raise ValueError(f"flies must hold {self.num_flies} positions, got {flies!r}")
        f = torch.full((self.num_flies,), -1, dtype=self.state_dtype)
        alive = [i for i, p in enumerate(flies) if p is not None]
        if alive:
            cells = self._cells("flies", [flies[i] for i in alive], len(alive))
            self._check_flies(cells, s)
            f[alive] = cells
        return torch.cat([s, f])

    def positions(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """`(spiders long[*, m, d], flies long[*, f, d])` coordinates; a caught fly's are -1."""
        c = self.coords[x.long()]
        return c[..., : self.num_spiders, :], c[..., self.num_spiders :, :]

    def scene(self, x: torch.Tensor) -> Scene:
        """Spiders and the surviving flies; a line is drawn as one row."""
        spiders, flies = self.positions(x)
        flies = flies[flies[:, -1] >= 0]
        if self.dim == 1:
            spiders, flies = (torch.cat([torch.zeros_like(p), p], dim=-1) for p in (spiders, flies))
        return Scene.of(self.size if self.dim == 2 else (1, self.size[0]), spiders, flies)

    # -- the Problem contract --------------------------------------------------------------
    def initial_states(self, n: int, generator: torch.Generator | None = None) -> torch.Tensor:
        n = validation.positive_int("n", n)
        if self.spider_start is not None:
            spiders = self.spider_start.long().expand(n, -1)
        else:  # uniform over the cells, or over the cells free of the given flies
            keys = torch.rand(n, self.num_spiders, self.num_cells, generator=generator)
            if self.fly_start is not None:
                keys[:, :, self.fly_start.long()] = 2.0
            spiders = keys.argmin(-1)
        if self.fly_start is not None:
            flies = self.fly_start.long().expand(n, -1)
        else:  # distinct cells not under a spider: the f smallest keys, spider cells excluded
            keys = torch.rand(n, self.num_cells, generator=generator)
            keys.scatter_(1, spiders, 2.0)
            flies = keys.topk(self.num_flies, dim=1, largest=False).indices
        return torch.cat([spiders, flies], dim=1).to(self.state_dtype)

    def control_mask(self, x: torch.Tensor) -> torch.Tensor:
        return torch.ones(*x.shape[:-1], self.num_agents, self.num_controls, dtype=torch.bool, device=x.device)

    def disturbance_from_uniform(self, uniform: torch.Tensor) -> torch.Tensor:
        """A fly's disturbance: one of `DISTURBANCE_LEVELS` levels (evasive flies pick among their
        best moves by it); a random fly's is the level modulo its number of moves (the move it
        makes), a stationary fly's 0: each the values of `disturbance_support`."""
        if self.fly_motion == "stationary":
            return torch.zeros(uniform.shape, dtype=torch.long, device=uniform.device)
        w = (uniform * DISTURBANCE_LEVELS).long().clamp_(max=DISTURBANCE_LEVELS - 1)
        if self.fly_motion == "random":  # a table read, several times faster than an integer remainder
            return self.random_move.index_select(0, w.view(-1)).view(w.shape)
        return w

    @property
    def is_deterministic(self) -> bool:
        return self.fly_motion == "stationary"

    def disturbance_support(self):
        if self.fly_motion == "stationary":
            return (
                torch.zeros(1, self.num_flies, dtype=torch.long, device=self.device),
                torch.ones(1, dtype=torch.float64, device=self.device),
            )
        levels = self.fly_move_table.shape[1] if self.fly_motion == "random" else DISTURBANCE_LEVELS
        if levels**self.num_flies > MAX_SUPPORT:
            raise ValueError(
                f"the disturbance support of {self.num_flies} {self.fly_motion} flies has "
                f"{levels**self.num_flies} elements, more than {MAX_SUPPORT}: too large for exact DP"
            )
        values = torch.tensor(
            list(itertools.product(range(levels), repeat=self.num_flies)), dtype=torch.long, device=self.device
        )
        return values, torch.full((len(values),), 1.0 / len(values), dtype=torch.float64, device=self.device)

    def is_terminal(self, x: torch.Tensor) -> torch.Tensor:
        return x[..., self.num_spiders :].amax(-1) < 0  # every fly caught

    def step(self, x: torch.Tensor, u: torch.Tensor, w: torch.Tensor):
        """One stage (module docstring); controls must be `long[*batch, m]` in [0, q) (they index
        `spider_moves`)."""
        m, f, batch = self.num_spiders, self.num_flies, x.shape[:-1]
        index = u.reshape(-1, m).to(torch.int32, copy=True) if u.shape == (*batch, m) else u
        validation.step_controls(self, x, u, index)
        x = x.reshape(-1, x.shape[-1])
        spiders, flies = x[:, :m], x[:, m:]
        live = flies.amax(-1) >= 0
        moved = self.spider_moves.index_select(0, index.add_(spiders, alpha=self.num_controls).view(-1)).view(-1, m)
        if not bool(live.all()):
            moved = torch.where(live.unsqueeze(-1), moved, spiders)
        occupied = self._board(moved)
        caught = occupied(flies)
        after = flies
        if self.fly_motion != "stationary":  # a fly is caught on a spider's cell before it moves or after
            after = self._fly(flies, moved, torch.broadcast_to(w, (*batch, f)).reshape(-1, f))
            caught |= occupied(after)
        after = after.masked_fill(caught, -1)
        if self.stage_cost == "time":
            cost = live.to(torch.float32)
        else:
            cost = live.to(torch.float32) + (moved != spiders).sum(-1, dtype=torch.float32)
        return torch.cat([moved, after], dim=-1).view(*batch, x.shape[-1]), cost.view(batch)

    def __getstate__(self) -> dict:
        """The problem without its scratch buffers, so that its pickle (what a backend sends to its
        workers, `marl_api.backends.shared`) does not grow or change as the problem is used."""
        return {**self.__dict__, "_scratch_cache": {}}

    def _scratch(self, name: str, n: int, make) -> torch.Tensor:
        """The first n entries of `make(size)` for a size >= n, kept between stages."""
        cached = self._scratch_cache.get(name)
        if cached is None or len(cached) < n:
            cached = self._scratch_cache[name] = make(max(n, 1 << 16))
        return cached[:n]

    def _offsets(self, n: int, per_state: int) -> torch.Tensor:
        """`[n * per_state]`: where the board row of the state of each entry of a flattened
        `[n, per_state]` tensor of cells starts, plus 1 (the caught cell -1 is at the row's start)."""

        def make(size):
            offsets = torch.arange(size, device=self.device) // per_state * self.row_length + 1
            return offsets.to(torch.int32) if size * self.row_length < 1 << 31 else offsets

        return self._scratch(f"offsets{per_state}", n * per_state, make)

    def _board(self, spiders: torch.Tensor):
        """`occupied(cells[n, k]) -> bool[n, k]`: which cells (-1: caught) a spider of the same state
        occupies, read from a board of `row_length` entries a state, the cell c at c + 1."""
        n, m = spiders.shape
        board = torch.zeros(n * self.row_length, dtype=torch.bool, device=spiders.device)
        spider_cells = (self._offsets(n, m) + spiders.reshape(-1)).long()
        board.scatter_(
            0,
            spider_cells,
            self._scratch("true", n * m, lambda size: torch.ones(size, dtype=torch.bool, device=self.device)),
        )

        def occupied(cells: torch.Tensor) -> torch.Tensor:
            return board.index_select(0, self._offsets(n, cells.shape[1]) + cells.reshape(-1)).view(cells.shape)

        return occupied

    def _fly(self, flies: torch.Tensor, spiders: torch.Tensor, w: torch.Tensor) -> torch.Tensor:
        """The flies' cells after their move (`int16[n, f]`; a caught fly stays at -1)."""
        if self.fly_motion == "random":
            index = w.to(torch.int32, copy=True).add_(flies, alpha=DISTURBANCE_LEVELS).add_(DISTURBANCE_LEVELS)
            return self.fly_moves.index_select(0, index.view(-1)).view(flies.shape)
        options = self.fly_move_table[flies.long()].long()  # [n, f, n_moves]
        gap = self.distance[options.unsqueeze(-1), spiders.long()[..., None, None, :]].amin(-1)
        best = gap == gap.amax(-1, keepdim=True)
        pick = (w % best.sum(-1)).unsqueeze(-1) + 1
        choice = (best & (best.long().cumsum(-1) == pick)).long().argmax(-1, keepdim=True)
        return options.gather(-1, choice).squeeze(-1).to(self.state_dtype)

    def features(self, x: torch.Tensor) -> torch.Tensor:
        """Spider cells, fly cells with alive flags, and spider-to-fly offsets, scaled to [-1, 1]."""
        spiders, flies = self.positions(x)
        scale = (torch.tensor(self.size, device=x.device) - 1).clamp(min=1).to(torch.float32)
        alive = (flies[..., :1] >= 0).to(torch.float32)
        spiders = spiders.to(torch.float32) / scale
        flies = flies.to(torch.float32) / scale * alive
        offsets = (flies.unsqueeze(-3) - spiders.unsqueeze(-2)) * alive.unsqueeze(-3)
        batch = x.shape[:-1]
        return torch.cat(
            [
                spiders.reshape(*batch, -1),
                flies.reshape(*batch, -1),
                alive.reshape(*batch, -1),
                offsets.reshape(*batch, -1),
            ],
            dim=-1,
        )

    def agent_features(self, x: torch.Tensor) -> torch.Tensor:
        """Spider l's egocentric view, scaled to [-1, 1]: its own cell; the flies sorted by their
        distance from it (nearest first, the first slot on a tie, caught flies last), each with
        its offset from the spider, distance, alive flag and the distance of the nearest other
        spider to it; then the other spiders' offsets in their index order. Caught flies' entries
        are 0.

        Computed column by column on `[m, n]` tensors, the batch last (as the heuristic is): each
        fly's sort key packs (distance from spider l, slot, cell, distance of the nearest other
        spider) into one `int64`, so that one compare-exchange network over the f keys
        (`sorted_columns`) sorts the flies and carries what their columns need; the offsets come
        from the pair tables `view_columns`. The result is a `[*B, m, F]` view of a `[m, F, n]`
        tensor (a matrix product reads it without a copy)."""
        m, f, d = self.num_spiders, self.num_flies, self.dim
        batch = x.shape[:-1]
        cells = torch.empty(m + f, x[..., 0].numel(), dtype=torch.int64, device=x.device).copy_(
            x.reshape(-1, m + f).t()
        )
        spiders = cells[:m]
        rows = spiders * self.row_length  # [m, n]
        keys = []
        for j in range(f):
            cell = cells[m + j] + 1  # [n]: 0 when caught
            distance = self.view_key.index_select(0, (rows + cell).view(-1)).view(rows.shape)
            key = (distance << self.key_shift[0]).bitwise_or_((cell << self.key_shift[2]) | (j << self.key_shift[1]))
            if m > 1:  # a caught fly's FAR has no bit in the mask
                key.bitwise_or_(self._nearest_other(distance).bitwise_and_(self.key_mask[1]))
            keys.append(key)
        keys = sorted_columns(keys)
        columns = [self.cell_position[:, c].index_select(0, spiders.reshape(-1)).view(rows.shape) for c in range(d)]
        alive, nearest = [], []
        for key in keys:
            pair = (rows + ((key >> self.key_shift[2]) & self.key_mask[0])).view(-1)
            columns += [table.index_select(0, pair).view(rows.shape) for table in self.view_columns]
            alive.append((key < FAR << self.key_shift[0]).to(torch.float32))
            nearest.append((key & self.key_mask[1]).to(torch.float32) / self.reach)
        columns += alive + nearest
        mates = (rows.unsqueeze(1) + spiders[self.mate_index] + 1).view(-1)  # [m, m - 1, n]
        mate_view = [table.index_select(0, mates).view(m, m - 1, rows.shape[1]) for table in self.view_columns[:d]]
        columns += [mate_view[c][:, k] for k in range(m - 1) for c in range(d)]
        return torch.stack(columns, dim=1).permute(2, 0, 1).reshape(*batch, m, len(columns))

    def entities(self, x: torch.Tensor) -> Entities:
        """The spiders, then the flies (present while alive): positions, their coordinates scaled to
        [0, 1] (a caught fly's are -1 and masked); features, the same coordinates, so that an
        agent's view knows where the borders are."""
        spiders, flies = self.positions(x)
        scale = (torch.tensor(self.size, device=x.device) - 1).clamp(min=1).to(torch.float32)
        cells = torch.cat([spiders, flies], dim=-2).to(torch.float32) / scale
        present = torch.cat([torch.ones_like(spiders[..., 0], dtype=torch.bool), flies[..., 0] >= 0], dim=-1)
        return Entities(cells, cells, present)

    def _nearest_other(self, distance: torch.Tensor) -> torch.Tensor:
        """`[m, n]`: for spider l, the least of `distance[j, n]` over the spiders j != l (the
        lesser of the minima before l and after l, element-wise: a reduction over a short first
        dimension is many times slower)."""
        m = len(distance)
        before, after = [None] * m, [None] * m
        for l in range(1, m):
            before[l] = distance[0] if l == 1 else torch.minimum(before[l - 1], distance[l - 1])
        for l in range(m - 2, -1, -1):
            after[l] = distance[m - 1] if l == m - 2 else torch.minimum(after[l + 1], distance[l + 1])
        return torch.stack([a if b is None else b if a is None else torch.minimum(a, b) for a, b in zip(after, before)])

    def base_policy(self) -> NearestFlyPolicy:
        return NearestFlyPolicy(self)

    def __repr__(self) -> str:
        return (
            f"SpidersAndFlies(size={self.size}, spiders={self.num_spiders}, flies={self.num_flies}, "
            f"fly_motion={self.fly_motion!r}, stage_cost={self.stage_cost!r})"
        )
