"""Random generators derived from (seed, iteration, phase).

Every phase of iteration k draws its randomness from its own generator, made afresh from the run's
seed, k and the phase's name. Nothing random carries over from one phase or iteration to the next,
so recomputing an iteration from the checkpoint it started from reproduces it bit for bit.
"""

from __future__ import annotations

import torch

from marl_api import streams

PHASES = ("init", "sample", "value", "improve", "distil", "cost_unit", "revisit", "redistil", "rule", "defer")


def phase_seed(seed: int, iteration: int, phase: str) -> int:
    """A 32-bit seed that is a pure function of (seed, iteration, phase)."""
    h = streams.combine(streams.mix(torch.tensor(seed & 0xFFFFFFFF, dtype=torch.int64, device="cpu")), iteration)
    return int(streams.combine(h, PHASES.index(phase)))


def phase_generator(seed: int, iteration: int, phase: str) -> torch.Generator:
    return torch.Generator().manual_seed(phase_seed(seed, iteration, phase))
