"""Phase 5 of an iteration (Fig. 7): paired evaluation of the iteration's controllers.

On a fixed set of evaluation episodes (the same initial states and disturbance streams every
iteration, `marl_api.evaluation`), the controllers `ITERATION` of the catalogue
(`marl_api.catalogue`): the base policy mu^k (`base`), its multiagent rollout (`base_multiagent`,
eq. 8), the distilled mu^{k+1} (`policy`), autonomous rollout with base mu^k and signaling policy
mu^{k+1} (`autonomous`, eq. 24; an agent keeps the control of `rollout.fallback` when none is
clearly better) and with the base policy as signaling policy (`autonomous_base`, eq. 10); from
iteration 1 on also the problem's heuristic mu^0 (`heuristic`). Rollouts use the samples,
truncation and significance rule of `rollout`, and the terminal cost J~_k.

The policies alone (mu^k, mu^{k+1} and the heuristic) are compared again on the
`trainer.policy_episodes` episodes of `policy_states` (`compare_policies`): with no lookahead they
cost seconds, and the step of a late iteration (a few hundredths of a stage) is below what the
evaluation's episodes resolve (a thousand in `marl-train`'s config).
"""

from __future__ import annotations

import torch

from marl_api.catalogue import Catalogue
from marl_api.evaluation import evaluate, interval95, paired_report

# The controllers evaluated at every iteration, in table order (then `heuristic` from iteration 1 on).
ITERATION = ("base", "base_multiagent", "policy", "autonomous", "autonomous_base")
# (controller, reference): paired differences reported besides those against `base`.
COMPARISONS = [("autonomous", "autonomous_base"), ("autonomous", "base_multiagent")]


def iteration_controllers(problem, base_policy, policy, rollout, terminal_cost, heuristic=None) -> dict:
    """The controllers evaluated at iteration k (`ITERATION`, in table order) of base policy mu^k
    `base_policy`, mu^{k+1} `policy` and J~_k `terminal_cost`, and `heuristic` when given (mu^0,
    once mu^k is a network; None: mu^k is the heuristic)."""
    catalogue = Catalogue(
        problem,
        rollout,
        heuristic=base_policy if heuristic is None else heuristic,
        base=base_policy,
        policy=policy,
        terminal_cost=terminal_cost,
        kind="iteration",
    )
    return catalogue.controllers(ITERATION + (() if heuristic is None else ("heuristic",)))


# The controllers that `compare_policies` evaluates on the larger set, when present.
POLICIES = ("base", "policy", "heuristic")


def alone(controllers: dict) -> dict:
    """The policies of `controllers` (`POLICIES`), without the rollouts."""
    return {name: controllers[name] for name in POLICIES if name in controllers}


def evaluation_states(problem, settings, episodes: int | None = None) -> torch.Tensor:
    """The fixed evaluation episodes' initial states, drawn with `eval.seed`: `eval.episodes` of
    them, or `episodes`."""
    count = settings.episodes if episodes is None else episodes
    return problem.sample_initial(count, torch.Generator().manual_seed(settings.seed))


def paired(problem, controllers: dict, initial_states: torch.Tensor, settings, backend=None, progress=None):
    """The evaluation report of `controllers` from `initial_states`, paired against `base`, with
    `eval`'s seed and stage limit."""
    return evaluate(
        problem,
        controllers,
        initial_states,
        max_steps=settings.max_steps,
        seed=settings.seed,
        reference="base",
        backend=backend,
        progress=progress,
    )


def assess(problem, controllers: dict, initial_states: torch.Tensor, settings, backend=None, progress=None, known=None):
    """`(report, metrics)`: the paired evaluation report and its JSON-ready summary. `known`:
    results of some of the controllers on these episodes, with this seed and stage limit, played
    already (the label check's rollout of mu^k, `loop.replayed`): they are read, not played again
    (those of controllers not given are left out)."""
    known = known or {}
    played = paired(
        problem,
        {name: c for name, c in controllers.items() if name not in known},
        initial_states,
        settings,
        backend,
        progress,
    )
    results = {name: known.get(name) or played[name] for name in controllers}
    report = paired_report(results, played.episodes, played.seed, played.max_steps, played.reference)
    metrics = {name: result.to_json() for name, result in report.items()}
    for name, reference in COMPARISONS:
        if name not in report or reference not in report:  # an iteration without the rollouts
            continue
        diff = report[name].costs - report[reference].costs
        metrics[name][f"paired_diff_vs_{reference}"] = {"mean": float(diff.mean()), "ci95": list(interval95(diff))}
    return report, metrics


def compare_policies(problem, controllers: dict, policy_states: torch.Tensor, settings, backend=None, progress=None):
    """The JSON-ready paired evaluation of the policies alone (`POLICIES`) on `policy_states`,
    `{"episodes": n, "controllers": {name: result}}`: `policy`'s `paired_diff` is the iteration's
    step mu^{k+1} - mu^k."""
    report = paired(problem, alone(controllers), policy_states, settings, backend, progress)
    return {"episodes": len(policy_states), "controllers": {name: r.to_json() for name, r in report.items()}}
