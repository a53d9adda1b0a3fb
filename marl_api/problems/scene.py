"""What an episode animation draws of one state: a grid, the agents, their targets, obstacles.

A problem that can be pictured on a grid returns a `Scene` from `Problem.scene(x)`; the trainer's
episode GIF (`marl_api.training.animation`) draws any problem that does, a user's included.
"""

from __future__ import annotations

from typing import NamedTuple

import torch


def _cells(cells) -> torch.Tensor:
    return torch.as_tensor(cells, dtype=torch.long).reshape(-1, 2)


class Scene(NamedTuple):
    """`shape`: the grid's (rows, cols); `agents`: `long[m, 2]` (row, col) of each agent, drawn as
    discs in the agent's colour; `targets`: `long[k, 2]` cells of what the agents pursue (flies,
    evaders, damaged sites), drawn as crosses; `obstacles`: `long[o, 2]` cells drawn grey."""

    shape: tuple[int, int]
    agents: torch.Tensor
    targets: torch.Tensor
    obstacles: torch.Tensor

    @classmethod
    def of(cls, shape, agents, targets, obstacles=()) -> Scene:
        """A scene from cell lists or tensors of any integer dtype."""
        return cls((int(shape[0]), int(shape[1])), _cells(agents), _cells(targets), _cells(obstacles))
