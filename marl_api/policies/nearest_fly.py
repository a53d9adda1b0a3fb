"""The greedy base policy of spiders and flies: each spider steps toward its nearest surviving fly.

Distances are Manhattan. On a line a spider equally far from a fly on each side goes right
(Example 2). On a grid ties between flies go to the fly listed first, and the spider moves along
the axis on which the fly is farther, rows first on a tie. When every fly is caught the control is
0 (the state is terminal and nothing moves). The problem's lookup tables (`nearest_key`, `toward`)
hold these rules.
"""
from __future__ import annotations

import torch


class NearestFlyPolicy:
    def __init__(self, problem):
        self.problem = problem

    def __call__(self, x: torch.Tensor) -> torch.Tensor:
        p = self.problem
        spiders, flies = x[..., : p.num_spiders].long(), x[..., p.num_spiders:].long()
        key = p.nearest_key[spiders.unsqueeze(-1), flies.unsqueeze(-2)]  # [*, m, f]
        target = flies.gather(-1, key.argmin(-1))
        return p.toward[spiders, target]

    def __repr__(self) -> str:
        return "NearestFlyPolicy()"
