"""Suite `decision`: the cost of one rollout decision as the number of agents grows (eqs. 5, 8;
Section II-E).

At one state of grid spiders and flies, for each m in `agents`: Q-factors per decision (exactly
`expected_q_factors`: m (q - 1) + 1 for multiagent rollout, (q - 1) m(m+1)/2 + 1 with the agent
order optimised, q^m for standard rollout) and milliseconds per decision. Multiagent rollout runs
m minimisations of q Q-factors each (one carried over from the agent before), so its
time grows about linearly in m; the target is t(32) / t(4) <= 8. Standard rollout is run while its
predicted time stays under `standard_limit_s`: the prediction scales the agent-steps of the last
standard decision measured (or of multiagent rollout at the same m) by the growth of the work,
q^m candidates of m agents, at the agent-steps rate measured; beyond it is marked infeasible
without being run.
"""

from __future__ import annotations

from dataclasses import asdict

import torch

from marl_api.bench.measure import Figure, SuiteResult, Target, timed
from marl_api.problems import SpidersAndFlies
from marl_api.rollout import MultiagentRollout, StandardRollout, Work


def expected_q_factors(kind: str, m: int, q: int) -> int:
    """Q-factors simulated a decision when all q controls are valid: multiagent rollout carries
    each agent's current-control Q-factor over from the agent before it (`m (q - 1) + 1`; with the
    optimised order `(q - 1) m (m + 1) / 2 + 1`)."""
    return {"multiagent": m * (q - 1) + 1, "optimized": (q - 1) * m * (m + 1) // 2 + 1, "standard": q**m}[kind]


def _measure(controller, x, repeats: int, seed: int):
    """`(wall seconds, work of one decision)`."""

    def decide():
        controller.work = Work()
        controller(x, torch.Generator().manual_seed(seed))
        return controller.work

    seconds, _, work = timed(decide, repeats)
    return seconds, work


def _predicted_standard_seconds(m: int, q: int, last_standard, multiagent_seconds: float) -> float:
    """A standard decision's predicted seconds: a measured decision's time times the growth of the
    work (candidates x agents a trajectory), from `last_standard` = (m', seconds), the last
    standard decision measured, or else from multiagent rollout's m q candidates at this m."""
    if last_standard is None:
        return multiagent_seconds * q**m / (m * q)
    last_m, seconds = last_standard
    return seconds * q ** (m - last_m) * m / last_m


def run(settings, quick: bool, device: torch.device) -> SuiteResult:
    figures, checks, notes = [], {}, []
    medians, last_standard = {}, None
    for m in settings.agents:
        problem = SpidersAndFlies(tuple(settings.size), m, settings.flies, fly_motion="random", stage_cost="time")
        problem = problem.to(device)
        q = problem.num_controls
        x = problem.sample_initial(1, torch.Generator().manual_seed(settings.seed))
        base = problem.base_policy()
        common = {"samples": settings.samples, "truncation": settings.truncation}
        kinds = {
            "multiagent": lambda: MultiagentRollout(problem, base, **common),
            "optimized": lambda: MultiagentRollout(problem, base, order="optimized", **common),
            "standard": lambda: StandardRollout(problem, base, max_candidates=q**m, **common),
        }
        for kind, make in kinds.items():
            expected = expected_q_factors(kind, m, q)
            if kind == "standard":
                predicted = _predicted_standard_seconds(m, q, last_standard, medians[("multiagent", m)])
                if predicted > settings.standard_limit_s:
                    notes.append(
                        f"standard rollout, m={m}: infeasible ({expected} Q-factors a decision, "
                        f"predicted {predicted:.3g} s > {settings.standard_limit_s} s); not run"
                    )
                    continue
            seconds, work = _measure(make(), x, settings.repeats, settings.seed)
            figure = Figure(
                f"{kind}, m={m}: ms per decision",
                "ms",
                [1000 * s for s in seconds],
                work={"q_factors": work.q_factors, "expected_q_factors": expected, "agent_steps": work.agent_steps},
            )
            figures.append(figure)
            checks[f"{kind}, m={m}: Q-factors = {expected}"] = work.q_factors == expected
            medians[(kind, m)] = figure.median / 1000
            if kind == "standard":
                last_standard = (m, medians[(kind, m)])
                if last_standard[1] > settings.standard_limit_s:
                    notes.append(
                        f"standard rollout, m={m}: {last_standard[1]:.3g} s a decision, over "
                        f"{settings.standard_limit_s} s: infeasible"
                    )
    targets = []
    if not quick and ("multiagent", 4) in medians and ("multiagent", 32) in medians:
        ratio = medians[("multiagent", 32)] / medians[("multiagent", 4)]
        targets.append(
            Target("decision: multiagent t(32) / t(4)", ratio, settings.target_ratio, at_most=True, unit="x")
        )
    notes.insert(
        0,
        f"{settings.size[0]}x{settings.size[1]} grid, {settings.flies} random flies, q = 5, "
        f"{settings.samples} samples, truncation {settings.truncation}, one state",
    )
    return SuiteResult("decision", asdict(settings), figures, targets, checks, notes)
