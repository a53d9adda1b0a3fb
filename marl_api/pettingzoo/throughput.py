"""Agent-steps per second of the batched `Pursuit` model against PettingZoo's own `step` (the
target is a ratio of at least 1,000), for the `marl-bench` harness.

Both sides play uniformly random pursuer actions, drawn before the clock starts. The model steps
`batch` states at once, drawing its disturbances (`sample_disturbance`) inside the timed region as
PettingZoo draws its evader moves inside `step`; an agent-step is one pursuer for one stage of a
non-terminal state. PettingZoo steps one `parallel_env`, reset (outside the clock) when an
episode ends. Rates are given per second of wall time and per second of the process's CPU time
(which a loaded machine inflates less); one call is one repeat.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import torch

from marl_api.pettingzoo.bridge import make_env
from marl_api.problems.pursuit import Pursuit


@dataclass
class Throughput:
    model_agent_steps_per_s: float
    pettingzoo_agent_steps_per_s: float
    model_agent_steps_per_cpu_s: float
    pettingzoo_agent_steps_per_cpu_s: float
    batch: int
    model_agent_steps: int = 0  # of this repeat, counted as described above
    pettingzoo_agent_steps: int = 0  # pursuers alive in the environment before each of its steps

    @property
    def ratio(self) -> float:
        """How many times more agent-steps per (wall) second the model simulates."""
        return self.model_agent_steps_per_s / self.pettingzoo_agent_steps_per_s

    @property
    def cpu_ratio(self) -> float:
        return self.model_agent_steps_per_cpu_s / self.pettingzoo_agent_steps_per_cpu_s


class _Clock:
    """Accumulated wall and CPU seconds of the timed blocks."""

    def __init__(self):
        self.wall = self.cpu = 0.0

    def __enter__(self):
        self._start = (time.perf_counter(), time.process_time())

    def __exit__(self, *exc):
        self.wall += time.perf_counter() - self._start[0]
        self.cpu += time.process_time() - self._start[1]


def pursuit_throughput(
    problem: Pursuit | None = None, batch: int = 4096, model_steps: int = 100, env_steps: int = 300, seed: int = 0
) -> Throughput:
    """Measure both rates on this machine for `problem` (default: PettingZoo's defaults)."""
    problem = problem or Pursuit()
    generator = torch.Generator().manual_seed(seed)
    n = problem.n_pursuers
    x = problem.sample_initial(batch, generator)
    controls = torch.randint(problem.num_controls, (model_steps, batch, n), generator=generator)
    model_clock, model_steps_done = _Clock(), 0
    for u in controls:
        model_steps_done += int((~problem.is_terminal(x)).sum()) * n
        with model_clock:
            w = problem.sample_disturbance((batch,), generator)
            x, _ = problem.step(x, u, w)

    env = make_env(problem, seed=seed)
    actions = torch.randint(problem.num_controls, (env_steps, n), generator=generator).tolist()
    env_clock, env_steps_done = _Clock(), 0
    for a in actions:
        if not env.agents:
            env.reset()
        env_steps_done += len(env.agents)
        with env_clock:
            env.step(dict(zip(env.possible_agents, a)))
    return Throughput(
        model_steps_done / model_clock.wall,
        env_steps_done / env_clock.wall,
        model_steps_done / model_clock.cpu,
        env_steps_done / env_clock.cpu,
        batch,
        model_steps_done,
        env_steps_done,
    )
