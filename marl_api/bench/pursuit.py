"""Suite `pursuit`: agent-steps per second of the batched `Pursuit` model against PettingZoo's own
`step` on the same machine (the target: at least 1,000 times faster per agent-step).

One repeat is one call of `marl_api.pettingzoo.throughput.pursuit_throughput`: uniformly random
pursuer actions, drawn before the clock starts, for `model_steps` stages of `batch` model states
stepped at once (disturbances drawn inside the timed region, as PettingZoo draws its evader moves
inside `step`) and for `env_steps` steps of one PettingZoo `parallel_env` (reset outside the clock
when an episode ends), on the problem with PettingZoo's default parameters except the grid and
agent counts of the settings. An agent-step is one pursuer for one stage of a non-terminal state.
Figures: both rates per second of wall time and per second of the process's CPU time (which a
loaded machine inflates less), and their ratios, median and spread over `repeats` after one
untimed, shorter warm-up call. The target is the wall-time ratio at `target_ratio` or more.
Checks: PettingZoo's agent-steps are exactly `env_steps x n_pursuers` (every pursuer is alive at
every step), the model's are a whole number of pursuers per stage, at most `batch x model_steps x
n_pursuers`, and the same in every repeat (the same seed draws the same work).

PettingZoo is an optional extra (`pip install 'marl_api[pettingzoo]'`): without it the suite is
skipped, with a note that says so, and has no figures.
"""

from __future__ import annotations

from dataclasses import asdict

import torch

from marl_api.bench.measure import Figure, SuiteResult, Target

MISSING = (
    "skipped: PettingZoo's SISL environments are not installed (pip install 'marl_api[pettingzoo]'), "
    "so there is no PettingZoo step to compare the model against"
)


def _pettingzoo_missing() -> str | None:
    """Why PettingZoo cannot be measured here, or None when it can."""
    try:
        import pettingzoo.sisl  # noqa: F401
    except ImportError as err:
        return f"{MISSING}: {err}"
    return None


def run(settings, quick: bool, device: torch.device) -> SuiteResult:
    """On the CPU whatever `device`: the comparison is with PettingZoo's own step, which runs there."""
    missing = _pettingzoo_missing()
    if missing:
        return SuiteResult("pursuit", asdict(settings), [], notes=[missing], skipped=missing)
    from marl_api.pettingzoo.throughput import pursuit_throughput
    from marl_api.problems.pursuit import Pursuit

    problem = Pursuit(
        x_size=settings.x_size, y_size=settings.y_size, n_evaders=settings.n_evaders, n_pursuers=settings.n_pursuers
    )
    n = problem.n_pursuers

    def measure(model_steps: int, env_steps: int):
        return pursuit_throughput(
            problem, batch=settings.batch, model_steps=model_steps, env_steps=env_steps, seed=settings.seed
        )

    measure(min(settings.model_steps, 10), min(settings.env_steps, 20))  # warm-up: allocator, lookup tables
    runs = [measure(settings.model_steps, settings.env_steps) for _ in range(settings.repeats)]
    last = runs[-1]
    model_work = {"states": settings.batch, "stages": settings.model_steps, "agent_steps": last.model_agent_steps}
    env_work = {"steps": settings.env_steps, "agent_steps": last.pettingzoo_agent_steps}
    figures = [
        Figure("model: agent-steps/s", "agent-steps/s", [r.model_agent_steps_per_s for r in runs], work=model_work),
        Figure("model: agent-steps per CPU second", "agent-steps/s", [r.model_agent_steps_per_cpu_s for r in runs]),
        Figure(
            "PettingZoo step: agent-steps/s",
            "agent-steps/s",
            [r.pettingzoo_agent_steps_per_s for r in runs],
            work=env_work,
        ),
        Figure(
            "PettingZoo step: agent-steps per CPU second",
            "agent-steps/s",
            [r.pettingzoo_agent_steps_per_cpu_s for r in runs],
        ),
        Figure("model / PettingZoo, per wall second", "x", [r.ratio for r in runs]),
        Figure("model / PettingZoo, per CPU second", "x", [r.cpu_ratio for r in runs]),
    ]
    most = settings.batch * settings.model_steps * n
    checks = {
        f"PettingZoo agent-steps = env_steps x pursuers = {settings.env_steps * n} in every repeat": all(
            r.pettingzoo_agent_steps == settings.env_steps * n for r in runs
        ),
        f"model agent-steps: a multiple of {n} pursuers, > 0 and <= batch x model_steps x pursuers = {most}": all(
            r.model_agent_steps % n == 0 and 0 < r.model_agent_steps <= most for r in runs
        ),
        "model agent-steps are the same in every repeat (same seed)": len({r.model_agent_steps for r in runs}) == 1,
    }
    ratio, cpu_ratio = figures[4], figures[5]
    notes = [
        f"Pursuit(x_size={problem.x_size}, y_size={problem.y_size}, n_evaders={problem.n_evaders}, "
        f"n_pursuers={n}), PettingZoo's other defaults; random pursuer actions",
        f"model: {settings.batch} states x {settings.model_steps} stages in one batch "
        f"({last.model_agent_steps} agent-steps a repeat); PettingZoo: {settings.env_steps} parallel steps of "
        f"one environment ({last.pettingzoo_agent_steps} agent-steps a repeat)",
        f"ratio per agent-step: {ratio.median:.0f}x per wall second, {cpu_ratio.median:.0f}x per CPU second "
        f"(medians over {settings.repeats} repeats)",
    ]
    targets = (
        []
        if quick
        else [
            Target(
                "pursuit: model / PettingZoo agent-steps per wall second",
                ratio.median,
                settings.target_ratio,
                at_most=False,
                unit="x",
            )
        ]
    )
    return SuiteResult("pursuit", asdict(settings), figures, targets, checks, notes)
