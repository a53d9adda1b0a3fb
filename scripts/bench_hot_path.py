"""CPU time of each function of the simulation hot path, one torch thread (BENCHMARKS.md, "Profile
and fixes"): the base policy, `step`, the disturbance streams, `is_terminal`, the state keys,
and a whole `q_factors` call, on the `simulate` suite's problem (10x10 grid, 10 spiders, 3
random flies) at a large and a small batch.

    .venv/bin/python scripts/bench_hot_path.py                         # this checkout
    PYTHONPATH=/path/to/other/checkout .venv/bin/python scripts/bench_hot_path.py   # another one

Each figure is the least thread CPU time over `--rounds` rounds of calls, which other processes
on a shared machine disturb far less than wall time; run the two checkouts back to back.
"""

from __future__ import annotations

import argparse
import time

import torch

from marl_api import streams
from marl_api.problems import SpidersAndFlies
from marl_api.rollout import q_factors


def cpu_us(fn, calls: int, rounds: int) -> float:
    """The least thread CPU time of one call of fn, in microseconds."""
    fn()
    best = float("inf")
    for _ in range(rounds):
        start = time.thread_time()
        for _ in range(calls):
            fn()
        best = min(best, (time.thread_time() - start) / calls)
    return best * 1e6


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--rounds", type=int, default=5)
    args = parser.parse_args()
    torch.set_num_threads(1)
    problem = SpidersAndFlies((10, 10), 10, 3, fly_motion="random", stage_cost="time")
    policy = problem.base_policy()
    print(f"{'function':<34} {'batch':>6} {'CPU us':>10}")
    for n, calls in ((16384, 20), (80, 500)):
        x = problem.initial_states(n, torch.Generator().manual_seed(0))
        u = policy(x)
        keys = streams.state_keys(x, 1, 0)
        w = problem.disturbance_from_uniform(streams.uniforms(keys, 0, problem.disturbance_shape))
        rows = {
            "base policy": lambda: policy(x),
            "step": lambda: problem.step(x, u, w),
            "uniforms + disturbance": lambda: problem.disturbance_from_uniform(
                streams.uniforms(keys, 3, problem.disturbance_shape)
            ),
            "is_terminal": lambda: problem.is_terminal(x),
            "state_keys": lambda: streams.state_keys(x, 1, 0),
        }
        for name, fn in rows.items():
            print(f"{name:<34} {n:>6} {cpu_us(fn, calls, args.rounds):>10.1f}")
    x = problem.initial_states(1024, torch.Generator().manual_seed(0))
    candidates = policy(x).unsqueeze(1)
    run = lambda: q_factors(problem, x, candidates, policy, samples=16, seed=0)  # noqa: E731
    print(f"{'q_factors, 1024 states x 16 samples':<34} {16384:>6} {cpu_us(run, 3, args.rounds):>10.1f}")
    one = SpidersAndFlies((20, 20), 32, 6, fly_motion="random").initial_states(1, torch.Generator().manual_seed(0))
    print(
        f"{'state_keys, one 20x20 state, m=32':<34} {1:>6} {cpu_us(lambda: streams.state_keys(one, 1, 0), 200, args.rounds):>10.1f}"
    )


if __name__ == "__main__":
    main()
