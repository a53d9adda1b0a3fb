"""Phase 1 of an iteration (Fig. 7): states sampled from trajectories of the base policy mu^k.

`trajectories` episodes start from random initial states and advance together; at each stage
every agent applies mu^k's control, or with probability `exploration` a control drawn uniformly
from U^l(x). The non-terminal states visited are pooled and `states` of them drawn without
replacement (all of them when fewer were visited).
"""

from __future__ import annotations

import math

import torch

from marl_api import validation
from marl_api.episodes import play


def random_controls(mask: torch.Tensor, generator: torch.Generator) -> torch.Tensor:
    """`long[B, m]`: for each agent a control drawn uniformly from its valid ones (`mask[B, m, q]`)."""
    keys = torch.rand(mask.shape, generator=generator, device="cpu").to(mask.device).masked_fill(~mask, 2.0)
    return keys.argmin(-1)


class Exploring:
    """mu^k with epsilon exploration: each agent's control of `policy` (checked against U^l(x)),
    or with probability `exploration` a control drawn uniformly from U^l(x); the draws from
    `generator`."""

    def __init__(self, problem, policy, exploration: float, generator: torch.Generator):
        self.problem, self.policy, self.exploration, self.generator = problem, policy, exploration, generator

    def __call__(self, x: torch.Tensor, generator: torch.Generator | None = None) -> torch.Tensor:
        u = self.policy(x)
        validation.allowed_controls(self.problem, x, u, "the base policy mu^k")
        explore = torch.rand(u.shape, generator=self.generator, device="cpu").to(u.device) < self.exploration
        return torch.where(explore, random_controls(self.problem.control_mask(x), self.generator), u)


def sample_states(
    problem,
    policy,
    states: int,
    trajectories: int,
    horizon: int,
    exploration: float,
    generator: torch.Generator,
    progress=None,
) -> torch.Tensor:
    """`x[N, *state_shape]` with N <= `states`, visited by mu^k with epsilon exploration
    (`progress`: a bar over the stages, `marl_api.training.outputs.progress_bars`)."""
    visited = []
    play(
        problem,
        Exploring(problem, policy, exploration, generator),
        problem.sample_initial(trajectories, generator),
        lambda t, index, x: problem.sample_disturbance((len(x),), generator),
        horizon,
        stage=lambda t, index, x, *_: visited.append(x),
        progress=progress,
        desc="sample",
    )
    pool = torch.cat(visited)
    keep = torch.randperm(len(pool), generator=generator, device="cpu")[:states].to(pool.device)
    return pool[keep.sort().values]


def cost_unit(problem, policy, x: torch.Tensor, generator: torch.Generator, states: int = 4096) -> float:
    """The problem's unit of cost under `policy`: the mean magnitude of one stage's cost g(x, mu(x), w)
    from up to `states` of the sampled states `x`, spread evenly over them (1.0 where it is 0: a
    problem that charges nothing there). The distillation's Q-factor targets are read in this unit
    (`marl_api.training.distil`), so that `policy.temperature` means the same on every problem."""
    pick = x[torch.linspace(0, len(x) - 1, min(len(x), states), device=x.device).round().long()]
    _, g = problem.step(pick, policy(pick), problem.sample_disturbance((len(pick),), generator))
    unit = float(g.abs().double().mean())
    return unit if unit > 0 and math.isfinite(unit) else 1.0
