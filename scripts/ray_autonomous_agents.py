"""Autonomous rollout with one Ray actor an agent (the paper's Fig. 1, eq. 24).

    marl-train problem=spiders_flies_small trainer=smoke name=smoke && marl-export checkpoint=checkpoints/smoke out=exports/smoke
    python scripts/ray_autonomous_agents.py exports/smoke [--address auto] [--episodes 64]

The driver plays the part of the cloud: at each stage it broadcasts the state of every episode and
the stage's seed; each agent's actor computes its own control from the exported base, signaling
and value networks, with no messages between agents. The folder need only be on the driver's
machine: the actors receive its files through Ray's object store. Each actor asks for one CPU, or
an equal share of the cluster's CPUs where it has fewer than the agents. The script checks that
the decisions equal the in-process autonomous controller's at the export's example states, then
runs paired closed-loop episodes of both (`marl_api.evaluation`), which meet the same disturbances
and so cost the same.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import ray
import torch

from marl_api.backends.ray_agents import RayAgents, autonomous_rollout
from marl_api.evaluation import evaluate


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("folder", type=Path, help="a marl-export folder")
    parser.add_argument("--address", default="local", help="local (start Ray here) or a cluster address")
    parser.add_argument("--samples", type=int, help="Monte Carlo samples a Q-factor (default: the run's)")
    parser.add_argument("--truncation", type=int, help="base-policy stages after the first (default: the run's)")
    parser.add_argument("--episodes", type=int, default=64, help="closed-loop episodes from the example states (<= 64)")
    parser.add_argument("--max-steps", type=int, default=50)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    ray.init(address=args.address, include_dashboard=False)
    in_process = autonomous_rollout(args.folder, args.samples, args.truncation)
    num_agents = json.loads((args.folder / "metadata.json").read_text())["num_agents"]
    num_cpus = min(1.0, ray.cluster_resources()["CPU"] / num_agents)
    agents = RayAgents(args.folder, args.samples, args.truncation, num_cpus=num_cpus)
    x = torch.load(args.folder / "example.pt", weights_only=True)["states"][: args.episodes]
    agents.decide(x[:1], args.seed)  # the actors have started and loaded the export
    start = time.perf_counter()
    u = agents.decide(x, args.seed)
    seconds = time.perf_counter() - start
    same = torch.equal(u, in_process.decide(x, args.seed))
    print(
        f"{len(agents.actors)} agent actors decided at {len(x)} broadcast states in {seconds:.3f} s; "
        f"equal to the in-process autonomous rollout: {same}"
    )
    controllers = {"in_process": in_process, "ray_agents": agents}  # each draws a stage's seed from the evaluator
    report = evaluate(
        in_process.problem, controllers, x, max_steps=args.max_steps, seed=args.seed, reference="in_process"
    )
    print(report.table())
    agents.close()
    ray.shutdown()
    if not same:
        raise SystemExit("the distributed decisions differ from the in-process ones")


if __name__ == "__main__":
    main()
