"""Base policies of pursuit (`marl_api.problems.pursuit`): greedy and surround-aware.

Both move along shortest paths of the grid with its obstacles (breadth-first search,
`nearest_damage.shortest_path_lengths`); among the first moves of equally short paths the lowest
PettingZoo action wins (0: x-1, 1: x+1, 2: y+1, 3: y-1), and a pursuer with nowhere to go stays
(action 4).

- `GreedyPursuitPolicy`: every pursuer heads for its nearest surviving evader (ties: the evader
  listed first) and stays on it once there: the natural heuristic for `surround=False`, where
  `n_catch` pursuers on an evader's cell catch it.
- `SurroundPursuitPolicy`: the pursuers, in order, each claim the nearest free neighbour cell of a
  surviving evader that no earlier pursuer claimed (ties: evader order, then PettingZoo's
  surround order x-1, x+1, y+1, y-1) and head for it, so that they spread over the positions whose
  occupation catches an evader under `surround=True`.

Neither coordinates which evader to surround; rollout improves on that.
"""

from __future__ import annotations

import torch

from marl_api.policies.nearest_damage import shortest_path_lengths
from marl_api.tables import lookup


def grid_paths(move_table: torch.Tensor, stay: int) -> tuple[torch.Tensor, torch.Tensor]:
    """`(distance int16[N + 1, N + 1], toward uint8[N + 1, N + 1])` from `move_table[N, q]` (the cell
    each action leads to). `distance[s, t]` counts moves from s to t, N where t is unreachable;
    `toward[s, t]` is the lowest action one move closer to t, `stay` where none is. The extra last
    row and column, index N (a caught evader, or nowhere), are unreachable."""
    n = len(move_table)
    moves = [k for k in range(move_table.shape[1]) if k != stay]
    lengths = shortest_path_lengths(move_table[:, [stay] + moves])
    distance = torch.full((n + 1, n + 1), n, dtype=torch.int16, device=move_table.device)
    distance[:n, :n] = lengths
    after = lengths[move_table[:, moves]]  # [s, move, t]
    closer = (after == (lengths - 1).unsqueeze(1)) & (lengths < n).unsqueeze(1)
    toward = torch.full((n + 1, n + 1), stay, dtype=torch.uint8, device=move_table.device)
    first = torch.tensor(moves, dtype=torch.uint8, device=move_table.device)[closer.to(torch.uint8).argmax(1)]
    toward[:n, :n] = torch.where(closer.any(1), first, stay)
    return distance, toward


class GreedyPursuitPolicy:
    def __init__(self, problem):
        self.problem = problem
        self.distance, self.toward = problem.paths

    def __call__(self, x: torch.Tensor, generator: torch.Generator | None = None) -> torch.Tensor:
        n, N = self.problem.n_pursuers, self.problem.num_cells
        pursuers, evaders = x[..., :n].long(), x[..., n:-1].long()
        on = torch.where(evaders >= 0, evaders, N)  # N: unreachable, a caught evader
        gap = lookup(self.distance, pursuers.unsqueeze(-1), on.unsqueeze(-2))  # [*, n, E]
        target = on.gather(-1, gap.argmin(-1))
        return lookup(self.toward, pursuers, target).long()

    def __repr__(self) -> str:
        return "GreedyPursuitPolicy()"


class SurroundPursuitPolicy:
    def __init__(self, problem):
        self.problem = problem
        self.distance, self.toward = problem.paths
        self.unreachable = problem.num_cells

    def __call__(self, x: torch.Tensor, generator: torch.Generator | None = None) -> torch.Tensor:
        p = self.problem
        batch = x.shape[:-1]
        x = x.reshape(-1, x.shape[-1])
        n, N = p.n_pursuers, p.num_cells
        pursuers, evaders = x[:, :n].long(), x[:, n:-1].long()
        on = torch.where(evaders >= 0, evaders, N)
        slots = lookup(p.surround_cells, on).reshape(len(x), -1)  # [B, 4E], N: none
        claimed = torch.zeros(len(x), N + 1, dtype=torch.bool, device=x.device)
        u = torch.empty_like(pursuers)
        for j in range(n):
            gap = lookup(self.distance, pursuers[:, j : j + 1], slots).masked_fill(
                claimed.gather(1, slots), self.unreachable
            )
            low, k = gap.min(-1)
            target = torch.where(low < self.unreachable, slots.gather(1, k[:, None]).squeeze(1), N)
            claimed[torch.arange(len(x), device=x.device), target] = True
            u[:, j] = lookup(self.toward, pursuers[:, j], target).long()
        return u.reshape(*batch, n)

    def __repr__(self) -> str:
        return "SurroundPursuitPolicy()"
