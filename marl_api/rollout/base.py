"""What every rollout controller shares: the base policy, the Q-factor settings, the work counter,
and the tie rule (ties go to the base policy's control)."""

from __future__ import annotations

import logging
from typing import Callable

import torch

from marl_api import validation
from marl_api.rollout.qfactors import Simulated, Work, q_factors
from marl_api.rollout.settings import DEFAULTS

log = logging.getLogger(__name__)


def argmin_prefer(mean: torch.Tensor, preferred: torch.Tensor, tolerance: float = 0.0) -> torch.Tensor:
    """Index of the smallest entry of each row of `mean[B, C]`; `preferred[B]` wins a tie, and
    otherwise the lowest index does. With `tolerance > 0`, entries within that relative distance
    of the minimum tie too (exact DP uses it against rounding in its linear solves)."""
    low = mean.amin(-1, keepdim=True)
    ties = mean == low if tolerance == 0.0 else mean <= low + tolerance * (1.0 + low.abs())
    first = ties.long().argmax(-1)
    keep = ties.gather(-1, preferred.unsqueeze(-1)).squeeze(-1)
    return torch.where(keep, preferred, first)


def significant_argmin(q, preferred: torch.Tensor, significance: float) -> torch.Tensor:
    """`argmin_prefer(q.mean, preferred)`, except that `preferred[B]` (the base control) stays
    unless the minimum is below it by more than `significance` standard errors of their paired
    difference (`q.diff_stderr`, taken against `preferred`); an invalid `preferred` never stays."""
    chosen = argmin_prefer(q.mean, preferred)
    if significance == 0.0:
        return chosen
    rows = torch.arange(len(preferred), device=preferred.device)
    kept = q.mean[rows, preferred]
    clear = (kept - q.mean[rows, chosen] > significance * q.diff_stderr[rows, chosen]) | torch.isinf(kept)
    return torch.where(clear, chosen, preferred)


def weighed(q, significance: float) -> torch.Tensor:
    """`float64[B, C]`: the Q-factors as a minimisation under `significance` weighs them, each
    candidate's mean plus `significance` standard errors of its paired difference to the control
    kept by default (`q.diff_stderr`: 0 for that control, so a rival must be lower by that margin
    to win); the means themselves under the plain argmin (0). The soft distillation targets of
    such a minimisation's labels (`marl_api.training.distil.soft_targets`)."""
    if significance == 0.0:
        return q.mean
    return q.mean + significance * q.diff_stderr.nan_to_num(0.0)


