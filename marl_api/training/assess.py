"""Phase 5 of an iteration (Fig. 7): paired evaluation of the iteration's controllers.

On a fixed set of evaluation episodes (the same initial states and disturbance streams every
iteration, `marl_api.evaluation`): the base policy mu^k (`base`), its multiagent rollout
(`multiagent`, eq. 8), the distilled mu^{k+1} (`policy`), autonomous rollout with base mu^k and
signaling policy mu^{k+1} (`autonomous`, eq. 24; an agent keeps the control of `rollout.fallback`
when none is clearly better) and with the base policy as signaling policy (`autonomous_base`,
eq. 10); from iteration 1 on also the problem's heuristic mu^0 (`heuristic`). Rollouts use the
samples, truncation and significance rule of `rollout`, and the terminal cost J~_k.
"""
from __future__ import annotations

import torch

from marl_api.evaluation import evaluate, interval95
from marl_api.rollout import AutonomousRollout, MultiagentRollout

# (controller, reference): paired differences reported besides those against `base`.
COMPARISONS = [("autonomous", "autonomous_base"), ("autonomous", "multiagent")]


def rollout_settings(rollout, terminal_cost) -> dict:
    return {"samples": rollout.samples, "truncation": rollout.truncation, "terminal_cost": terminal_cost,
            "max_batch": rollout.max_batch, "significance": rollout.significance}


def iteration_controllers(problem, base_policy, policy, rollout, terminal_cost, heuristic=None) -> dict:
    """The controllers evaluated at iteration k, in table order."""
    settings = rollout_settings(rollout, terminal_cost)
    controllers = {"base": base_policy,
                   "multiagent": MultiagentRollout(problem, base_policy, order=rollout.order, passes=rollout.passes,
                                                   **settings),
                   "policy": policy,
                   "autonomous": AutonomousRollout(problem, base_policy, signaling_policy=policy,
                                                   fallback=rollout.fallback, **settings),
                   "autonomous_base": AutonomousRollout(problem, base_policy, **settings)}
    if heuristic is not None:
        controllers["heuristic"] = heuristic
    return controllers


def evaluation_states(problem, settings) -> torch.Tensor:
    """The fixed evaluation episodes' initial states, drawn with `eval.seed`."""
    return problem.initial_states(settings.episodes, torch.Generator().manual_seed(settings.seed))


def assess(problem, controllers: dict, initial_states: torch.Tensor, settings, backend=None, progress=None):
    """`(report, metrics)`: the paired evaluation report and its JSON-ready summary."""
    report = evaluate(problem, controllers, initial_states, max_steps=settings.max_steps, seed=settings.seed,
                      reference="base", backend=backend, progress=progress)
    metrics = {name: result.to_json() for name, result in report.items()}
    for name, reference in COMPARISONS:
        diff = report[name].costs - report[reference].costs
        metrics[name][f"paired_diff_vs_{reference}"] = {"mean": float(diff.mean()), "ci95": list(interval95(diff))}
    return report, metrics
