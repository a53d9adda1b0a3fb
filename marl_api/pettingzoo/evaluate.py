"""Controllers acting in the real PettingZoo `pursuit_v5` environment.

Each controller plays the same episodes: episode e is a `pursuit_v5.parallel_env` reset with the
e-th PettingZoo seed drawn from `seed`, so the initial states and the evaders' random moves (drawn
by PettingZoo from its own generator) are paired across controllers as long as their captures
agree. At every step all live episodes are read into one batch of model states
(`bridge.read_state`), the controller decides from that copy, and its actions go to each
environment's `step`. Rollout controllers simulate on the model with their own random streams;
they never see PettingZoo's generator.

Reported per controller (mean, Student-t 95% interval and paired difference to the reference):
the episode reward as PettingZoo pays it (the sum over steps of the mean over pursuers of
`step`'s rewards), the evaders caught, and the steps to catch all (the episode length, which is
`max_cycles` or `max_steps` where some evader survives; `all_caught` gives how often none does).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import torch

from marl_api.evaluation import PairedDifference, _finite, interval95
from marl_api.pettingzoo.bridge import make_env, pursuit_of, read_state
from marl_api.policies import as_controller

METRICS = ("reward", "caught", "steps")


@dataclass
class EnvResult:
    reward: torch.Tensor  # float64[N]: PettingZoo's episode reward, mean over pursuers
    caught: torch.Tensor  # float64[N]: evaders caught
    steps: torch.Tensor  # float64[N]: steps until every evader was caught (the episode length)
    all_caught: float  # fraction of episodes that caught every evader
    q_factors_per_decision: float
    ms_per_decision: float
    paired_diff: dict = field(default_factory=dict)  # metric -> PairedDifference

    def to_json(self) -> dict:
        out = {
            "all_caught": self.all_caught,
            "q_factors_per_decision": self.q_factors_per_decision,
            "ms_per_decision": self.ms_per_decision,
        }
        for name in METRICS:
            values = getattr(self, name)
            out[name] = {"mean": float(values.mean()), "ci95": _finite(interval95(values))}
            d = self.paired_diff.get(name)
            if d is not None:
                out[name]["paired_diff"] = {"vs": d.vs, "mean": d.mean, "ci95": _finite(d.ci95)}
        return out


class EnvReport(dict):
    """`{controller name: EnvResult}` with the settings that produced it."""

    def __init__(self, results: dict, seeds: list[int], seed: int, max_steps: int, reference: str):
        super().__init__(results)
        self.seeds, self.seed, self.max_steps, self.reference = seeds, seed, max_steps, reference

    def to_json(self, problem_config: dict | None = None) -> dict:
        return {
            "env": "pettingzoo",
            "problem": problem_config or {},
            "episodes": len(self.seeds),
            "seed": self.seed,
            "pettingzoo_seeds": self.seeds,
            "max_steps": self.max_steps,
            "controllers": {k: v.to_json() for k, v in self.items()},
        }

    def table(self) -> str:
        vs = f"vs {self.reference}"
        width = max(12, *(len(name) for name in self))
        columns = (("reward", 8, 2), ("caught", 7, 2), ("steps", 7, 1))  # metric, cell width, digits
        head = " ".join(
            [f"{'controller':<{width}}"]
            + [f"{m:>{c}} {'95% interval':>{2 * c + 2}} {vs:>{3 * c + 4}}" for m, c, _ in columns]
            + [f"{'all caught':>10} {'ms/decision':>11}"]
        )
        rows = [head, "-" * len(head)]
        for name, r in self.items():
            cells = [f"{name:<{width}}"]
            for metric, cell, digits in columns:
                values = getattr(r, metric)
                lo, hi = interval95(values)
                d = r.paired_diff.get(metric)
                diff = (
                    ""
                    if d is None or name == self.reference
                    else f"{d.mean:+.{digits}f} [{d.ci95[0]:+.{digits}f}, {d.ci95[1]:+.{digits}f}]"
                )
                cells += [
                    f"{float(values.mean()):>{cell}.{digits}f}",
                    f"{f'[{lo:.{digits}f}, {hi:.{digits}f}]':>{2 * cell + 2}}",
                    f"{diff:>{3 * cell + 4}}",
                ]
            cells += [f"{r.all_caught:>10.2f}", f"{r.ms_per_decision:>11.2f}"]
            rows.append(" ".join(cells))
        return "\n".join(rows)


def pettingzoo_seeds(episodes: int, seed: int) -> list[int]:
    """The PettingZoo seeds of the evaluation's episodes, drawn from `seed`."""
    return torch.randint(1 << 31, (episodes,), generator=torch.Generator().manual_seed(seed)).tolist()


def run_in_env(problem, controller, seeds: list[int], max_steps: int, seed: int) -> EnvResult:
    """All episodes of one controller, in lockstep, in PettingZoo environments."""
    envs = [make_env(problem, seed=s) for s in seeds]
    generator = torch.Generator().manual_seed(seed)
    work = getattr(controller, "work", None)  # a rollout controller's tally of what it simulated
    q_before = 0 if work is None else work.q_factors
    reward = torch.zeros(len(envs), dtype=torch.float64)
    live = list(range(len(envs)))
    decisions, seconds = 0, 0.0
    for _ in range(max_steps):
        if not live:
            break
        x = torch.stack([read_state(envs[e], problem) for e in live])
        start = time.perf_counter()
        u = controller(x, generator).tolist()
        seconds += time.perf_counter() - start
        decisions += len(live)
        for e, controls in zip(live, u):
            env = envs[e]
            _, rewards, _, _, _ = env.step(dict(zip(env.possible_agents, controls)))
            reward[e] += sum(rewards.values()) / len(rewards)
        live = [e for e in live if envs[e].agents]
    inners = [pursuit_of(env) for env in envs]
    caught = torch.tensor([float(i.evaders_gone.sum()) for i in inners], dtype=torch.float64)
    steps = torch.tensor([float(i.frames) for i in inners], dtype=torch.float64)
    q_work = 0 if work is None else work.q_factors - q_before
    per = max(decisions, 1)
    return EnvResult(
        reward=reward,
        caught=caught,
        steps=steps,
        all_caught=float((caught == problem.n_evaders).double().mean()),
        q_factors_per_decision=q_work / per,
        ms_per_decision=1000.0 * seconds / per,
    )


def evaluate_in_env(
    problem, controllers: dict, episodes: int, seed: int = 0, max_steps: int = 500, reference: str | None = None
) -> EnvReport:
    """Run each controller on the same `episodes` PettingZoo episodes; paired differences of every
    metric to `reference` (default: "base" when present, else the first controller)."""
    if not controllers:
        raise ValueError("controllers is empty: give at least one")
    reference = reference or ("base" if "base" in controllers else next(iter(controllers)))
    if reference not in controllers:
        raise ValueError(f"reference {reference!r} is not one of the controllers {list(controllers)}")
    seeds = pettingzoo_seeds(episodes, seed)
    results = {name: run_in_env(problem, as_controller(c), seeds, max_steps, seed) for name, c in controllers.items()}
    for r in results.values():
        for metric in METRICS:
            diff = getattr(r, metric) - getattr(results[reference], metric)
            r.paired_diff[metric] = PairedDifference(reference, float(diff.mean()), interval95(diff))
    return EnvReport(results, seeds, seed, max_steps, reference)
