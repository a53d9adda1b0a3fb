"""Suite `simulate`: base-policy simulation throughput.

The batched engine computes Monte Carlo costs-to-go of the base policy, `q_factors` with the single
candidate mu(x) (what the trainer's value phase runs), for `states x samples` trajectories of grid
spiders and flies with random flies, in one batch until every trajectory terminates. The figure is
agent-steps per second (one agent for one stage; the engine's exact count), of wall time and of
the process's CPU time (which a loaded machine inflates less). Beside it the
plain-Python reference (`marl_api.bench.reference`) simulates the first `reference_states` states
one trajectory at a time, the two in turn in each of `repeats` rounds (`alternating`); the ratio
of the two rates, round by round, is the speed-up of batching and the target (its median at least
`target_ratio`; a rate alone differs between machines, and the host's speed drifts between
rounds). Checks: the
reference's costs equal the engine's, and with the `time` cost (1 a stage) the engine's count of
agent-steps equals spiders x samples x the total cost.
"""

from __future__ import annotations

from dataclasses import asdict

import torch

from marl_api.bench.measure import Figure, SuiteResult, Target, alternating, paired_ratio
from marl_api.bench.reference import GridReference
from marl_api.problems import SpidersAndFlies
from marl_api.rollout import Work, q_factors


def run(settings, quick: bool, device: torch.device) -> SuiteResult:
    rows, cols = settings.size
    problem = SpidersAndFlies((rows, cols), settings.spiders, settings.flies, fly_motion="random", stage_cost="time")
    problem = problem.to(device)
    x = problem.sample_initial(settings.states, torch.Generator().manual_seed(settings.seed))
    base = problem.base_policy()
    candidates = base(x).unsqueeze(1)

    def engine():
        work = Work()
        result = q_factors(
            problem,
            x,
            candidates,
            base,
            samples=settings.samples,
            seed=settings.seed,
            max_batch=settings.max_batch,
            work=work,
        )
        return result.mean[:, 0], work

    reference = GridReference(rows, cols, settings.spiders)
    subset = x[: settings.reference_states].tolist()

    def plain_python():
        means, stages = [], 0
        for state in subset:
            runs = [reference.cost_to_go(state, settings.seed, sample) for sample in range(settings.samples)]
            means.append(sum(cost for cost, _ in runs) / settings.samples)
            stages += sum(n for _, n in runs)
        return means, stages

    seconds, cpu_seconds, results = alternating({"engine": engine, "reference": plain_python}, settings.repeats)
    (costs, work), (ref_means, ref_stages) = results["engine"], results["reference"]
    ref_steps = ref_stages * settings.spiders
    engine_rate = Figure(
        "engine: agent-steps/s",
        "agent-steps/s",
        [work.agent_steps / s for s in seconds["engine"]],
        work={"trajectories": settings.states * settings.samples, "agent_steps": work.agent_steps},
    )
    engine_cpu = Figure(
        "engine: agent-steps per CPU second", "agent-steps/s", [work.agent_steps / s for s in cpu_seconds["engine"]]
    )
    engine_time = Figure("engine: time of the batch", "ms", [1000 * s for s in seconds["engine"]])
    ref_rate = Figure(
        "plain-Python reference: agent-steps/s",
        "agent-steps/s",
        [ref_steps / s for s in seconds["reference"]],
        work={"trajectories": len(subset) * settings.samples, "agent_steps": ref_steps},
    )
    ratio = paired_ratio("engine / reference, round by round", engine_rate.values, ref_rate.values)

    total_cost = float(costs.sum()) * settings.samples
    checks = {
        f"reference costs equal the engine's on its {len(subset)} states": ref_means == costs[: len(subset)].tolist(),
        "engine agent-steps = spiders x samples x total cost": work.agent_steps == round(total_cost) * settings.spiders,
    }
    if len(subset) == len(x):
        checks["engine agent-steps = reference agent-steps"] = work.agent_steps == ref_steps
    targets = (
        []
        if quick
        else [
            Target(
                "simulate: engine / plain-Python reference, agent-steps/s",
                ratio.median,
                settings.target_ratio,
                at_most=False,
                unit="x",
            )
        ]
    )
    notes = [
        f"{problem!r}; {len(x)} states x {settings.samples} samples = {len(x) * settings.samples} "
        f"trajectories in one batch, simulated until termination ({work.agent_steps} agent-steps)"
    ]
    return SuiteResult(
        "simulate", asdict(settings), [engine_rate, engine_cpu, engine_time, ref_rate, ratio], targets, checks, notes
    )
