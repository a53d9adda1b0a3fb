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


def random_controls(mask: torch.Tensor, generator: torch.Generator) -> torch.Tensor:
    """`long[B, m]`: for each agent a control drawn uniformly from its valid ones (`mask[B, m, q]`)."""
    keys = torch.rand(mask.shape, generator=generator, device="cpu").to(mask.device).masked_fill(~mask, 2.0)
    return keys.argmin(-1)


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
    x = problem.sample_initial(trajectories, generator)
    visited = []
    for _ in range(horizon) if progress is None else progress(range(horizon), desc="sample"):
        x = x[~problem.is_terminal(x)]
        if len(x) == 0:
            break
        visited.append(x)
        u = policy(x)
        validation.allowed_controls(problem, x, u, "the base policy mu^k")
        explore = torch.rand(u.shape, generator=generator, device="cpu").to(u.device) < exploration
        u = torch.where(explore, random_controls(problem.control_mask(x), generator), u)
        x, _ = problem.step(x, u, problem.sample_disturbance((len(x),), generator))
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