class RolloutController:
    """A controller `controller(x[B], generator) -> u[B, m]` built on `q_factors`.

    Each call draws one seed from `generator`; every Q-factor of that call uses it, so all the
    minimisations of one decision see common random numbers.

    `significance=z > 0` makes a one-agent minimisation keep the base policy's control unless the
    minimising control's Q-factor is below it by more than z standard errors of their paired
    difference: with Monte Carlo Q-factors the plain argmin over q noisy estimates departs from the
    base on noise alone (the minimum of noisy estimates is biased low), which can make rollout of
    a good base policy worse than the base. With exact Q-factors (one sample of a deterministic
    problem) the standard error is 0 and the rule is the plain argmin.
    """

    def __init__(
        self,
        problem,
        base_policy: Callable,
        samples: int = DEFAULTS["samples"],
        truncation: int | None = DEFAULTS["truncation"],
        terminal_cost: Callable | None = None,
        max_batch: int = DEFAULTS["max_batch"],
        max_steps: int = 10_000,
        significance: float = DEFAULTS["significance"],
    ):
        if not callable(base_policy):
            raise TypeError(f"base_policy must be a policy (a callable x -> u), got {base_policy!r}")
        if terminal_cost is not None and not callable(terminal_cost):
            raise TypeError(f"terminal_cost must be None or a callable x -> J~(x), got {terminal_cost!r}")
        self.problem = problem
        self.base_policy = base_policy
        self.samples = validation.positive_int("samples", samples)
        self.truncation = None if truncation is None else validation.nonnegative_int("truncation", truncation)
        if self.truncation is None and problem.discount < 1.0:
            raise ValueError(
                f"truncation=None needs a problem that terminates; discount={problem.discount} < 1: give a truncation"
            )
        self.terminal_cost = terminal_cost
        self.max_batch = validation.positive_int("max_batch", max_batch)
        self.max_steps = validation.positive_int("max_steps", max_steps)
        self.significance = validation.nonnegative_real("significance", significance)
        self.work = Work()

    def __call__(self, x: torch.Tensor, generator: torch.Generator | None = None) -> torch.Tensor:
        """`u[B, m]` at the states `x[B]`; an agent with no allowed control at a non-terminal state
        is an error naming it and the state."""
        seed = int(torch.randint(1 << 31, (1,), generator=generator, device="cpu"))
        validation.nonempty_controls(x, self.problem.control_mask(x), self.problem.is_terminal(x))
        unfinished = self.work.unfinished
        u = self.decide(x, seed)
        self.work.decisions += len(x)
        if self.work.unfinished > unfinished and not unfinished:  # said once a controller
            log.warning(
                "%r: %d trajectories of its base policy did not terminate within max_steps=%d and were cut "
                "there (a base policy that loops?); their Q-factors count the cost so far",
                self,
                self.work.unfinished - unfinished,
                self.max_steps,
            )
        return u

    def __repr__(self) -> str:
        return (
            f"{type(self).__name__}(base_policy={self.base_policy!r}, samples={self.samples}, "
            f"truncation={self.truncation})"
        )

    def decide(self, x: torch.Tensor, seed: int) -> torch.Tensor:
        raise NotImplementedError

    def q(self, x: torch.Tensor, candidates: torch.Tensor, valid: torch.Tensor, seed: int) -> torch.Tensor:
        return self.q_factors(x, candidates, valid, seed).mean

    def q_factors(
        self,
        x: torch.Tensor,
        candidates: torch.Tensor,
        valid: torch.Tensor,
        seed: int,
        reference: torch.Tensor | None = None,
        known: tuple[torch.Tensor, torch.Tensor] | None = None,
        memo: Simulated | None = None,
    ):
        """`QFactors` of `candidates[B, C, m]` with this controller's settings (`q_factors`)."""
        return q_factors(
            self.problem,
            x,
            candidates,
            self.base_policy,
            samples=self.samples,
            truncation=self.truncation,
            terminal_cost=self.terminal_cost,
            seed=seed,
            valid=valid,
            max_batch=self.max_batch,
            max_steps=self.max_steps,
            work=self.work,
            reference=reference,
            known=known,
            memo=memo,
        )

    def minimise(
        self, x: torch.Tensor, candidates: torch.Tensor, valid: torch.Tensor, seed: int, base: torch.Tensor
    ) -> torch.Tensor:
        """`long[B]`: the argmin over one agent's q candidates `candidates[B, q, m]` (candidate u is
        that agent's control u), ties to the base policy's control `base[B]`, under the
        `significance` rule; tallied in `work`."""
        return self.choose(self.q_factors(x, candidates, valid, seed, reference=base), base)

    def choose(self, q, base: torch.Tensor) -> torch.Tensor:
        """`long[B]`: the minimising candidate of the Q-factors `q` (taken with `base[B]` as
        reference) under the `significance` rule; tallied in `work`."""
        chosen = significant_argmin(q, base, self.significance)
        self.work.tally(q, chosen, base)
        return chosen

    def one_agent_candidates(self, context: torch.Tensor, agents: torch.Tensor) -> torch.Tensor:
        """`[B, A * q, m]`: for the a-th agent of `agents[A]`, the joint controls `context[B, a]`
        with that agent's component replaced by each of the q controls in turn."""
        q = self.problem.num_controls
        candidates = context.repeat_interleave(q, dim=1)
        rows = torch.arange(len(agents) * q, device=context.device)
        candidates[:, rows, agents.repeat_interleave(q)] = torch.arange(q, device=context.device).repeat(len(agents))
        return candidates
