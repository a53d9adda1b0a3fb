"""Suite `memory`: peak memory of a Q-factor computation (`q_factors`).

`q_factors` holds at most `max_batch` trajectories at once, so its peak memory should follow
`max_batch` and not the work (states x candidates x samples). Two series at `states` states of
grid spiders and flies with random flies and random candidate joint controls: the largest `work`
entry at each `max_batch`, and each `work` entry `[candidates, samples]` at `fixed_max_batch`.
The figure is the rise of the resident set's high-water mark above its level at the start of the
computation (`marl_api.bench.measure.PeakMemory`). What remains proportional to the work is the
vector of the trajectories' costs, 8 bytes a trajectory, which the notes size.
"""

from __future__ import annotations

from dataclasses import asdict

import torch

from marl_api.bench.measure import DevicePeakMemory, Figure, PeakMemory, SuiteResult, Target
from marl_api.problems import SpidersAndFlies
from marl_api.rollout import Work, q_factors


def _peaks(problem, x, candidates, samples: int, max_batch: int, repeats: int, seed: int):
    """`(peak increases in MiB, work of one computation)`: of the resident set on the CPU, of
    torch's allocations on a GPU."""
    peaks = []
    for _ in range(repeats):
        work = Work()
        with PeakMemory() if x.device.type == "cpu" else DevicePeakMemory(x.device) as peak:
            q_factors(
                problem,
                x,
                candidates,
                problem.base_policy(),
                samples=samples,
                seed=seed,
                max_batch=max_batch,
                work=work,
            )
        peaks.append(peak.increase_mib)
    return peaks, work


def run(settings, quick: bool, device: torch.device) -> SuiteResult:
    rows, cols = settings.size
    problem = SpidersAndFlies((rows, cols), settings.spiders, settings.flies, fly_motion="random", stage_cost="time")
    problem = problem.to(device)
    generator = torch.Generator().manual_seed(settings.seed)
    x = problem.sample_initial(settings.states, generator)
    largest = max(c for c, _ in settings.work)
    pool = torch.randint(problem.num_controls, (settings.states, largest, problem.num_agents), generator=generator)
    pool = pool.to(device)
    figures, checks = [], {}

    def point(label, candidates, samples, max_batch):
        peaks, work = _peaks(problem, x, pool[:, :candidates], samples, max_batch, settings.repeats, settings.seed)
        trajectories = settings.states * candidates * samples
        figures.append(
            Figure(
                label,
                "MiB",
                peaks,
                work={
                    "trajectories": trajectories,
                    "max_batch": max_batch,
                    "q_factors": work.q_factors,
                    "agent_steps": work.agent_steps,
                },
            )
        )
        checks[f"{label}: Q-factors = states x candidates"] = work.q_factors == settings.states * candidates

    last_candidates, last_samples = settings.work[-1]
    for max_batch in settings.max_batch:
        point(
            f"max_batch={max_batch}, {settings.states * last_candidates * last_samples} trajectories",
            last_candidates,
            last_samples,
            max_batch,
        )
    for candidates, samples in settings.work:
        point(
            f"max_batch={settings.fixed_max_batch}, {settings.states * candidates * samples} trajectories "
            f"({candidates} candidates x {samples} samples)",
            candidates,
            samples,
            settings.fixed_max_batch,
        )
    by_batch = figures[: len(settings.max_batch)]
    by_work = figures[len(settings.max_batch) :]
    batch_ratio = by_batch[-1].median / max(by_batch[0].median, 1e-9)
    costs_mib = 8 * by_work[-1].work["trajectories"] / 2**20
    work_ratio = (by_work[-1].median - costs_mib) / max(by_work[0].median, 1e-9)
    notes = [
        f"{problem!r}, {settings.states} states",
        f"max_batch x{settings.max_batch[-1] / settings.max_batch[0]:.0f}: peak x{batch_ratio:.2f}; work "
        f"x{by_work[-1].work['trajectories'] / by_work[0].work['trajectories']:.0f} at fixed max_batch: peak "
        f"x{by_work[-1].median / max(by_work[0].median, 1e-9):.2f}, x{work_ratio:.2f} without the costs vector",
        f"proportional to the work: the trajectories' costs, 8 bytes a trajectory ({costs_mib:.1f} MiB at the "
        f"largest work), kept for the per-pair means and standard errors",
    ]
    targets = (
        []
        if quick
        else [
            Target(
                "memory: peak at the largest work less its costs vector / peak at the smallest, fixed max_batch",
                work_ratio,
                settings.target_work_ratio,
                at_most=True,
                unit="x",
            ),
            Target(
                "memory: peak at the largest max_batch / at the smallest",
                batch_ratio,
                settings.target_batch_ratio,
                at_most=False,
                unit="x",
            ),
        ]
    )
    return SuiteResult("memory", asdict(settings), figures, targets, checks, notes)
