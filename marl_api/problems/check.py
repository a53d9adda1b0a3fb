"""`check_problem`: does a problem keep the `Problem` contract?

A user's simulator is checked as the library will use it, on batches of states it reaches:
initial states, then states after random valid controls and after the base policy, terminal ones
among them. Each rule that fails is reported with the method it concerns and what was wrong; all
failures are gathered and raised together as one `ContractError`, and nothing is raised when the
problem keeps the contract. The rules:

- it subclasses `Problem`; `num_agents`, `num_controls` are integers >= 1, `discount` lies in
  (0, 1], `state_shape` and `disturbance_shape` are tuples of integers, `state_dtype` a dtype;
- `initial_states(n, generator)`: `state_dtype[n, *state_shape]`, the same for the same seed;
- `is_terminal`: `bool[n]`; `control_mask`: `bool[n, m, q]`, every agent of a non-terminal state
  has an allowed control;
- `disturbance_from_uniform`: `[n, *disturbance_shape]`;
- `step(x, u, w)`: next states `state_dtype[n, *state_shape]`, finite floating costs `[n]`, the
  same result when called twice and for each state whether it is stepped alone or in a batch (in
  any order); terminal states stay put at cost 0;
- `disturbance_support()` (when finite): values `[W, *disturbance_shape]`, probabilities `[W]`,
  non-negative and summing to 1; every sampled disturbance is one of the values, and with few
  values their sampled frequencies agree with the probabilities; `is_deterministic` is true exactly
  when W = 1;
- `features`: finite floats `[n, F]`; `agent_features`: finite floats `[n, m, F_a]`;
- `entities` (when the problem defines it): `(positions float[n, N, d], features float[n, N, f],
  present bool[n, N])`, finite, with the same N >= m, d >= 1 and f in every batch; the first m
  entities are the agents, present at every non-terminal state; the same result when called
  twice and for each state whether it is described alone or in a batch (in any order);
- `base_policy()`: `long[n, m]` controls allowed by `control_mask`;
- `config()`: a dict.
"""

from __future__ import annotations

import math
import numbers

import torch

from marl_api.problems.base import Problem


class ContractError(ValueError):
    """A problem breaks the `Problem` contract; `failures` lists each broken rule."""

    def __init__(self, problem, failures: list[str]):
        self.failures = failures
        lines = "\n".join(f"  - {failure}" for failure in failures)
        super().__init__(f"{problem!r} breaks the Problem contract in {len(failures)} place(s):\n{lines}")


def check_problem(problem, states: int = 64, seed: int = 0, samples: int = 4096) -> None:
    """Check `problem` against the contract (module docstring) on `states` states of each kind;
    `samples` disturbances test the support. Raises `ContractError` naming every failure."""
    failures: list[str] = []
    if not isinstance(problem, Problem):
        raise ContractError(problem, [f"{type(problem).__name__} does not subclass marl_api.problems.Problem"])
    _check_attributes(problem, failures)
    if failures:
        raise ContractError(problem, failures)
    checks = _Checks(problem, failures)
    x = checks.initial_states(states, seed)
    if x is not None:
        batches = checks.reached_states(x, seed)
        for batch in batches:
            checks.masks_and_terminal(batch)
            checks.step(batch, seed)
            checks.features(batch)
            checks.entities(batch, seed)
            checks.base_policy(batch)
    checks.support(seed, samples)
    try:
        config = problem.config()
        if not isinstance(config, dict):
            failures.append(f"config: must return a dict of constructor arguments, got {type(config).__name__}")
        else:
            _check_rebuild(problem, config, x, seed, failures)
    except Exception as err:
        failures.append(f"config: raised {type(err).__name__}: {err}")
    if failures:
        raise ContractError(problem, list(dict.fromkeys(failures)))


