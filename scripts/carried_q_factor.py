"""Paired timing of multiagent rollout's carried Q-factor (BENCHMARKS.md, "the carried Q-factor"):
one batch of multiagent rollout decisions as shipped, where agent l's current control takes the
Q-factor that agent l-1 computed (`q_factors(known=...)`), against the same batch simulating
every candidate (eq. 8 as written), the two in turn in each round, on the heuristic and on a
trained network base, with the trainer's rollout settings. It first checks that both give the
same controls and Q-factors, to the last bit.

    .venv/bin/python scripts/carried_q_factor.py --checkpoint checkpoints/default/iter_0001.pt

Prints, for each base, the time ratio carried / every candidate: its median over the rounds and
the geometric mean with a 95% interval.
"""

from __future__ import annotations

import argparse
import math
import statistics
import time

import torch

from marl_api.rollout import MultiagentRollout
from marl_api.training import checkpoint
from marl_api.training.load import trained
from marl_api.training.sample import sample_states


class EveryCandidate(MultiagentRollout):
    """Multiagent rollout that simulates all q candidates of every agent."""

    def _round(self, x, u, mask, seed, table, settled):
        for agent in self.order:
            candidates = self.one_agent_candidates(u.unsqueeze(1), torch.tensor([agent]))
            q = self.q_factors(x, candidates, mask[:, agent], seed, reference=u[:, agent])
            u[:, agent] = self.choose(q, u[:, agent])
            table[:, agent] = q.mean


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--checkpoint", required=True, help="a trainer checkpoint: its problem, J~ and mu^{k+1}")
    parser.add_argument("--states", type=int, default=256)
    parser.add_argument("--rounds", type=int, default=25)
    args = parser.parse_args()
    torch.set_num_threads(1)
    run = trained(checkpoint.resolve(args.checkpoint)[2])
    x = sample_states(run.problem, run.heuristic, args.states, args.states, 60, 0.1, torch.Generator().manual_seed(0))
    settings = {"samples": 8, "truncation": 10, "terminal_cost": run.terminal_cost, "significance": 2.0}
    for name, base in (("heuristic", run.heuristic), ("network", run.policy)):
        carried = MultiagentRollout(run.problem, base, **settings)
        every = EveryCandidate(run.problem, base, **settings)
        (u, table), (u_every, table_every) = carried.decide_with_q_factors(x, 5), every.decide_with_q_factors(x, 5)
        if not (torch.equal(u, u_every) and torch.equal(table, table_every)):
            raise SystemExit(f"{name} base: the carried Q-factor changed the decisions")
        ratios = []
        for r in range(args.rounds):
            seconds = {}
            for label, controller in (("carried", carried), ("every", every))[:: 1 if r % 2 == 0 else -1]:
                start = time.perf_counter()
                controller.decide_with_q_factors(x, 5)
                seconds[label] = time.perf_counter() - start
            ratios.append(seconds["carried"] / seconds["every"])
        logs = [math.log(v) for v in ratios]
        mean, half = statistics.mean(logs), 1.96 * statistics.stdev(logs) / len(logs) ** 0.5
        print(
            f"{name} base: carried / every candidate, time: median {statistics.median(ratios):.3f}, "
            f"geometric mean {math.exp(mean):.3f} [{math.exp(mean - half):.3f}, {math.exp(mean + half):.3f}] "
            f"({args.rounds} rounds, {args.states} states)"
        )


if __name__ == "__main__":
    main()
