"""One training iteration on the local backend against Ray with 2 workers (docs/results.md, "Ray"):
two runs of the same small config, one a backend, then iteration 1's phase times from each
run's `metrics.jsonl` as a Markdown table, after checking that the two runs' metrics are the same.

    .venv/bin/python scripts/ray_compare.py [--out checkpoints]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

from marl_api.training.outputs import without_timing

RUN = [
    "trainer.iterations=2",
    "trainer.states=3000",
    "trainer.trajectories=600",
    "trainer.chunk=1000",
    "eval.episodes=200",
    "trainer.policy_episodes=2000",
    "value.samples=2",
    "value.truncation=40",
    "trainer.gif=false",
    "progress=false",
]
BACKENDS = {
    "local (1 torch thread)": ["backend=local"],
    "ray, 2 workers, chunk 500": ["backend=ray", "backend.num_workers=2", "backend.chunk_size=500"],
}


def train(folder: Path, overrides: list[str]) -> list[dict]:
    """The metrics entries of a fresh run in `folder`."""
    command = [str(Path(sys.executable).with_name("marl-train")), *RUN, *overrides, f"hydra.run.dir={folder}"]
    print(" ".join(command), flush=True)
    subprocess.run(command, check=True, stdout=subprocess.DEVNULL)
    return [json.loads(line) for line in (folder / "metrics.jsonl").read_text().splitlines()]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("checkpoints"))
    args = parser.parse_args()
    runs = {
        name: train(args.out / f"ray_compare_{i}", overrides) for i, (name, overrides) in enumerate(BACKENDS.items())
    }
    untimed = [json.dumps([without_timing(entry) for entry in run], sort_keys=True) for run in runs.values()]
    same = len(set(untimed)) == 1
    print(f"\nmetrics identical across backends: {same}\n")
    print("| backend | iteration 0 | iteration 1 | improve | eval |\n|---|---|---|---|---|")
    for name, run in runs.items():
        first, second = (entry["time"] for entry in run[:2])
        print(
            f"| {name} | {sum(first.values()):.1f} s | {sum(second.values()):.1f} s | {second['improve']:.2f} s "
            f"| {second['eval']:.2f} s |"
        )
    if not same:
        sys.exit("the backends' metrics differ")


if __name__ == "__main__":
    main()
