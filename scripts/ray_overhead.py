"""Ray's overhead per task in `marl_api.backends.ray.RayBackend`: the time of `map` over empty
tasks (each returns one element of the shared values) on a local Ray instance of 2 workers,
divided by the number of tasks, after one warm-up map that starts the workers.

    .venv/bin/python scripts/ray_overhead.py [--tasks 400]
"""

from __future__ import annotations

import argparse
import time

from marl_api.backends.ray import RayBackend


def element(shared: dict, chunk: int) -> int:
    """An empty task: element `chunk` of the shared values."""
    return shared["values"][chunk]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tasks", type=int, default=400)
    args = parser.parse_args()
    backend = RayBackend(address="local", num_workers=2, chunk_size=1)
    chunks = list(range(args.tasks))
    backend.map(element, {"values": [0]}, [0] * 4)  # start the workers
    start = time.perf_counter()
    backend.map(element, {"values": list(range(args.tasks))}, chunks)
    seconds = time.perf_counter() - start
    print(f"{args.tasks} tasks in {seconds:.3f} s: {1000 * seconds / args.tasks:.2f} ms a task")
    backend.close()


if __name__ == "__main__":
    main()
