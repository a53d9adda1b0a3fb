"""Distributed autonomous agents (the paper's Fig. 1, eq. 24): one Ray actor an
agent.

The cloud broadcasts the state `x` and the stage's seed; each agent's actor computes its own
component of autonomous rollout with the exported base policy, signaling networks and value
network (a `marl-export` folder, `marl_api.backends.exported`), with no message to or from the
other agents: agent l needs only the signaling controls of the agents before it, which it computes
itself. The decisions equal those of the in-process `AutonomousRollout` on the same policies,
because every Q-factor depends only on the state, the candidate control and the seed
(`marl_api.streams`). The driver reads the folder's files (`export_files`) and puts them in Ray's
object store once; each actor loads the export from their bytes, so the agents' nodes need no
shared filesystem. An actor whose process dies is restarted (Ray passes it the same object again:
it loads the export anew) and its call retried.

    agents = RayAgents("exports/run", samples=8, truncation=10)
    u = agents(x, generator)          # long[B, m], one actor a column
    agents.close()
"""

from __future__ import annotations

import json
from pathlib import Path

import ray
import torch

from marl_api.backends import BackendError
from marl_api.backends.exported import export_catalogue, export_files, verify
from marl_api.backends.ray import started_within
from marl_api.rollout import AutonomousRollout


def autonomous_rollout(
    export: Path | dict[str, bytes], samples: int | None = None, truncation: int | None = None
) -> AutonomousRollout:
    """The in-process `autonomous` controller of an export, its folder or its files' bytes
    (`export_catalogue`: autonomous rollout of mu^k signaling with mu^{k+1}, eq. 24), with the
    run's rollout settings (`metadata.json`) unless `samples` or `truncation` are given."""
    given = {key: value for key, value in {"samples": samples, "truncation": truncation}.items() if value is not None}
    return export_catalogue(export, given, frozenset(given)).controller("autonomous")


@ray.remote
class Agent:
    """Agent l: loads the export from its files' bytes once, then computes its control at each
    broadcast state."""

    def __init__(self, files: dict[str, bytes], agent: int, samples: int | None, truncation: int | None, threads: int):
        torch.set_num_threads(threads)
        self.agent = agent
        self.controller = autonomous_rollout(files, samples, truncation)

    def ready(self) -> int:
        """This agent's index, once its export is loaded."""
        return self.agent

    def control(self, x: torch.Tensor, seed: int) -> torch.Tensor:
        """`long[B]`: this agent's autonomous rollout control at the states `x[B]`."""
        return self.controller.agent_decide(x, self.agent, seed)


class RayAgents:
    """`agents(x, generator) -> long[B, m]`: autonomous rollout, one Ray actor an agent (`num_cpus`
    each; `max_restarts` restarts of an actor whose process dies), from the export folder `folder`
    on this machine. Call with Ray initialised. `BackendError` unless every actor has started and
    loaded the export within `start_seconds` (the cluster cannot place m actors of `num_cpus`)."""

    def __init__(
        self,
        folder,
        samples: int | None = None,
        truncation: int | None = None,
        num_cpus: float = 1,
        max_restarts: int = 3,
        start_seconds: float = 120.0,
    ):
        files = export_files(folder)
        verify(files, json.loads(files["metadata.json"]), str(folder))  # here, not in m actors
        self.export = ray.put(files)  # kept while the agents live: a restarted actor is given it again
        options = {"num_cpus": num_cpus, "max_restarts": max_restarts, "max_task_retries": max_restarts}
        agents = json.loads(files["metadata.json"])["num_agents"]
        self.actors = [
            Agent.options(**options).remote(self.export, l, samples, truncation, torch.get_num_threads())
            for l in range(agents)
        ]
        try:
            started_within(
                self.actors,
                lambda actor: actor.ready.remote(),
                start_seconds,
                f"the {agents} agents' actors, num_cpus={num_cpus:g} each,",
                f"give a smaller num_cpus (e.g. {ray.cluster_resources().get('CPU', 0) / agents:g}), more "
                f"CPUs, or a larger start_seconds={start_seconds:g}",
            )
        except BackendError:
            self.close()
            raise

    def __call__(self, x: torch.Tensor, generator: torch.Generator | None = None) -> torch.Tensor:
        """One seed drawn from `generator`, as `RolloutController` draws it."""
        return self.decide(x, int(torch.randint(1 << 31, (1,), generator=generator)))

    def decide(self, x: torch.Tensor, seed: int) -> torch.Tensor:
        """Broadcast `(x, seed)` once through the object store; every agent's control, in order."""
        state = ray.put(x)
        return torch.stack(ray.get([actor.control.remote(state, seed) for actor in self.actors]), dim=1)

    def close(self) -> None:
        """End the agents' actors."""
        for actor in self.actors:
            ray.kill(actor)
