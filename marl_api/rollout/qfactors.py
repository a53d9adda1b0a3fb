"""The Q-factor engine: Monte Carlo Q-factors of a base policy, all batched.

    Q_mu(x, u) = E{ g(x, u, w_0) + sum_{t=1..T} alpha^t g(x_t, mu(x_t), w_t) + alpha^(T+1) J~(x_{T+1}) }

(eq. 5 with the truncation of Section II-F). Every (state, candidate, sample) trajectory advances in
one batch; a trajectory that reaches a terminal state leaves the batch; `max_batch` bounds how
many trajectories are held at once, so memory follows `max_batch`, not candidates x samples.
Disturbances come from counter-based streams keyed by (seed, state content, sample, stage):
the candidates of a state share them (common random numbers), and results do not depend on the
batching, the chunking or the position of a state in the batch.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, NamedTuple

import torch

from marl_api import devices, streams
from marl_api import validation

BYTES_PER_STATE_BYTE = 16  # a trajectory's working set in a stage, in bytes of its state (an upper guess)


@dataclass
class Work:
    """Work done: Q-factors computed, agent-steps simulated (one agent for one stage), decisions;
    and what the one-agent minimisations found: `minimisations` (one agent at one state),
    `departures` (those whose control differs from the base policy's) and `significant` (the
    departures whose Q-factor is below the base control's by more than twice the standard error
    of their paired difference); `unfinished`: untruncated trajectories that were still running
    after `max_steps` stages and were cut there."""

    q_factors: int = 0
    agent_steps: int = 0
    decisions: int = 0
    minimisations: int = 0
    departures: int = 0
    significant: int = 0
    unfinished: int = 0

    def add(self, other: "Work") -> None:
        for key, value in vars(other).items():
            setattr(self, key, getattr(self, key) + value)

    def tally(self, q: "QFactors", chosen: torch.Tensor, base: torch.Tensor) -> None:
        """Count the one-agent minimisations at B states that chose `chosen[B]` among candidates
        whose Q-factors `q` were taken with the base control `base[B]` as reference."""
        rows = torch.arange(len(chosen), device=chosen.device)
        gap = q.mean[rows, base] - q.mean[rows, chosen]
        departed = chosen != base
        self.minimisations += len(chosen)
        self.departures += int(departed.sum())
        self.significant += int((departed & (gap > 2 * q.diff_stderr[rows, chosen])).sum())


class Simulated:
    """The per-sample costs of the (state, joint control) pairs that `q_factors` simulated at one
    batch of states `x` under one seed, base policy and set of settings: a pair met again there
    would repeat its trajectories exactly, so `q_factors(memo=...)` reads its costs from here
    instead. Rollouts that differ only in how they choose among the Q-factors (the significance
    rules of the improvement step, `marl_api.training.improve`) then simulate once wherever their
    joint controls coincide. A pair is looked up by a hash of its state's row and joint control
    among the sorted hashes, and found only where the stored pair is the same, so a collision
    costs a simulation, never a wrong Q-factor."""

    def __init__(self):
        self.pairs = None  # long[K, 1 + m]: the state's row in `x`, then the joint control
        self.costs = None  # float64[K, n]
        self.hashed = None  # long[K]: the pairs' hashes
        self.hashes = self.order = None  # the hashes sorted, and the stored pairs in that order

    @staticmethod
    def _pairs(pairs: torch.Tensor, candidates: torch.Tensor) -> torch.Tensor:
        return torch.cat([pairs[:, :1], candidates[pairs[:, 0], pairs[:, 1]]], 1)

    @staticmethod
    def _hash(keys: torch.Tensor) -> torch.Tensor:
        h = keys[:, 0].clone()
        for column in keys.unbind(1)[1:]:
            h = h * 1_000_003 + column  # wraps around in int64: collisions are checked for
        return h

    def split(self, pairs: torch.Tensor, candidates: torch.Tensor, n: int) -> tuple:
        """`(new[P', 2], found[F, 2], costs[F, n])`: the pairs `pairs[P, 2]` of (state, candidate
        of `candidates[B, C, m]`) not simulated yet, and those that were with their costs."""
        if self.pairs is None or len(pairs) == 0:
            return pairs, pairs[:0], torch.zeros(0, n, dtype=torch.float64, device=pairs.device)
        keys = self._pairs(pairs, candidates)
        at = torch.searchsorted(self.hashes, self._hash(keys)).clamp(max=len(self.hashes) - 1)
        match = self.order[at]
        found = (self.pairs[match] == keys).all(1)
        return pairs[~found], pairs[found], self.costs[match[found]]

    def add(self, pairs: torch.Tensor, candidates: torch.Tensor, costs: torch.Tensor) -> None:
        """Remember the per-sample costs `costs[P, n]` of the pairs `pairs[P, 2]`."""
        keys = self._pairs(pairs, candidates)
        hashed = self._hash(keys)
        if self.pairs is not None:
            keys, costs, hashed = (
                torch.cat(pair) for pair in ((self.pairs, keys), (self.costs, costs), (self.hashed, hashed))
            )
        self.pairs, self.costs, self.hashed = keys, costs, hashed
        self.hashes, self.order = torch.sort(hashed)


class QFactors(NamedTuple):
    mean: torch.Tensor  # float64[B, C]; +inf where a candidate is not valid
    stderr: torch.Tensor  # float64[B, C]; 0 with one sample
    diff_stderr: torch.Tensor | None = None  # float64[B, C]: of the paired difference to `reference`
    per_sample: torch.Tensor | None = None  # float64[B, C, n], with `reference`: each sample's cost (nan: not valid)


def q_factors(
    problem,
    x: torch.Tensor,
    candidates: torch.Tensor,
    base_policy: Callable,
    samples: int = 1,
    truncation: int | None = None,
    terminal_cost: Callable | None = None,
    seed: int = 0,
    valid: torch.Tensor | None = None,
    max_batch: int = 1 << 16,
    max_steps: int = 10_000,
    work: Work | None = None,
    reference: torch.Tensor | None = None,
    known: tuple[torch.Tensor, torch.Tensor] | None = None,
    memo: Simulated | None = None,
) -> QFactors:
    """Q-factors of `base_policy` at states `x[B]` for joint controls `candidates[B, C, m]`.

    `truncation=T` simulates T base-policy stages after the first and adds `alpha^(T+1) J~`
    (`terminal_cost`, zero if None); `truncation=None` simulates until termination, and a trajectory
    still running after `max_steps` stages (a base policy that loops) is cut there: its cost is the
    cost so far (plus `alpha^max_steps J~` with a terminal cost), counted in `work.unfinished`.
    `valid[B, C]` marks the candidates to compute. For a problem whose disturbance support has one element one sample is exact, and
    `samples` is taken as 1. With `reference[B]`, a candidate index a state, `diff_stderr` is
    the standard error of each candidate's per-sample difference to that candidate (common random
    numbers make it far smaller than the two standard errors together; 0 with one sample), and
    `per_sample` holds each sample's cost.

    `known = (index[B], costs[B, n])`: the candidate `index[b]` of state b was simulated before,
    at the same state with the same `seed` (its trajectories would repeat exactly), with the
    per-sample costs `costs[b]` (an earlier `per_sample` row): it is not simulated again and not
    counted in `work`. Multiagent rollout passes the joint control that the last agent settled
    on, which is one of the next agent's candidates (`MultiagentRollout`). `memo`: the pairs
    simulated before at the same states `x` with the same seed, base policy and settings
    (`Simulated`); they are read from it, not simulated or counted, and the new ones are added.
    """
    n, truncation, max_batch, max_steps = _checked(
        problem, x, candidates, valid, samples, truncation, max_batch, max_steps
    )
    B, C, m = candidates.shape
    valid = valid if valid is not None else torch.ones(B, C, dtype=torch.bool, device=x.device)
    reused = []
    if known is not None:
        valid, *known_pairs = _without_known(valid, known, n)
        reused.append(known_pairs)
    pairs = valid.nonzero()
    if memo is not None:
        pairs, *found = memo.split(pairs, candidates, n)
        reused.append(found)
    devices.memory_check(
        x.device, "a batch of Q-factor trajectories", min(len(pairs) * n, max_batch) * trajectory_bytes(x), "max_batch"
    )
    per_pair, steps, unfinished = _simulate_pairs(
        problem, x, candidates, pairs, n, base_policy, seed, truncation, terminal_cost, max_batch, max_steps
    )
    if work is not None:
        work.q_factors += len(pairs)
        work.agent_steps += steps * m
        work.unfinished += unfinished
    if memo is not None:
        memo.add(pairs, candidates, per_pair)
    for old_pairs, old_costs in reused:
        pairs, per_pair = torch.cat([pairs, old_pairs]), torch.cat([per_pair, old_costs])
    return _aggregate(pairs, per_pair, B, C, reference)


def _checked(problem, x, candidates, valid, samples, truncation, max_batch, max_steps) -> tuple:
    """`(n, truncation, max_batch, max_steps)`, the samples a candidate (1 on a deterministic
    problem) and the settings, once every argument of `q_factors` is checked; a `ValueError`
    naming the first that is wrong."""
    if candidates.dim() != 3 or candidates.shape[0] != x.shape[0] or candidates.shape[2] != problem.num_agents:
        raise ValueError(
            f"candidates must have shape [B, C, m] = [{x.shape[0]}, C, {problem.num_agents}] "
            f"for {x.shape[0]} states of {problem.num_agents} agents, got {tuple(candidates.shape)}"
        )
    B, C, _ = candidates.shape
    q = problem.num_controls
    if candidates.numel() and (int(candidates.min()) < 0 or int(candidates.max()) >= q):
        raise ValueError(
            f"candidates must hold controls in [0, {q}), got values in "
            f"[{int(candidates.min())}, {int(candidates.max())}]"
        )
    if valid is not None and tuple(valid.shape) != (B, C):
        raise ValueError(f"valid must have the shape [B, C] = [{B}, {C}] of the candidates, got {tuple(valid.shape)}")
    samples = validation.positive_int("samples", samples)
    max_batch = validation.positive_int("max_batch", max_batch)
    max_steps = validation.positive_int("max_steps", max_steps)
    if truncation is None and problem.discount < 1.0:
        raise ValueError(f"a discounted problem (discount={problem.discount} < 1) never terminates: give a truncation")
    if truncation is not None:
        truncation = validation.nonnegative_int("truncation", truncation)
    return (1 if problem.is_deterministic else samples), truncation, max_batch, max_steps


def _without_known(valid: torch.Tensor, known, n: int) -> tuple:
    """`(valid, pairs[K, 2], costs[K, n])`: `valid` less the known candidates (`q_factors`'
    `known`), and those (state, candidate) pairs with their per-sample costs; a known candidate
    that is not valid or has nan costs (not simulated then) is simulated again."""
    B = len(valid)
    known_index, known_costs = known
    if tuple(known_index.shape) != (B,) or tuple(known_costs.shape) != (B, n):
        raise ValueError(
            f"known must be (index[{B}], costs[{B}, {n}]), got shapes {tuple(known_index.shape)} "
            f"and {tuple(known_costs.shape)}"
        )
    usable = valid[torch.arange(B, device=valid.device), known_index] & torch.isfinite(known_costs).all(1)
    rows = usable.nonzero().squeeze(1)
    valid = valid.clone()
    valid[rows, known_index[rows]] = False
    return valid, torch.stack([rows, known_index[rows]], 1), known_costs[rows].to(torch.float64)


def _simulate_pairs(
    problem, x, candidates, pairs, n, base_policy, seed, truncation, terminal_cost, max_batch, max_steps
) -> tuple[torch.Tensor, int, int]:
    """`(costs float64[P, n], stages simulated, unfinished)`: the n sampled trajectories of each
    (state, candidate) pair of `pairs[P, 2]`, at most `max_batch` at once, on the streams keyed
    by (seed, state content, sample)."""
    keys = streams.state_keys(x, len(problem.state_shape), seed)
    total = torch.zeros(len(pairs) * n, dtype=torch.float64, device=x.device)
    steps = unfinished = 0
    for start in range(0, len(total), max_batch):
        stop = min(start + max_batch, len(total))
        rows = torch.arange(start, stop, device=x.device)
        pair, sample = pairs[rows // n], rows % n
        state = pair[:, 0]
        chunk_keys = streams.combine(keys.index_select(0, state), sample)
        costs, chunk_steps, chunk_unfinished = _simulate(
            problem,
            x.index_select(0, state),
            candidates[state, pair[:, 1]],
            base_policy,
            chunk_keys,
            truncation,
            terminal_cost,
            max_steps,
        )
        total[start:stop] = costs
        steps += chunk_steps
        unfinished += chunk_unfinished
    return total.reshape(len(pairs), n), steps, unfinished


def _aggregate(pairs: torch.Tensor, per_pair: torch.Tensor, B: int, C: int, reference) -> QFactors:
    """The `QFactors` `[B, C]` of the per-sample costs `per_pair[P, n]` of the pairs `pairs[P, 2]`
    (+inf where a candidate was not computed): means, standard errors, and with `reference[B]`
    the paired differences' standard errors and the per-sample costs."""
    n, device = per_pair.shape[1], per_pair.device
    mean = torch.full((B, C), float("inf"), dtype=torch.float64, device=device)
    stderr = torch.zeros(B, C, dtype=torch.float64, device=device)
    mean[pairs[:, 0], pairs[:, 1]] = per_pair.mean(1)
    if n > 1:
        stderr[pairs[:, 0], pairs[:, 1]] = per_pair.std(1) / n**0.5
    diff_stderr = per_sample = None
    if reference is not None:
        diff_stderr = torch.zeros(B, C, dtype=torch.float64, device=device)
        per_sample = torch.full((B, C, n), float("nan"), dtype=torch.float64, device=device)
        per_sample[pairs[:, 0], pairs[:, 1]] = per_pair
        if n > 1:
            diff = per_sample - per_sample[torch.arange(B, device=device), reference].unsqueeze(1)
            diff_stderr = (diff.std(-1) / n**0.5).nan_to_num(nan=float("inf"))
    return QFactors(mean, stderr, diff_stderr, per_sample)


