"""Argument checks shared by the problems: each refuses a bad value with a message naming it."""
from __future__ import annotations

import numbers

import torch


def positive_int(name: str, value) -> int:
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or value < 1:
        raise ValueError(f"{name} must be an integer >= 1, got {value!r}")
    return int(value)


def nonnegative_int(name: str, value) -> int:
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or value < 0:
        raise ValueError(f"{name} must be an integer >= 0, got {value!r}")
    return int(value)


def probability(name: str, value) -> float:
    if isinstance(value, bool) or not isinstance(value, numbers.Real) or not 0.0 <= float(value) <= 1.0:
        raise ValueError(f"{name} must be a probability in [0, 1], got {value!r}")
    return float(value)


def nonnegative_real(name: str, value) -> float:
    ok = isinstance(value, numbers.Real) and not isinstance(value, bool) and 0.0 <= float(value) < float("inf")
    if not ok:  # NaN fails the comparison too
        raise ValueError(f"{name} must be a finite number >= 0, got {value!r}")
    return float(value)


def discount(name: str, value, allow_one: bool = True) -> float:
    ok = isinstance(value, numbers.Real) and not isinstance(value, bool)
    ok = ok and 0.0 < float(value) <= 1.0 and (allow_one or float(value) < 1.0)
    if not ok:
        interval = "(0, 1]" if allow_one else "(0, 1)"
        raise ValueError(f"{name} must lie in {interval}, got {value!r}")
    return float(value)


def choice(name: str, value, options) -> str:
    if value not in options:
        raise ValueError(f"{name} must be one of {sorted(options)}, got {value!r}")
    return value


def step_controls(problem, x, u) -> None:
    """Refuse joint controls that `problem.step(x, u, w)` cannot apply: not `long[*batch, m]` for
    the states `x[*batch, *state_shape]` (no broadcasting of one row to every state), or with a
    component outside [0, q), which a table lookup would read as another cell's or another joint
    control's entry."""
    batch = tuple(x.shape[: x.dim() - len(problem.state_shape)])
    m, q = problem.num_agents, problem.num_controls
    if tuple(u.shape) != (*batch, m) or u.dtype != torch.long:
        raise ValueError(f"step: controls must be long{[*batch, m]} for states of shape {tuple(x.shape)}, got "
                         f"{u.dtype} of shape {tuple(u.shape)}")
    if u.numel():
        low, high = torch.aminmax(u)
        if int(low) < 0 or int(high) >= q:
            bad = u[(u < 0) | (u >= q)][0].item()
            raise ValueError(f"step: a control must lie in [0, {q}), got {bad}")
