"""Autonomous multiagent rollout (eqs. 10, 24): every agent minimises at the same time.

Agent l minimises `Q_mu(x, (mu^^1(x), ..., mu^^{l-1}(x), u^l, v^{l+1}(x), ..., v^m(x)))`, where the
signaling policy mu^ stands in for the rollout controls of the agents before it and v^j is the
control agent j keeps when no other is clearly better (`fallback`): its base control mu^j(x), eq.
24 as written, or with `fallback="signal"` its signaling control mu^^j(x), which it does keep then.
So every other agent is assumed to do what it will do unless it finds clear evidence against it;
with the base as signaling policy both read eq. 10, and that may be worse than the base policy
(Examples 3, 4).
"""

from __future__ import annotations

import torch

from marl_api import validation
from marl_api.rollout.settings import DEFAULTS
from marl_api.rollout.base import RolloutController


class AutonomousRollout(RolloutController):
    """`fallback`: the control an agent keeps on a tie, or under the significance rule when no
    control is clearly better: its base policy's (`"base"`, the paper's tie rule) or its own
    signaling control (`"signal"`). With a learned signaling policy, `"signal"` keeps what the
    other agents assumed this agent would do unless it has clear evidence against it; the agents
    after l are assumed at their fallback controls (the module docstring)."""

    def __init__(self, problem, base_policy, signaling_policy=None, fallback: str = DEFAULTS["fallback"], **settings):
        super().__init__(problem, base_policy, **settings)
        if signaling_policy is not None and not callable(signaling_policy):
            raise TypeError(f"signaling_policy must be None or a policy (a callable x -> u), got {signaling_policy!r}")
        self.signaling_policy = base_policy if signaling_policy is None else signaling_policy
        self.fallback = validation.choice("fallback", fallback, {"base", "signal"})

    def decide(self, x: torch.Tensor, seed: int) -> torch.Tensor:
        q, m = self.problem.num_controls, self.problem.num_agents
        base = self.base_policy(x)
        signal = self.signaling_policy(x)
        kept = signal if self.fallback == "signal" else base
        before = torch.arange(m, device=x.device).unsqueeze(1) > torch.arange(
            m, device=x.device
        )  # [agent l, component j]: j < l
        context = torch.where(before, signal.unsqueeze(1), kept.unsqueeze(1))  # [B, l, m]
        candidates = self.one_agent_candidates(context, torch.arange(m, device=x.device)).reshape(len(x) * m, q, m)
        mask = self.problem.control_mask(x)
        # agent l's minimisation at state b as the row b m + l (its Q-factors do not depend on the row)
        chosen = self.minimise(
            x.repeat_interleave(m, dim=0), candidates, mask.reshape(len(x) * m, q), seed, kept.reshape(-1)
        )
        return chosen.reshape(len(x), m)

    def agent_decide(self, x: torch.Tensor, agent: int, seed: int) -> torch.Tensor:
        """`long[B]`: agent l's own component of `decide(x, seed)`, computed by that agent alone from
        the broadcast state (Fig. 1): the Q-factors of its q controls with the signaling controls
        of the agents before it and the fallback controls of those after it."""
        base, signal = self.base_policy(x), self.signaling_policy(x)
        kept = signal if self.fallback == "signal" else base
        context = torch.where(torch.arange(self.problem.num_agents, device=x.device) < agent, signal, kept)
        candidates = self.one_agent_candidates(context.unsqueeze(1), torch.tensor([agent], device=x.device))
        return self.minimise(x, candidates, self.problem.control_mask(x)[:, agent], seed, kept[:, agent])