def trajectory_bytes(x: torch.Tensor) -> int:
    """About how much memory one trajectory of the batch of the states `x` takes in a stage: its
    state and what a `step` makes from it, plus its key, cost and index."""
    state = x[0].numel() * x.element_size() if len(x) else 0
    return BYTES_PER_STATE_BYTE * state + 64


def _simulate(problem, x, u, base_policy, keys, truncation, terminal_cost, max_steps):
    """Costs of trajectories that apply `u` first and then the base policy; the stages simulated;
    and how many untruncated ones were cut at `max_steps`."""
    deterministic = problem.is_deterministic
    if deterministic:
        values, _ = problem.disturbance_support()
        fixed = values[0]
    cost = torch.zeros(len(x), dtype=torch.float64, device=x.device)
    index = torch.arange(len(x), device=x.device)
    horizon = max_steps if truncation is None else truncation + 1
    alpha = problem.discount
    steps = 0
    for t in range(horizon):
        if t > 0:
            u = base_policy(x)
            if t == 1:  # the contract, checked once a batch (the cost stays negligible)
                validation.allowed_controls(problem, x, u, "the base policy")
        if deterministic:
            w = fixed.expand(len(x), *fixed.shape)
        else:
            w = problem.disturbance_from_uniform(streams.uniforms(keys, t, problem.disturbance_shape))
        x, g = problem.step(x, u, w) if t > 0 else validation.step_result(problem, x, problem.step(x, u, w))
        steps += len(x)
        g = g.to(torch.float64) if alpha == 1.0 else g.to(torch.float64) * alpha**t
        cost.index_add_(0, index, g)
        terminal = problem.is_terminal(x)
        if terminal.any():  # drop the finished trajectories
            running = (~terminal).nonzero().squeeze(1)
            x, keys, index = x.index_select(0, running), keys.index_select(0, running), index.index_select(0, running)
        if len(x) == 0:
            return cost, steps, 0
    if terminal_cost is not None:
        value = terminal_cost(x).to(torch.float64)
        if not bool(torch.isfinite(value).all()):
            state = x[~torch.isfinite(value)][0].tolist()
            raise ValueError(f"terminal_cost returned {value[~torch.isfinite(value)][0].item()} at the state {state}")
        cost.index_add_(0, index, value * alpha**horizon)
    return cost, steps, len(x) if truncation is None else 0
