"""The held-out couriers problem (tests/couriers.py) with its entities, as its user would add them to
train with `policy.view=entities` (the library's egocentric view) instead of a hand-written
`agent_features`."""

from __future__ import annotations

import torch

from couriers import Couriers
from marl_api.problems import Entities


class CouriersEntities(Couriers):
    def entities(self, x):
        """The couriers, the packages (present while waiting) and the depot: positions, the (row,
        col) cells scaled to [0, 1]; features, the same cells, the courier's load and a depot flag."""
        where, loads, packages = self.parts(x)
        depot = torch.zeros_like(where[..., :1, :])
        cells = torch.cat([where, packages, depot], dim=-2).to(torch.float32) / (self.size - 1)
        load = torch.cat([loads, torch.zeros_like(packages[..., 0]), torch.zeros_like(depot[..., 0])], dim=-1)
        flag = torch.zeros_like(load)
        flag[..., -1] = 1
        features = torch.cat([cells, load.unsqueeze(-1).float(), flag.unsqueeze(-1).float()], dim=-1)
        present = torch.cat(
            [
                torch.ones_like(loads, dtype=torch.bool),
                packages[..., 0] >= 0,
                torch.ones_like(depot[..., 0], dtype=torch.bool),
            ],
            dim=-1,
        )
        return Entities(cells, features, present)
