"""Suite `evaluate`: paired evaluation at scale (`marl_api.evaluation`).

The base policy and multiagent rollout (eq. 8) each run all `episodes` episodes of grid spiders
and flies with stationary flies and the `moves` cost, in one batch, on the same initial states
and disturbance streams. Figures: the total time of each controller's episodes, its mean cost,
and the paired difference. The target is multiagent rollout's total under `target_seconds`. The
check: multiagent rollout computes exactly m (q - 1) + 1 Q-factors at every decision.
"""

from __future__ import annotations

from dataclasses import asdict

import torch

from marl_api.bench.decision import expected_q_factors
from marl_api.bench.measure import Figure, SuiteResult, Target, timed
from marl_api.evaluation import interval95, run_episodes
from marl_api.problems import SpidersAndFlies
from marl_api.rollout import MultiagentRollout


def run(settings, quick: bool, device: torch.device) -> SuiteResult:
    problem = SpidersAndFlies(
        tuple(settings.size), settings.spiders, settings.flies, fly_motion="stationary", stage_cost="moves"
    )
    problem = problem.to(device)
    states = problem.sample_initial(settings.episodes, torch.Generator().manual_seed(settings.seed))
    base = problem.base_policy()
    multiagent = MultiagentRollout(
        problem, base, samples=settings.samples, truncation=settings.truncation, max_batch=settings.max_batch
    )
    figures, results = [], {}
    for name, controller in {"base": base, "multiagent": multiagent}.items():
        before = multiagent.work.decisions, multiagent.work.q_factors, multiagent.work.agent_steps
        seconds, _, result = timed(
            lambda: run_episodes(problem, controller, states, settings.max_steps, settings.seed),
            settings.repeats,
            warmup=False,
        )
        results[name] = result
        work = {"episodes": settings.episodes, "mean_cost": result.mean}
        if controller is multiagent:
            work["decisions"] = (multiagent.work.decisions - before[0]) // settings.repeats
            work["q_factors"] = (multiagent.work.q_factors - before[1]) // settings.repeats
            work["agent_steps"] = (multiagent.work.agent_steps - before[2]) // settings.repeats
        figures.append(Figure(f"{name}: total time of {settings.episodes} episodes", "s", seconds, work=work))
    work = figures[1].work
    diff = results["multiagent"].costs - results["base"].costs
    low, high = interval95(diff)
    notes = [
        f"{problem!r}; {settings.episodes} episodes, at most {settings.max_steps} stages",
        f"mean cost: base {results['base'].mean:.4f}, multiagent {results['multiagent'].mean:.4f}; "
        f"paired difference {float(diff.mean()):+.4f} [{low:+.4f}, {high:+.4f}] (95%)",
        f"multiagent: {work['decisions']} decisions, {work['q_factors']} Q-factors, "
        f"{work['agent_steps']} agent-steps, terminated {results['multiagent'].terminated:.3f}",
    ]
    q_per_decision = expected_q_factors("multiagent", problem.num_agents, problem.num_controls)
    checks = {
        f"multiagent: Q-factors = m (q - 1) + 1 = {q_per_decision} per decision": work["q_factors"]
        == q_per_decision * work["decisions"],
        "multiagent never costs more than base on average": float(diff.mean()) <= 0.0,
    }
    targets = (
        []
        if quick
        else [
            Target(
                "evaluate: multiagent total time", figures[1].median, settings.target_seconds, at_most=True, unit="s"
            )
        ]
    )
    return SuiteResult("evaluate", asdict(settings), figures, targets, checks, notes)