def _check_rebuild(problem, config: dict, x, seed: int, failures: list[str]) -> None:
    """`type(problem)(**config)` (without a shipped family's `name`) must build the same problem:
    the same `config()` and the same initial states, as checkpoints and `marl-eval` rebuild it."""
    name = config.get("name")
    args = {k: v for k, v in config.items() if not (k == "name" and isinstance(name, str))}
    try:
        rebuilt = type(problem)(**args)
    except Exception as err:
        failures.append(
            f"config: {type(problem).__name__}(**config()) raised {type(err).__name__}: {err}; config() must "
            f"return the constructor's arguments"
        )
        return
    if rebuilt.config() != config:
        failures.append(f"config: {type(problem).__name__}(**config()) has another config(): {rebuilt.config()}")
    elif x is not None:
        generator = torch.Generator().manual_seed(seed)
        again = rebuilt.initial_states(len(x), torch.Generator().manual_seed(seed))
        u = problem.base_policy()(x)
        uniform = torch.rand((len(x), *problem.disturbance_shape), generator=generator)
        same = isinstance(again, torch.Tensor) and again.shape == x.shape and torch.equal(again, x)
        if same:  # each draws its disturbances from the same uniforms, as the engine's streams do
            w = problem.disturbance_from_uniform(uniform)
            (y, g), (y_twice, g_twice) = problem.step(x, u, w), problem.step(x, u, w)
            y_again, g_again = rebuilt.step(x, u, rebuilt.disturbance_from_uniform(uniform))
            repeatable = torch.equal(y, y_twice) and torch.equal(g, g_twice)  # else `step` reports it
            same = not repeatable or (torch.equal(y, y_again) and torch.equal(g, g_again))
        if not same:
            failures.append(
                f"config: {type(problem).__name__}(**config()) draws other initial states or steps otherwise: "
                f"config() misses a constructor argument that changes the problem"
            )


def _call(failures: list[str], method: str, fn, *args):
    """`fn(*args)`, or None with the exception recorded as a failure of `method`."""
    try:
        return fn(*args)
    except Exception as err:  # any exception of a user's method is a finding
        failures.append(f"{method}: raised {type(err).__name__}: {err}")
        return None


def _check_attributes(problem, failures: list[str]) -> None:
    for name in ("num_agents", "num_controls"):
        value = getattr(problem, name, None)
        if isinstance(value, bool) or not isinstance(value, numbers.Integral) or value < 1:
            failures.append(f"{name}: must be an integer >= 1, got {value!r}")
    discount = getattr(problem, "discount", None)
    if isinstance(discount, bool) or not isinstance(discount, numbers.Real) or not 0.0 < discount <= 1.0:
        failures.append(f"discount: must be a number in (0, 1], got {discount!r}")
    for name in ("state_shape", "disturbance_shape"):
        value = getattr(problem, name, None)
        if not isinstance(value, tuple) or not all(isinstance(v, numbers.Integral) and v >= 0 for v in value):
            failures.append(f"{name}: must be a tuple of non-negative integers, got {value!r}")
    if not isinstance(getattr(problem, "state_dtype", None), torch.dtype):
        failures.append(f"state_dtype: must be a torch.dtype, got {getattr(problem, 'state_dtype', None)!r}")


def _tensor(
    failures: list[str], method: str, value, shape: tuple, dtype=None, floating: bool = False, what: str = ""
) -> bool:
    """Whether `value` is a tensor of `shape` (and `dtype`, or a floating dtype); else a failure."""
    label = f"{method}: {what + ' ' if what else ''}"
    if not isinstance(value, torch.Tensor):
        failures.append(f"{label}must be a torch.Tensor, got {type(value).__name__}")
        return False
    problems = []
    if tuple(value.shape) != tuple(shape):
        problems.append(f"shape {tuple(value.shape)} instead of {tuple(shape)}")
    if dtype is not None and value.dtype != dtype:
        problems.append(f"dtype {value.dtype} instead of {dtype}")
    if floating and not value.is_floating_point():
        problems.append(f"dtype {value.dtype} instead of a floating dtype")
    if problems:
        failures.append(label + " and ".join(problems))
        return False
    return True


