"""Policies: deterministic maps from states `x[*batch]` to joint controls `long[*batch, m]`."""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import torch


@runtime_checkable
class Policy(Protocol):
    """`policy(x) -> long[*batch, m]`, deterministic. Controllers satisfy it too, with a generator."""

    def __call__(self, x: torch.Tensor) -> torch.Tensor: ...


class ConstantPolicy:
    """The same joint control at every state (the base policies of the team games, Examples 3, 5, 6)."""

    def __init__(self, controls, state_ndim: int = 1):
        self.controls = torch.as_tensor(controls, dtype=torch.long)
        self.state_ndim = state_ndim

    def __call__(self, x: torch.Tensor) -> torch.Tensor:
        batch = x.shape[: x.dim() - self.state_ndim]
        return self.controls.expand(*batch, -1).clone()

    def __repr__(self) -> str:
        return f"ConstantPolicy({self.controls.tolist()})"
