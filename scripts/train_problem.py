"""Train a problem given as `module:Class` (importable from the working folder or tests/) with
`marl_api.train`, and print one line an iteration: J~'s held-out explained variance, the cost unit,
the label check, the distilled network's held-out accuracy, and the policies alone.

    .venv/bin/python scripts/train_problem.py couriers:Couriers /tmp/couriers trainer=smoke [overrides...]
"""

from __future__ import annotations

import argparse
import importlib
import sys
import time
from pathlib import Path

import marl_api

sys.path[:0] = [".", str(Path(__file__).resolve().parent.parent / "tests")]


def line(entry: dict) -> str:
    train, alone = entry["train"], entry["policies"]["controllers"]
    labels = train["labels"]["tried"][train["labels"]["used"]] if train.get("labels") else None
    step = alone["policy"]["paired_diff"]
    return (
        f"iteration {entry['iteration']}: J~ explained variance {train['value_held_out']['explained_variance']:.3f}, "
        f"cost unit {train['cost_unit']:g}, "
        + (
            f"labels (truncation {labels['truncation']}) {labels['mean_cost']:.3f} vs mu^k {labels['base_cost']:.3f}, "
            if labels
            else ""
        )
        + f"held-out accuracy {', '.join(f'{a:.2f}' for a in train['policy_held_out_accuracy'])}; policies alone: "
        f"mu^k {alone['base']['mean_cost']:.3f}, mu^(k+1) {alone['policy']['mean_cost']:.3f} "
        f"(finished {alone['policy']['terminated']:.4f}), step {step['mean']:+.3f} "
        f"[{step['ci95'][0]:+.3f}, {step['ci95'][1]:+.3f}], kept {entry['policies']['kept']}"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("problem", help="module:Class, the class built with no arguments")
    parser.add_argument("folder", type=Path)
    parser.add_argument("overrides", nargs="*")
    args = parser.parse_args()
    module, _, name = args.problem.partition(":")
    problem = getattr(importlib.import_module(module), name)()
    clock = time.perf_counter()
    metrics = marl_api.train(problem, args.folder, [*args.overrides, "progress=false"], say=lambda text: None)
    for entry in metrics:
        print(line(entry))
    print(f"{time.perf_counter() - clock:.0f} s")


if __name__ == "__main__":
    main()
