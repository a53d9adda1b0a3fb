"""The greedy base policy of the repair problem: each robot heads for its nearest damaged site.

Distances are graph shortest-path lengths (numbers of moves), computed once by breadth-first
search from every site. A robot on a damaged site stays (staying keeps the site repaired); a robot
with no damaged site reachable stays. Ties: among equally near damaged sites the one with the
lowest index, and among the first moves of equally short paths the lowest control index (on a
grid +row, -row, +col, -col: rows first; on an edge list the lowest-numbered neighbour). The
robots do not coordinate: several may head for the same site, which is what rollout improves on.
"""

from __future__ import annotations

import torch


def shortest_path_lengths(neighbours: torch.Tensor) -> torch.Tensor:
    """`int16[N, N]`: moves from site s to site t, N (more than any path) where t is unreachable.

    `neighbours[s, k]` is the site that control k leads to from s (s itself where it leads
    nowhere). Breadth-first search from every site at once, one level a step.
    """
    n = len(neighbours)
    dist = torch.full((n, n), n, dtype=torch.int16, device=neighbours.device)
    frontier = torch.eye(n, dtype=torch.bool, device=neighbours.device)
    dist[frontier] = 0
    for level in range(1, n):
        reached = torch.zeros(n, n, device=neighbours.device)
        source = frontier.to(torch.float32)
        for k in range(1, neighbours.shape[1]):
            reached.index_add_(1, neighbours[:, k], source)
        frontier = (reached > 0) & (dist == n)
        if not frontier.any():
            break
        dist[frontier] = level
    return dist


class NearestDamagePolicy:
    def __init__(self, problem):
        self.problem = problem
        neighbours = problem.neighbours
        self.dist = shortest_path_lengths(neighbours)
        n = len(neighbours)
        # toward[s, t]: the lowest control whose site is one move closer to t; 0 (stay) where none is
        # (t = s, or t unreachable). Absent controls lead to s itself and so are never one closer.
        after = self.dist[neighbours]  # [s, k, t]
        on_path = after == (self.dist - 1).unsqueeze(1)
        self.toward = on_path.to(torch.uint8).argmax(1)
        self.unreachable = n

    def __call__(self, x: torch.Tensor, generator: torch.Generator | None = None) -> torch.Tensor:
        m = self.problem.num_agents
        sites = x[..., :m].long()
        damaged = x[..., m:] > 0
        dist = self.dist[sites].masked_fill(~damaged.unsqueeze(-2), self.unreachable)  # [*, m, N]
        target = dist.argmin(-1)
        u = self.toward[sites, target]
        return torch.where(dist.amin(-1) < self.unreachable, u, 0)

    def __repr__(self) -> str:
        return "NearestDamagePolicy()"
