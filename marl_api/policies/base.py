"""Policies: maps from states `x[*batch]` to joint controls `long[*batch, m]`, and the one call
signature that every policy and controller shares, `controller(x, generator=None)`."""

from __future__ import annotations

import inspect
from typing import Protocol, runtime_checkable

import torch


@runtime_checkable
class Policy(Protocol):
    """`policy(x, generator=None) -> long[*batch, m]`: the call of every policy and controller of
    the library. A deterministic policy (a heuristic, a network, a tabular policy) ignores the
    generator; a rollout controller draws the seed of its decision from it (`marl_api.rollout`).
    A policy of one's own may take the states alone, `x -> u` (a problem's heuristic, a lambda):
    `as_controller` gives it this signature."""

    def __call__(self, x: torch.Tensor, generator: torch.Generator | None = None) -> torch.Tensor: ...


class StatesOnly:
    """A policy of the states alone, `x -> u`, called as every controller is: the generator is
    not used."""

    def __init__(self, policy):
        self.policy = policy

    def __call__(self, x: torch.Tensor, generator: torch.Generator | None = None) -> torch.Tensor:
        return self.policy(x)

    def __repr__(self) -> str:
        return repr(self.policy)


def as_controller(policy) -> Policy:
    """`policy` with the call signature of `Policy`: `policy` itself when it takes the generator
    (every policy and controller of the library does), else `StatesOnly(policy)`. The one place
    where a callable of one's own meets the library's signature: the evaluation
    (`marl_api.evaluation.evaluate`, PettingZoo's, the trainer's episode GIF) and the controller
    catalogue (`marl_api.catalogue`) take what they are given through it."""
    if not callable(policy):
        raise TypeError(f"a policy is a callable x -> u, got {policy!r}")
    try:
        inspect.signature(policy).bind(None, None)
    except (TypeError, ValueError):  # it takes the states alone (or shows no signature to read)
        return StatesOnly(policy)
    return policy


class ConstantPolicy:
    """The same joint control at every state (the base policies of the team games, Examples 3, 5, 6)."""

    def __init__(self, controls, state_ndim: int = 1):
        self.controls = torch.as_tensor(controls, dtype=torch.long, device="cpu")
        self.state_ndim = state_ndim

    def __call__(self, x: torch.Tensor, generator: torch.Generator | None = None) -> torch.Tensor:
        batch = x.shape[: x.dim() - self.state_ndim]
        return self.controls.to(x.device).expand(*batch, -1).clone()

    def __repr__(self) -> str:
        return f"ConstantPolicy({self.controls.tolist()})"
