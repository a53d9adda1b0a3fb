"""Standard rollout (eq. 5): minimise the Q-factor over all joint controls, up to q^m of them."""

from __future__ import annotations

import itertools

import torch

from marl_api import validation
from marl_api.rollout.settings import DEFAULTS
from marl_api.rollout.base import RolloutController, argmin_prefer


class StandardRollout(RolloutController):
    """All-agents-at-once rollout; refuses problems with more than `max_candidates` joint controls."""

    def __init__(self, problem, base_policy, max_candidates: int = DEFAULTS["max_candidates"], **settings):
        super().__init__(problem, base_policy, **settings)
        self.max_candidates = validation.positive_int("max_candidates", max_candidates)
        count = problem.num_controls**problem.num_agents
        if count > self.max_candidates:
            raise ValueError(
                f"standard rollout needs q^m = {problem.num_controls}^{problem.num_agents} = {count} "
                f"candidates, more than max_candidates={self.max_candidates}; use MultiagentRollout"
            )
        self.joint = torch.tensor(
            list(itertools.product(range(problem.num_controls), repeat=problem.num_agents)), device=problem.device
        )

    def decide(self, x: torch.Tensor, seed: int) -> torch.Tensor:
        q, m = self.problem.num_controls, self.problem.num_agents
        mask = self.problem.control_mask(x)  # [B, m, q]
        joint = self.joint.to(x.device)
        valid = mask[:, torch.arange(m, device=x.device), joint].all(-1)  # [B, q^m]
        base = self.base_policy(x)
        base_index = (base * q ** torch.arange(m - 1, -1, -1, device=x.device)).sum(-1)
        mean = self.q(x, joint.expand(len(x), -1, -1), valid, seed)
        return joint[argmin_prefer(mean, base_index)]
