"""`check_devices`: does a problem run where its states are (docs/contract.md, "Devices")?

Checked on a machine without a GPU: each method is called on CPU states twice, once as it is and
once with torch's default device set to `meta`. A tensor the method makes without `device=` then
lands on `meta`, where an operation with the CPU states fails or gives other numbers; a method
that makes every tensor on its input's device gives the same result both times. On a GPU the
first kind would fail (a CPU tensor beside the GPU states), so `check_devices` names each such
method before a run on `device=cuda` does. What it cannot see: a tensor made at import time (a
module-level table, on the CPU), which `Problem.to` does not move; keep tables as attributes.
"""

from __future__ import annotations

import torch

from marl_api.problems.base import Problem
from marl_api.problems.check import ContractError


def check_devices(problem: Problem, states: int = 16, seed: int = 0) -> None:
    """Call the methods of `problem` (and its heuristic) on `states` of its initial states, plain
    and under the `meta` default device; a `ContractError` naming every method whose result
    differs or that fails there."""
    generator = torch.Generator().manual_seed(seed)
    x = problem.sample_initial(states, generator)
    heuristic = problem.base_policy()
    u = heuristic(x)
    uniform = torch.rand((len(x), *problem.disturbance_shape), generator=generator)
    w = problem.disturbance_from_uniform(uniform)
    calls = {
        "control_mask": lambda: problem.control_mask(x),
        "is_terminal": lambda: problem.is_terminal(x),
        "disturbance_from_uniform": lambda: problem.disturbance_from_uniform(uniform),
        "disturbance_support": problem.disturbance_support,
        "step": lambda: problem.step(x, u, w),
        "features": lambda: problem.features(x),
        "agent_features": lambda: problem.agent_features(x),
        "entities": lambda: problem.entities(x),
        "base_policy (the heuristic's call)": lambda: heuristic(x),
    }
    failures = []
    for name, call in calls.items():
        try:
            plain = call()
        except Exception:  # check_problem's to report (a support too large to list, say)
            continue
        try:
            with torch.device("meta"):
                there = call()
        except Exception as err:  # an operation between a meta tensor and a CPU one
            reason = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
            failures.append(f"{name}: makes a tensor on torch's default device, not on its input's ({reason})")
            continue
        if not _same(plain, there):
            failures.append(
                f"{name}: makes a tensor on torch's default device, not on its input's (its result changed)"
            )
    if failures:
        hint = "make every tensor with device=x.device (device=self.device where there is no input)"
        raise ContractError(problem, [f"{failure}; {hint}" for failure in failures])


def _same(a, b) -> bool:
    """Equal results: tensors of the same device, dtype and values (nan equal), or equal
    structures of them."""
    if isinstance(a, torch.Tensor):
        return (
            isinstance(b, torch.Tensor)
            and a.device == b.device
            and a.dtype == b.dtype
            and a.shape == b.shape
            and torch.equal(a.nan_to_num(), b.nan_to_num())
        )
    if isinstance(a, (tuple, list)):
        return isinstance(b, (tuple, list)) and len(a) == len(b) and all(_same(p, q) for p, q in zip(a, b))
    return a == b
