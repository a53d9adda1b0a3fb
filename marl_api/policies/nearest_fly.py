"""The greedy base policy of spiders and flies: each spider steps toward its nearest surviving fly.

Distances are Manhattan. On a line a spider equally far from a fly on each side goes right
(Example 2). On a grid ties between flies go to the fly listed first, and the spider moves along
the axis on which the fly is farther, rows first on a tie. A spider's control when every fly is
caught is control 0 (the state is terminal and nothing moves).
"""
from __future__ import annotations

import torch

BIG = 1 << 14


class NearestFlyPolicy:
    def __init__(self, problem):
        self.problem = problem

    def __call__(self, x: torch.Tensor) -> torch.Tensor:
        p = self.problem
        m = p.num_spiders
        spiders = x[..., :m, :].long()
        flies = x[..., m:, :].long()
        alive = flies[..., 0] >= 0
        offset = flies.unsqueeze(-3) - spiders.unsqueeze(-2)  # [*, m, f, d]
        dist = offset.abs().sum(-1).masked_fill(~alive.unsqueeze(-2), BIG)
        if p.dim == 1:
            nearest = dist.amin(-1, keepdim=True)
            right = ((dist == nearest) & (offset[..., 0] > 0)).any(-1)
            left_index, right_index = (1, 2) if p.stay else (0, 1)
            return torch.where(right, right_index, left_index)
        target = offset.gather(-2, dist.argmin(-1)[..., None, None].expand(*dist.shape[:-1], 1, 2)).squeeze(-2)
        along_rows = target[..., 0].abs() >= target[..., 1].abs()
        row_move = torch.where(target[..., 0] > 0, 1, 2)
        col_move = torch.where(target[..., 1] > 0, 3, 4)
        u = torch.where(along_rows, row_move, col_move)
        return torch.where(alive.any(-1, keepdim=True), u, 0)

    def __repr__(self) -> str:
        return "NearestFlyPolicy()"
