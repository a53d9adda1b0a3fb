"""The `Problem` contract: a batched dynamic system x' = f(x, u, w).

A problem holds no randomness of its own: the disturbance `w` is an argument of `step`, drawn by
the caller from uniform numbers (`disturbance_from_uniform`). This is what lets the Q-factor engine
use common random numbers across candidate controls, reproduce any stream from a seed, and
compute exact expectations over a finite support (`disturbance_support`).
"""

from __future__ import annotations

import abc
import copy
import functools

import torch

from marl_api import devices
from marl_api.policies.entities import Entities


class Problem(abc.ABC):
    """A cooperative m-agent problem with shared state, shared cost and discount alpha.

    A user's problem subclasses `Problem` and implements the abstract methods. States are tensors
    `state_dtype[*batch, *state_shape]` (integer states for exact DP, which holds each state
    once); a joint control is `long[*batch, m]` with component l in
    `U^l(x) = {u : control_mask(x)[..., l, u]}`, never empty at a non-terminal state; a
    disturbance is `[*batch, *disturbance_shape]`. `step` returns next states of the same shape
    and `state_dtype` and finite floating costs `[*batch]`, draws no randomness of its own (all of
    it is in `w`) and treats each state on its own, whatever the batch. Terminal states are
    absorbing and cost-free. A finite `disturbance_support()` lists every value
    `disturbance_from_uniform` can give, with probabilities that sum to 1. `config()` returns the
    constructor arguments as a dict. `marl_api.check_problem(problem)` checks all of this.
    """

    num_agents: int
    num_controls: int
    discount: float
    state_shape: tuple[int, ...]
    state_dtype: torch.dtype = torch.long
    disturbance_shape: tuple[int, ...] = ()
    device: torch.device = torch.device("cpu")

    @abc.abstractmethod
    def initial_states(self, n: int, generator: torch.Generator | None = None) -> torch.Tensor:
        """`n` states drawn from the problem's initial distribution with `generator` (a CPU
        generator). The library calls it on the CPU problem, through `sample_initial`."""

    def sample_initial(self, n: int, generator: torch.Generator | None = None) -> torch.Tensor:
        """`initial_states(n, generator)` of this problem's CPU copy (`host`), computed on the CPU
        (whatever torch's default device) and moved to `self.device`: the same states on every
        device, from the same generator."""
        with torch.device("cpu"):
            states = self.host.initial_states(n, generator)
        return states.to(self.device)

    @property
    def host(self) -> "Problem":
        """The problem on the CPU: itself, or the problem that `to` moved."""
        return self.__dict__.get("_host", self)

    @abc.abstractmethod
    def control_mask(self, x: torch.Tensor) -> torch.Tensor:
        """`bool[*batch, m, q]`: which controls each agent may apply at x (the sets U^l(x))."""

    @abc.abstractmethod
    def disturbance_from_uniform(self, uniform: torch.Tensor) -> torch.Tensor:
        """Map uniforms in [0, 1) of shape `[*batch, *disturbance_shape]` to disturbances."""

    @abc.abstractmethod
    def step(self, x: torch.Tensor, u: torch.Tensor, w: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """`(f(x, u, w), g(x, u, w))`; deterministic given w; terminal x stays put at cost 0."""

    @abc.abstractmethod
    def is_terminal(self, x: torch.Tensor) -> torch.Tensor:
        """`bool[*batch]`."""

    @abc.abstractmethod
    def features(self, x: torch.Tensor) -> torch.Tensor:
        """`float[*batch, F]`: the input of value and policy networks."""

    def agent_features(self, x: torch.Tensor) -> torch.Tensor:
        """`float[*batch, m, F_a]`: agent l's own view of x, the input of its policy network (the
        signaling networks of Section V, one an agent). The default gives every agent
        `features(x)`; problems whose agents are alike override it with an egocentric view (the
        others' positions relative to the agent, targets sorted by distance), from which networks
        learn the rollout controls far better."""
        f = self.features(x)
        return f.unsqueeze(-2).expand(*f.shape[:-1], self.num_agents, f.shape[-1])

    @abc.abstractmethod
    def base_policy(self):
        """The problem's heuristic, a `Policy` mapping `x[*batch]` to `long[*batch, m]`."""

    @abc.abstractmethod
    def config(self) -> dict:
        """Constructor arguments that rebuild this problem (used in reports and checkpoints)."""

    def to(self, device) -> "Problem":
        """This problem on `device` (a `torch.device` or its name): itself when it is there
        already, else a copy whose tensor attributes (tables, buffers) are moved there. `step` and
        the other methods create their tensors on their input's device (`device=x.device`), so the
        states, controls and costs of a problem on a GPU stay there."""
        device = torch.device(device)
        if device == self.device:
            return self
        if device.type == "cpu":
            return self.host
        clone = copy.copy(self)
        clone.__dict__ = {key: devices.moved(value, device) for key, value in self.__dict__.items() if key != "_host"}
        clone.device = device
        clone._host = self.host
        return clone

    def __repr__(self) -> str:
        """The class and its config, `Couriers(size=5, couriers=2)`, so that an error shows which
        problem it is about."""
        try:
            args = ", ".join(f"{key}={value!r}" for key, value in self.config().items() if key != "name")
        except Exception:  # a config() that fails (check_problem reports it) leaves the plain form
            return object.__repr__(self)
        return f"{type(self).__name__}({args})"

    def disturbance_support(self) -> tuple[torch.Tensor, torch.Tensor] | None:
        """`(values[W, *disturbance_shape], probabilities[W])` when the support is finite, else None."""
        return None

    def sample_disturbance(
        self, batch_shape: tuple[int, ...], generator: torch.Generator | None = None
    ) -> torch.Tensor:
        """Disturbances for `batch_shape` independent stages, from uniforms drawn on the CPU (the
        same on every device)."""
        shape = tuple(batch_shape) + tuple(self.disturbance_shape)
        return self.disturbance_from_uniform(torch.rand(shape, generator=generator, device="cpu").to(self.device))

    def entities(self, x: torch.Tensor) -> Entities | None:
        """What the policy networks' generic egocentric view reads (`policy.view=entities`,
        `marl_api.policies.entities`): for states `x[*batch, *state_shape]`, the `Entities`
        `(positions float[*batch, n, d], features float[*batch, n, f], present bool[*batch, n])`
        of the problem's n entities, a fixed number: the m agents first (entity l is agent l),
        then the others (targets, packages, evaders, ...). None (the default): the problem
        describes no entities, and `policy.view=entities` is refused."""
        return None

    def scene(self, x: torch.Tensor):
        """The `marl_api.problems.scene.Scene` of the single state `x[*state_shape]`, what the
        trainer's episode GIF draws; None (the default) for a problem with no grid picture."""
        return None

    @functools.cached_property
    def is_deterministic(self) -> bool:
        """True when the disturbance support has one element: then one sample is exact. Computed
        once a problem (every Q-factor call reads it); problems with a large support override it
        so that the support is never built."""
        support = self.disturbance_support()
        return support is not None and support[1].numel() == 1

    @property
    def num_features(self) -> int:
        return self.features(self.sample_initial(1, torch.Generator().manual_seed(0))).shape[-1]

    @property
    def num_agent_features(self) -> int:
        return self.agent_features(self.sample_initial(1, torch.Generator().manual_seed(0))).shape[-1]
