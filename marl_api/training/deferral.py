"""Where mu^{k+1} defers to the heuristic (`trainer.defer_below`), the last step of phase 4.

The distilled network matches its labels in most states, not all, and its mistakes compound where
it plays alone: on a problem whose controls can leave the state as it is (spiders that stay put,
a courier that waits), agents whose networks each choose a control that does nothing wait
forever, and on a stochastic shortest path problem (Section II) a policy that never terminates
from some states costs without bound, however good it is elsewhere. Multiagent rollout never does
this (its cost improvement keeps it proper where its base is proper); its imitation can. So
mu^{k+1} may play the heuristic mu^0's control wherever its network is unsure, its most probable
control's probability below a threshold c (`PolicyNetwork.defer_below`): it departs from mu^0,
which terminates, only where it has learned the rollout's control well.

The threshold is chosen by play: mu^{k+1} never deferring (c = 0) and deferring below each c of
`trainer.defer_below` play the same fresh paired episodes alone, as many as the policy episodes,
and in turn each threshold replaces the one chosen so far only when it is clearly better
(`clearly_better`): on a problem where deferral does not help, the network goes on as distilled.
"""

from __future__ import annotations

import copy

import torch

from marl_api.evaluation import InitialStates, clearly_better, evaluate
from marl_api.policies.networks import NetworkPolicy


def chosen_deferral(problem, network, thresholds, episodes: int, settings, generator, backend=None, progress=None):
    """Set `network`'s deferral to the threshold whose policy plays best alone (module docstring) on
    `episodes` fresh paired episodes drawn from `generator`, capped at `settings.max_steps`; its
    report `{"episodes", "tried": [{"confidence", "mean_cost", "vs_none", "terminated",
    "finished_vs_none"}], "chosen"}` (the paired differences to the network that never defers, as
    in `eval.json`), `chosen` the threshold kept (0: the network never defers)."""
    tried = [0.0, *thresholds]
    controllers = {}
    for c in tried:
        candidate = copy.deepcopy(network)
        candidate.defer_below(c)
        controllers[f"defer_{c:g}"] = NetworkPolicy(problem, candidate)
    seeds = torch.randint(1 << 31, (2,), generator=generator, device="cpu").tolist()
    states = InitialStates(problem, episodes, seeds[0])
    results = list(
        evaluate(
            problem, controllers, states, settings.max_steps, seeds[1], backend=backend, progress=progress
        ).values()
    )
    chosen = 0
    for i, result in enumerate(results[1:], 1):
        if clearly_better(result, results[chosen], problem.discount):
            chosen = i
    network.defer_below(tried[chosen])
    report = [
        {
            "confidence": c,
            "mean_cost": result.mean,
            "terminated": result.terminated,
            "vs_none": result.to_json()["paired_diff"],
            "finished_vs_none": result.to_json()["finished_diff"],
        }
        for c, result in zip(tried, results)
    ]
    return {"episodes": episodes, "tried": report, "chosen": tried[chosen]}
