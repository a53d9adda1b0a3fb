"""The greedy base policy of spiders and flies: each spider steps toward its nearest surviving fly.

Distances are Manhattan. On a line a spider equally far from a fly on each side goes right
(Example 2). On a grid ties between flies go to the fly listed first, and the spider moves along
the axis on which the fly is farther, rows first on a tie. When every fly is caught the control is
0 (the state is terminal and nothing moves). The problem's lookup tables hold these rules:
`nearest_key` gives each (fly slot, spider cell, fly cell) a key whose minimum over the slots
names the nearest fly, the first on a tie; `toward` the control toward a cell.

The batch is the last dimension of every intermediate tensor (`[agents, n]`, `[flies, spiders,
n]`), so that each operation runs along long contiguous rows.
"""

from __future__ import annotations

import torch


class NearestFlyPolicy:
    def __init__(self, problem):
        self.problem = problem
        self._positions = torch.arange(0, dtype=torch.int32, device=problem.device)

    def __getstate__(self) -> dict:
        """The policy without its kept `_arange` buffer (see `SpidersAndFlies.__getstate__`)."""
        return {**self.__dict__, "_positions": torch.arange(0, dtype=torch.int32, device=self.problem.device)}

    def _arange(self, n: int) -> torch.Tensor:
        """`int32[n]`: 0..n-1 (kept between calls)."""
        if len(self._positions) < n:
            self._positions = torch.arange(max(n, 1 << 12), dtype=torch.int32, device=self.problem.device)
        return self._positions[:n]

    def __call__(self, x: torch.Tensor, generator: torch.Generator | None = None) -> torch.Tensor:
        p = self.problem
        m, f = p.num_spiders, p.num_flies
        batch, x = x.shape[:-1], x.reshape(-1, x.shape[-1])
        n = len(x)
        cells = torch.empty(m + f, n, dtype=torch.int32, device=x.device).copy_(x.t())  # [m + f, n]
        rows = cells[:m].mul_(p.row_length).add_(1)  # a spider's row, at its cell -1
        flies = cells[m:]
        index = rows.unsqueeze(0) + (flies.unsqueeze(1) + p.slot_offsets.view(f, 1, 1))  # [f, m, n]
        keys = p.nearest_key.index_select(0, index.view(-1)).view(f, m, n)
        key = keys[0].clone()
        for j in range(1, f):
            torch.minimum(key, keys[j], out=key)
        slot = key.bitwise_and_(p.fly_slots - 1)  # [m, n]: the nearest fly's slot
        target = flies.reshape(-1).index_select(0, slot.mul_(n).add_(self._arange(n)).view(-1)).view(m, n)
        toward = torch.empty(n, m, dtype=torch.int32, device=x.device).copy_(rows.add_(target).t())
        return p.toward.index_select(0, toward.view(-1)).view(*batch, m)

    def __repr__(self) -> str:
        return "NearestFlyPolicy()"
