"""The episode loop: the one place where episodes are played, for the paired evaluation
(`marl_api.evaluation`), the trainer's state sampling (`marl_api.training.sample`) and its
episode GIF (`marl_api.training.animation`).

Episodes from `x[n]` advance together; at each stage the ones still running (not terminal) apply
the controller's joint control, meet the stage's disturbances and step. What differs between the
callers is where the disturbances come from (the evaluation's counter-based streams, keyed by the
episode's index and the stage; a CPU generator while sampling) and what they keep of each stage.
"""

from __future__ import annotations

from typing import Callable

import torch

from marl_api import validation


def play(
    problem,
    controller,
    x: torch.Tensor,
    disturbance: Callable,
    max_steps: int,
    generator: torch.Generator | None = None,
    stage: Callable | None = None,
    name: str | None = None,
    progress=None,
    desc: str = "episodes",
) -> torch.Tensor:
    """The final states `[n]` of the episodes from `x[n]`, each played until it terminates or
    `max_steps` stages pass. At stage t the running episodes, `index` into `x`, at the states `s`,
    apply `u = controller(s, generator)` (checked against U^l(x) naming `name`, when given) and
    meet `w = disturbance(t, index, s)`; `step`'s result is checked, and `stage(t, index, s, u,
    s', g)` sees it. `progress(iterable, desc)`: a bar over the stages."""
    index = torch.arange(len(x), device=x.device)
    final = x.clone()
    stages = range(max_steps) if progress is None else progress(range(max_steps), desc=desc)
    for t in stages:
        alive = ~problem.is_terminal(x)
        x, index = x[alive], index[alive]
        if len(x) == 0:
            break
        u = controller(x, generator)
        if name is not None:
            validation.allowed_controls(problem, x, u, name)
        after, g = validation.step_result(problem, x, problem.step(x, u, disturbance(t, index, x)))
        if stage is not None:
            stage(t, index, x, u, after, g)
        x = after
        final[index] = x
    return final
