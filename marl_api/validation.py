"""Argument checks shared by the problems: each refuses a bad value with a message naming it."""

from __future__ import annotations

import numbers

import torch


class ConfigError(ValueError):
    """A config value that cannot work; the message names its key."""


def config_at_least(key: str, value, low: int) -> None:
    """A config integer `>= low`, else a `ConfigError` naming `key`."""
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or value < low:
        raise ConfigError(f"{key} must be an integer >= {low}, got {value!r}")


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


def step_controls(problem, x, u, values=None) -> None:
    """Refuse joint controls that `problem.step(x, u, w)` cannot apply: not `long[*batch, m]` for
    the states `x[*batch, *state_shape]` (no broadcasting of one row to every state), or with a
    component outside [0, q), which a table lookup would read as another cell's or another joint
    control's entry. `values`: the same controls in a narrower integer copy the step makes anyway,
    to check the range on (a reduction over int32 is several times faster than over int64)."""
    batch = tuple(x.shape[: x.dim() - len(problem.state_shape)])
    m, q = problem.num_agents, problem.num_controls
    if tuple(u.shape) != (*batch, m) or u.dtype != torch.long:
        raise ValueError(
            f"step: controls must be long{[*batch, m]} for states of shape {tuple(x.shape)}, got "
            f"{u.dtype} of shape {tuple(u.shape)}"
        )
    values = u if values is None else values
    if values.numel():
        low, high = torch.aminmax(values)
        if int(low) < 0 or int(high) >= q:
            bad = values[(values < 0) | (values >= q)][0].item()
            raise ValueError(f"step: a control must lie in [0, {q}), got {bad}")


def allowed_controls(problem, x, u, source: str) -> None:
    """Refuse controls `u` that `source` (a policy or controller) returned at the states `x[B]`:
    not `long[B, m]`, or a component outside `U^l(x)` at a non-terminal state. The message names
    the agent and the state."""
    m, q = problem.num_agents, problem.num_controls
    if not isinstance(u, torch.Tensor) or tuple(u.shape) != (len(x), m) or u.dtype != torch.long:
        got = f"{u.dtype} of shape {tuple(u.shape)}" if isinstance(u, torch.Tensor) else type(u).__name__
        raise ValueError(f"{source} must return controls long[{len(x)}, {m}] for {len(x)} states, got {got}")
    inside = (u >= 0) & (u < q)
    allowed = problem.control_mask(x).gather(-1, u.clamp(0, q - 1).unsqueeze(-1)).squeeze(-1) & inside
    if not bool(allowed.all()):
        bad = ~allowed & ~problem.is_terminal(x).unsqueeze(-1)
        if bool(bad.any()):
            state, agent = bad.nonzero()[0].tolist()
            raise ValueError(
                f"{source} chose control {u[state, agent].item()} for agent {agent}, which is not in "
                f"U^{agent}(x) at the state {x[state].tolist()}"
            )


def nonempty_controls(x, mask, terminal) -> None:
    """Refuse minimisations over an empty control set: `mask[B, m, q]`, the agents' allowed
    controls at the states `x[B]`, has no True for some agent of a non-terminal state."""
    empty = ~mask.any(-1) & ~terminal.unsqueeze(-1)
    if bool(empty.any()):
        state, agent = empty.nonzero()[0].tolist()
        raise ValueError(
            f"control_mask: agent {agent} has no allowed control at the non-terminal state "
            f"{x[state].tolist()} (U^{agent}(x) is empty)"
        )


def step_result(problem, x, result) -> tuple:
    """`(next states, costs)` of `problem.step` at the states `x[B]`, refused unless they are
    `state_dtype[B, *state_shape]` and floating `[B]`."""
    if not isinstance(result, tuple) or len(result) != 2:
        raise ValueError(f"step must return (next states, costs), got {type(result).__name__}")
    y, g = result
    shape = (len(x), *problem.state_shape)
    if not isinstance(y, torch.Tensor) or tuple(y.shape) != shape or y.dtype != problem.state_dtype:
        got = f"{y.dtype} of shape {tuple(y.shape)}" if isinstance(y, torch.Tensor) else type(y).__name__
        raise ValueError(f"step must return next states {problem.state_dtype}{list(shape)}, got {got}")
    if not isinstance(g, torch.Tensor) or tuple(g.shape) != (len(x),) or not g.is_floating_point():
        got = f"{g.dtype} of shape {tuple(g.shape)}" if isinstance(g, torch.Tensor) else type(g).__name__
        raise ValueError(f"step must return floating costs [{len(x)}], got {got}")
    return y, g
