"""Suite `train`: one iteration of approximate multiagent policy iteration (the paper's
Fig. 7), phase by phase.

It composes the trainer's config (`configs/<config>.yaml` with `overrides`), checks it and builds
the problem as `marl-train` does (`marl_api.training.setup.prepare`), and runs iteration 0 from fresh
networks (`marl_api.training.loop.run_iteration`) in a temporary run folder, without progress
bars. Figures: the iteration's total time and the time of each of its phases (sampling, value
targets and fit, improvement, distillation, evaluation), as the trainer measures them. The
target is the total under `target_seconds`.
"""

from __future__ import annotations

import tempfile
import time
from dataclasses import asdict
from pathlib import Path

import torch

from marl_api.bench.measure import Figure, SuiteResult, Target
from marl_api.training.setup import compose_training, prepare
from marl_api.training import outputs, state
from marl_api.training.assess import evaluation_states
from marl_api.training.loop import run_iteration


def run(settings, quick: bool, device: torch.device) -> SuiteResult:
    cfg = compose_training(settings.config, list(settings.overrides))
    cfg.device = str(device)
    problem = prepare(cfg)
    totals, phases, work = [], {}, {}
    for _ in range(settings.repeats):
        trainer_state = state.fresh(problem, cfg)
        eval_states = evaluation_states(problem, cfg.eval)
        policy_states = evaluation_states(problem, cfg.eval, cfg.trainer.policy_episodes)
        with tempfile.TemporaryDirectory() as run_dir:
            start = time.perf_counter()
            entry = run_iteration(
                0,
                problem,
                cfg,
                trainer_state,
                eval_states,
                policy_states,
                Path(run_dir),
                outputs.progress_bars(False),
            )
            totals.append(time.perf_counter() - start)
        for phase, seconds in entry["time"].items():
            phases.setdefault(phase, []).append(seconds)
        work = dict(entry["work"], states=entry["states"])
    figures = [Figure("one iteration", "s", totals, work=work)]
    figures += [Figure(f"phase {phase}", "s", seconds) for phase, seconds in phases.items()]
    notes = [
        f"config `{settings.config}` with overrides {list(settings.overrides)}: {problem!r}, "
        f"{cfg.trainer.states} states from {cfg.trainer.trajectories} episodes, improvement "
        f"{cfg.trainer.improve_samples[0]} samples, evaluation rollouts {cfg.rollout.samples} samples, truncation "
        f"{cfg.rollout.truncation}, {cfg.eval.episodes} evaluation episodes, the policies alone on "
        f"{cfg.trainer.policy_episodes} episodes"
    ]
    targets = (
        []
        if quick
        else [
            Target(
                "train: one iteration of the default config",
                figures[0].median,
                settings.target_seconds,
                at_most=True,
                unit="s",
            )
        ]
    )
    return SuiteResult("train", asdict(settings), figures, targets, notes=notes)
