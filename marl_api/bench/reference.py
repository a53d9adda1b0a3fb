"""A plain-Python reference for the `simulate` suite: grid spiders and flies with random flies and
the `time` cost, one trajectory at a time, with ints and lists and no torch.

It is written from the rules in `marl_api.problems.spiders_flies` (moves clamped at the border,
capture after the spiders move and again after the flies move, cost 1 a stage while a fly is
alive), the base policy of `marl_api.policies.nearest_fly` (nearest fly by Manhattan distance, the
first listed on a tie; along the farther axis, rows first on a tie) and the counter-based streams
of `marl_api.streams` (the same hash, so the same trajectories). It is what a straightforward
simulator would be, and a check: its costs must equal the batched engine's exactly.
"""

from __future__ import annotations

import struct

from marl_api.problems.spiders_flies import DISTURBANCE_LEVELS, GRID_MOVES
from marl_api.streams import combine_int, mix_int


def state_key(state: list[int], seed: int) -> int:
    h = mix_int(seed)
    for value in state:
        h = combine_int(h, value)
    return h


def disturbances(key: int, time: int, count: int) -> list[int]:
    """The fly disturbances of stage `time`: uniforms `(bits >> 8) / 2^24`, times 60 rounded to
    float32 as the engine computes it, truncated."""
    h = combine_int(key, time)
    out = []
    for i in range(count):
        uniform = (combine_int(h, i) >> 8) / (1 << 24)
        scaled = struct.unpack("f", struct.pack("f", uniform * DISTURBANCE_LEVELS))[0]
        out.append(min(int(scaled), DISTURBANCE_LEVELS - 1))
    return out


class GridReference:
    """`rows x cols` grid, `spiders` spiders; a state is a list of cells, spiders then flies, -1
    for a caught fly."""

    def __init__(self, rows: int, cols: int, spiders: int):
        self.rows, self.cols, self.spiders = rows, cols, spiders

    def move(self, cell: int, control: int) -> int:
        row, col = divmod(cell, self.cols)
        d_row, d_col = GRID_MOVES[control]
        row = min(max(row + d_row, 0), self.rows - 1)
        col = min(max(col + d_col, 0), self.cols - 1)
        return row * self.cols + col

    def base_control(self, spider: int, flies: list[int]) -> int:
        row, col = divmod(spider, self.cols)
        best, target = None, None
        for fly in flies:
            if fly < 0:
                continue
            fly_row, fly_col = divmod(fly, self.cols)
            distance = abs(fly_row - row) + abs(fly_col - col)
            if best is None or distance < best:
                best, target = distance, (fly_row - row, fly_col - col)
        if target is None:
            return 0
        d_row, d_col = target
        if abs(d_row) >= abs(d_col):
            return 1 if d_row > 0 else 2
        return 3 if d_col > 0 else 4

    def step(self, state: list[int], w: list[int]) -> tuple[list[int], float]:
        """One stage under the base policy."""
        spiders, flies = state[: self.spiders], state[self.spiders :]
        if all(fly < 0 for fly in flies):
            return state, 0.0
        moved = [self.move(s, self.base_control(s, flies)) for s in spiders]
        occupied = set(moved)
        after = []
        for fly, disturbance in zip(flies, w):
            if fly < 0 or fly in occupied:
                after.append(-1)
                continue
            fly = self.move(fly, disturbance % len(GRID_MOVES))
            after.append(-1 if fly in occupied else fly)
        return moved + after, 1.0

    def cost_to_go(self, state: list[int], seed: int, sample: int) -> tuple[float, int]:
        """`(cost, stages)` of the base policy from `state` on the stream of (seed, state, sample),
        the trajectory that `q_factors` simulates for the candidate mu(state)."""
        key = combine_int(state_key(state, seed), sample)
        flies = len(state) - self.spiders
        cost, stages = 0.0, 0
        while any(fly >= 0 for fly in state[self.spiders :]):
            state, g = self.step(state, disturbances(key, stages, flies))
            cost += g
            stages += 1
        return cost, stages
