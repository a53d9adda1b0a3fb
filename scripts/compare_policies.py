"""The distilled policies mu^{k+1} of several checkpoints, evaluated paired on the same episodes
(the experiments behind the trainer's defaults, docs/results.md): mean cost, 95% interval and the paired
difference to the first checkpoint's policy, with the problem's heuristic beside them. A policy is named
`<run folder>/<checkpoint>`.

    .venv/bin/python scripts/compare_policies.py checkpoints/a/iter_0000.pt checkpoints/b/iter_0000.pt \
        [--episodes 1000] [--seed 0] [--max-steps 200]

A run folder stands for its newest good checkpoint. The checkpoints must share one problem.
"""

from __future__ import annotations

import argparse

from pathlib import Path

import torch

import marl_api
from marl_api.evaluation import evaluate


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("checkpoints", nargs="+", help="checkpoint files or run folders")
    parser.add_argument("--episodes", type=int, default=1000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--max-steps", type=int, default=200)
    args = parser.parse_args()
    torch.set_num_threads(1)
    runs = {}
    for target in args.checkpoints:
        run = marl_api.load(target)  # the newest good checkpoint of a run folder
        path = Path(run.source["checkpoint"])
        name = f"{path.parent.name}/{path.stem}"
        runs[name if name not in runs else str(path)] = run
    problems = {repr(run.problem.config()) for run in runs.values()}
    if len(problems) > 1:
        raise SystemExit(f"the checkpoints hold different problems: {sorted(problems)}")
    problem = next(iter(runs.values())).problem
    controllers = {name: run.policy for name, run in runs.items()}
    controllers["heuristic"] = problem.base_policy()
    initial = problem.initial_states(args.episodes, torch.Generator().manual_seed(args.seed))
    report = evaluate(
        problem, controllers, initial, max_steps=args.max_steps, seed=args.seed, reference=next(iter(runs))
    )
    print(report.table())


if __name__ == "__main__":
    main()
