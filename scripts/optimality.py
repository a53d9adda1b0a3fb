"""Approximate multiagent policy iteration against exact DP on small instances.

For each problem: train with the trainer's defaults at the smoke preset's sizes (`trainer=smoke`,
`marl_api.train`), then on the exact model of the states reachable from its initial states compute,
averaged over `--starts` initial states drawn as the problem draws them, the optimal cost J*, the
heuristic's, exact multiagent rollout of the heuristic (eq. 8 with exact Q-factors), the final
network alone, and exact multiagent rollout on it. A Markdown table on stdout:

    .venv/bin/python scripts/optimality.py [--iterations 2] [--starts 4096] [--out /tmp/optimality]
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import torch

import marl_api
from marl_api import exact
from marl_api.problems import Repair, SpidersAndFlies, TeamGame
from marl_api.training import checkpoint
from marl_api.training.load import trained

PROBLEMS = {
    "line, Fig. 5 start": lambda: SpidersAndFlies(
        size=12, spiders=2, flies=2, fly_motion="stationary", stay=False, spider_start=[[6], [7]], fly_start=[[1], [10]]
    ),
    "line, random placements": lambda: SpidersAndFlies(
        size=12, spiders=2, flies=2, fly_motion="stationary", stay=False
    ),
    "repair, 4 sites": lambda: Repair(
        sites=4, edges=[[0, 1], [1, 2], [1, 3], [2, 3]], robots=2, levels=2, deterioration=0.3, discount=0.9
    ),
    "team game, Example 3": lambda: TeamGame(costs=[[1, 0], [0, 2]], base=[0, 0]),
    "team game, Example 5": lambda: TeamGame(costs=[[1, 2], [2, 0]], base=[0, 0]),
}


def mean_over(J: torch.Tensor, model, starts: torch.Tensor) -> float:
    return float(J[model.index_of(starts)].mean())


def row(name: str, make, iterations: int, starts: int, out: Path) -> str:
    problem = make()
    clock = time.perf_counter()
    run_dir = out / name.replace(" ", "_").replace(",", "").replace(".", "")
    marl_api.train(
        problem,
        run_dir,
        ["trainer=smoke", f"trainer.iterations={iterations}", "trainer.gif=false", "progress=false"],
        say=lambda text: None,
    )
    seconds = time.perf_counter() - clock
    run = trained(checkpoint.newest_good(run_dir, say=print)[1])
    x = problem.initial_states(starts, torch.Generator().manual_seed(0))
    model = exact.TabularModel.from_problem(problem, torch.unique(x, dim=0))
    optimum = mean_over(exact.value_iteration(model).J, model, x)
    heuristic = mean_over(exact.evaluate_policy(model, run.heuristic), model, x)
    rollout = mean_over(exact.evaluate_policy(model, exact.multiagent_rollout(model, run.heuristic)), model, x)
    network = mean_over(exact.evaluate_policy(model, run.policy), model, x)
    on_network = mean_over(exact.evaluate_policy(model, exact.multiagent_rollout(model, run.policy)), model, x)
    gap = f"{(network - optimum) / abs(optimum):+.1%}" if optimum else f"{network - optimum:+.3f} (J* = 0)"
    return (
        f"| {name} | {model.num_states} | {optimum:.3f} | {heuristic:.3f} | {rollout:.3f} | {network:.3f} | "
        f"{on_network:.3f} | {gap} | {seconds:.0f} |"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--iterations", type=int, default=2)
    parser.add_argument("--starts", type=int, default=4096)
    parser.add_argument("--out", type=Path, default=Path("/tmp/optimality"))
    args = parser.parse_args()
    print(
        "| problem | states | J* | heuristic | multiagent rollout | network alone | rollout on it | network - J* | s |"
    )
    print("|---|---|---|---|---|---|---|---|---|")
    for name, make in PROBLEMS.items():
        print(row(name, make, args.iterations, args.starts, args.out), flush=True)


if __name__ == "__main__":
    main()
