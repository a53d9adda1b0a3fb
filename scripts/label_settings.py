"""Multiagent rollout of a run's heuristic under several settings of the improvement step, on the
same paired episodes: samples, truncation, the run's J~ as terminal cost or none, and the
significance rule. What the trainer's label check (`marl_api.training.improve.checked_labels`)
guards against: truncated rollout that chases the states where J~ is too low.

    .venv/bin/python scripts/label_settings.py <checkpoint.pt> [--episodes 300] [--max-steps 100]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import torch

from marl_api.evaluation import evaluate
from marl_api.rollout import MultiagentRollout
from marl_api.training import checkpoint
from marl_api.training.load import trained

sys.path[:0] = [".", str(Path(__file__).resolve().parent.parent / "tests")]

# (samples, truncation, with J~, significance)
SETTINGS = [
    (2, 4, True, 0.0),
    (2, 10, True, 0.0),
    (8, 4, True, 0.0),
    (8, 10, True, 0.0),
    (8, 10, True, 2.0),
    (2, 4, False, 0.0),
    (2, None, False, 0.0),
    (8, None, False, 0.0),
]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("checkpoint", type=Path)
    parser.add_argument("--episodes", type=int, default=300)
    parser.add_argument("--max-steps", type=int, default=100)
    parser.add_argument("--seed", type=int, default=1)
    args = parser.parse_args()
    torch.set_num_threads(1)
    run = trained(checkpoint.load(args.checkpoint))
    problem, heuristic = run.problem, run.heuristic
    controllers = {"base": heuristic}
    for samples, truncation, terminal, significance in SETTINGS:
        if truncation is None and problem.discount < 1:
            continue
        name = f"samples {samples}, truncation {truncation}, {'J~' if terminal else 'no terminal cost'}, z {significance:g}"
        controllers[name] = MultiagentRollout(
            problem,
            heuristic,
            samples=samples,
            truncation=truncation,
            terminal_cost=run.terminal_cost if terminal else None,
            significance=significance,
        )
    x = problem.initial_states(args.episodes, torch.Generator().manual_seed(args.seed))
    print(evaluate(problem, controllers, x, max_steps=args.max_steps, seed=args.seed).table())


if __name__ == "__main__":
    main()
