"""The `random` controller: every agent draws a control uniformly from its set U^l(x).

For pursuit that is PettingZoo's `action_space(agent).sample()` law (all 5 actions). Its draws
come from its own generator, seeded at construction, so a run is reproducible; being stochastic,
it serves for comparison and not as a base policy (the Q-factor engine needs deterministic ones).
The generator of a call (`marl_api.policies.Policy`) is not used: the draws stay those of its seed.
"""

from __future__ import annotations

import torch


class RandomControls:
    def __init__(self, problem, seed: int = 0):
        self.problem = problem
        self.generator = torch.Generator().manual_seed(seed)

    def __call__(self, x: torch.Tensor, generator: torch.Generator | None = None) -> torch.Tensor:
        mask = self.problem.control_mask(x)  # [*, m, q]
        keys = torch.rand(mask.shape, generator=self.generator, device="cpu").to(x.device).masked_fill_(~mask, 2.0)
        return keys.argmin(-1)

    def __repr__(self) -> str:
        return "RandomControls()"