class _Checks:
    def __init__(self, problem, failures: list[str]):
        self.p, self.failures = problem, failures
        self.m, self.q = problem.num_agents, problem.num_controls
        self.entity_layout = None  # (entities N, d, f) of the first batch `entities` describes

    def initial_states(self, n: int, seed: int):
        p, failures = self.p, self.failures
        x = _call(failures, "initial_states", p.initial_states, n, torch.Generator().manual_seed(seed))
        if x is None or not _tensor(failures, "initial_states", x, (n, *p.state_shape), p.state_dtype):
            return None
        again = _call(failures, "initial_states", p.initial_states, n, torch.Generator().manual_seed(seed))
        if isinstance(again, torch.Tensor) and not torch.equal(again, x):
            failures.append("initial_states: two calls with generators of the same seed gave different states")
        return x

    def random_controls(self, x: torch.Tensor, generator: torch.Generator) -> torch.Tensor:
        mask = self.p.control_mask(x)
        keys = torch.rand(mask.shape, generator=generator).masked_fill(~mask, 2.0)
        return keys.argmin(-1)

    def reached_states(self, x: torch.Tensor, seed: int, stages: int = 20) -> list[torch.Tensor]:
        """Batches: the initial states, states after random valid controls, and states along the
        base policy's trajectories until most have terminated (terminal ones included)."""
        p, generator = self.p, torch.Generator().manual_seed(seed + 1)
        batches = [x]
        try:
            y, z = x, x
            for t in range(stages):
                y = p.step(y, self.random_controls(y, generator), p.sample_disturbance((len(y),), generator))[0]
                z = p.step(z, p.base_policy()(z), p.sample_disturbance((len(z),), generator))[0]
                if t in (2, stages - 1):
                    batches += [y, z]
        except Exception:  # the method-by-method checks report what fails
            pass
        return batches

    def masks_and_terminal(self, x: torch.Tensor) -> None:
        p, failures, n = self.p, self.failures, len(x)
        terminal = _call(failures, "is_terminal", p.is_terminal, x)
        if terminal is not None:
            _tensor(failures, "is_terminal", terminal, (n,), torch.bool)
        mask = _call(failures, "control_mask", p.control_mask, x)
        if mask is None or not _tensor(failures, "control_mask", mask, (n, self.m, self.q), torch.bool):
            return
        empty = ~mask.any(-1)
        if isinstance(terminal, torch.Tensor) and terminal.shape == (n,):
            empty &= ~terminal.unsqueeze(-1)
        if empty.any():
            state, agent = empty.nonzero()[0].tolist()
            failures.append(
                f"control_mask: agent {agent} has no allowed control at the non-terminal state {x[state].tolist()}"
            )

    def step(self, x: torch.Tensor, seed: int) -> None:
        p, failures, n = self.p, self.failures, len(x)
        generator = torch.Generator().manual_seed(seed + 2)
        try:
            u = self.random_controls(x, generator)
            uniform = torch.rand((n, *p.disturbance_shape), generator=generator)
        except Exception:  # control_mask's own check reports it
            return
        w = _call(failures, "disturbance_from_uniform", p.disturbance_from_uniform, uniform)
        if w is None or not _tensor(failures, "disturbance_from_uniform", w, (n, *p.disturbance_shape)):
            return
        result = _call(failures, "step", p.step, x, u, w)
        if result is None:
            return
        if not isinstance(result, tuple) or len(result) != 2:
            failures.append(f"step: must return (next states, costs), got {type(result).__name__}")
            return
        y, g = result
        ok = _tensor(failures, "step", y, (n, *p.state_shape), p.state_dtype, what="next states")
        ok &= _tensor(failures, "step", g, (n,), floating=True, what="costs")
        if not ok:
            return
        if not torch.isfinite(g).all():
            failures.append(
                f"step: costs must be finite, got {g[~torch.isfinite(g)][0].item()} at the state "
                f"{x[~torch.isfinite(g)][0].tolist()}"
            )
        again = p.step(x, u, w)
        if not (torch.equal(again[0], y) and torch.equal(again[1], g)):
            failures.append(
                "step: two calls with the same (x, u, w) gave different results (a step must draw "
                "no randomness of its own: all of it comes from w)"
            )
        order = torch.randperm(n, generator=generator)
        shuffled = p.step(x[order], u[order], w[order])
        single = p.step(x[:1], u[:1], w[:1])
        if not (
            torch.equal(shuffled[0], y[order])
            and torch.equal(shuffled[1], g[order])
            and torch.equal(single[0], y[:1])
            and torch.equal(single[1], g[:1])
        ):
            failures.append("step: a state's result depends on the other states of the batch or on their order")
        terminal = p.is_terminal(x)
        if isinstance(terminal, torch.Tensor) and terminal.shape == (n,) and terminal.any():
            moved = (y[terminal] != x[terminal]).flatten(1).any(-1) | (g[terminal] != 0)
            if moved.any():
                state = x[terminal][moved][0].tolist()
                failures.append(
                    f"step: a terminal state must stay put at cost 0; {state} moved or cost "
                    f"{g[terminal][moved][0].item()}"
                )

    def features(self, x: torch.Tensor) -> None:
        p, failures, n = self.p, self.failures, len(x)
        for method, expected_rank in (("features", 2), ("agent_features", 3)):
            value = _call(failures, method, getattr(p, method), x)
            if value is None:
                continue
            if (
                not isinstance(value, torch.Tensor)
                or value.dim() != expected_rank
                or not value.is_floating_point()
                or value.shape[0] != n
                or (expected_rank == 3 and value.shape[1] != self.m)
            ):
                shape = "[n, F]" if expected_rank == 2 else f"[n, m={self.m}, F]"
                got = f"{tuple(value.shape)} {value.dtype}" if isinstance(value, torch.Tensor) else type(value).__name__
                failures.append(f"{method}: must return floats {shape} for {n} states, got {got}")
            elif not torch.isfinite(value).all():
                failures.append(f"{method}: must be finite, got a non-finite entry")
            elif not torch.equal(getattr(p, method)(x[:1]), value[:1]):
                failures.append(f"{method}: a state's features depend on the other states of the batch")

    def entities(self, x: torch.Tensor, seed: int) -> None:
        """`entities(x)` (module docstring), when the problem overrides `Problem.entities`."""
        p, failures, n = self.p, self.failures, len(x)
        if type(p).entities is Problem.entities:
            return
        value = _call(failures, "entities", p.entities, x)
        if value is None or value is NotImplemented:  # it raised (recorded), or it describes no entities
            return
        if not (isinstance(value, tuple) and len(value) == 3 and all(isinstance(t, torch.Tensor) for t in value)):
            failures.append(
                f"entities: must return Entities(positions, features, present), three tensors, or None; "
                f"got {type(value).__name__}"
            )
            return
        positions, features, present = value
        shapes = ", ".join(
            f"{name} {tuple(t.shape)} {t.dtype}" for name, t in zip(("positions", "features", "present"), value)
        )
        if not (
            positions.dim() == 3
            and positions.is_floating_point()
            and positions.shape[0] == n
            and positions.shape[1] >= self.m
            and positions.shape[2] >= 1
            and features.dim() == 3
            and features.is_floating_point()
            and features.shape[:2] == positions.shape[:2]
            and present.dtype == torch.bool
            and present.shape == positions.shape[:2]
        ):
            failures.append(
                f"entities: must give positions float[n, N, d], features float[n, N, f] and present bool[n, N] "
                f"for n={n} states, N >= m={self.m} entities and d >= 1; got {shapes}"
            )
            return
        layout = (positions.shape[1], positions.shape[2], features.shape[2])
        self.entity_layout = self.entity_layout or layout
        if layout != self.entity_layout:
            failures.append(
                f"entities: (entities N, d, f) = {layout} here but {self.entity_layout} in another batch: they are "
                f"fixed by the problem"
            )
        if not (torch.isfinite(positions).all() and torch.isfinite(features).all()):
            failures.append("entities: positions and features must be finite, got a non-finite entry")
        terminal = _call([], "is_terminal", p.is_terminal, x)  # its own check reports a failure
        if isinstance(terminal, torch.Tensor) and terminal.shape == (n,) and terminal.dtype == torch.bool:
            absent = ~present[:, : self.m] & ~terminal.unsqueeze(-1)
            if absent.any():
                state, agent = absent.nonzero()[0].tolist()
                failures.append(
                    f"entities: entity {agent} is absent at the non-terminal state {x[state].tolist()}: the first "
                    f"m={self.m} entities must be the agents (entity l is agent l), present while the problem runs"
                )
        again = p.entities(x)
        if not all(torch.equal(a, b) for a, b in zip(again, value)):
            failures.append("entities: two calls on the same states gave different results")
        order = torch.randperm(n, generator=torch.Generator().manual_seed(seed + 4))
        shuffled, single = p.entities(x[order]), p.entities(x[:1])
        if not all(torch.equal(s, t[order]) and torch.equal(o, t[:1]) for s, o, t in zip(shuffled, single, value)):
            failures.append("entities: a state's entities depend on the other states of the batch or on their order")

    def base_policy(self, x: torch.Tensor) -> None:
        p, failures, n = self.p, self.failures, len(x)
        policy = _call(failures, "base_policy", p.base_policy)
        if policy is None:
            return
        u = _call(failures, "base_policy", policy, x)
        if u is None or not _tensor(failures, "base_policy", u, (n, self.m), torch.long, what="controls"):
            return
        if ((u < 0) | (u >= self.q)).any():
            failures.append(
                f"base_policy: controls must lie in [0, {self.q}), got {u[(u < 0) | (u >= self.q)][0].item()}"
            )
            return
        try:
            allowed = p.control_mask(x).gather(-1, u.unsqueeze(-1)).squeeze(-1) | p.is_terminal(x).unsqueeze(-1)
        except Exception:  # control_mask's or is_terminal's own check reports it
            return
        if not allowed.all():
            state, agent = (~allowed).nonzero()[0].tolist()
            failures.append(
                f"base_policy: agent {agent}'s control {u[state, agent].item()} is not in U^{agent}(x) "
                f"at the state {x[state].tolist()}"
            )

    def support(self, seed: int, samples: int) -> None:
        p, failures = self.p, self.failures
        try:
            support = p.disturbance_support()
        except ValueError:  # a support too large to enumerate: exact DP refuses it the same way
            return
        except Exception as err:
            failures.append(f"disturbance_support: raised {type(err).__name__}: {err}")
            return
        deterministic = p.is_deterministic
        if support is None:
            if deterministic:
                failures.append("is_deterministic: True, but disturbance_support() is None (give the one value)")
            return
        if not isinstance(support, tuple) or len(support) != 2:
            failures.append(
                "disturbance_support: must return (values[W, *disturbance_shape], probabilities[W]) or None"
            )
            return
        values, probabilities = support
        if (
            not isinstance(values, torch.Tensor)
            or not isinstance(probabilities, torch.Tensor)
            or probabilities.dim() != 1
            or tuple(values.shape) != (len(probabilities), *p.disturbance_shape)
        ):
            shapes = [tuple(t.shape) if isinstance(t, torch.Tensor) else type(t).__name__ for t in support]
            failures.append(
                f"disturbance_support: values must be [W, *{p.disturbance_shape}] and probabilities [W], "
                f"got {shapes[0]} and {shapes[1]}"
            )
            return
        total = float(probabilities.double().sum())
        if (probabilities < 0).any() or not math.isclose(total, 1.0, abs_tol=1e-6):
            failures.append(
                f"disturbance_support: probabilities must be >= 0 and sum to 1, got sum {total:.6g} "
                f"and least {float(probabilities.min()):.6g}"
            )
        if deterministic != (len(probabilities) == 1):
            failures.append(f"is_deterministic: {deterministic}, but the support has {len(probabilities)} values")
        uniform = torch.rand((samples, *p.disturbance_shape), generator=torch.Generator().manual_seed(seed + 3))
        w = p.disturbance_from_uniform(uniform)
        index = {tuple(row): i for i, row in enumerate(values.reshape(len(values), -1).tolist())}
        found = [index.get(tuple(row)) for row in w.reshape(samples, -1).to(values.dtype).tolist()]
        if None in found:
            failures.append(
                f"disturbance_support: disturbance_from_uniform gave {w[found.index(None)].tolist()}, "
                f"which is not among the support's values"
            )
            return
        if len(probabilities) <= 64:
            frequency = torch.bincount(torch.tensor(found), minlength=len(values)).double() / samples
            tolerance = 4 * (probabilities.double() * (1 - probabilities.double()) / samples).sqrt() + 1e-9
            off = (frequency - probabilities.double()).abs() > tolerance
            if off.any():
                i = int(off.nonzero()[0])
                failures.append(
                    f"disturbance_support: value {values[i].tolist()} has probability "
                    f"{float(probabilities[i]):.4g}, but disturbance_from_uniform gives it "
                    f"{float(frequency[i]):.4g} of {samples} times"
                )
