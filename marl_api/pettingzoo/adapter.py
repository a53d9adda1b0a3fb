"""A `Problem` over any PettingZoo `ParallelEnv` whose state the user can save and restore: slow
but general, for environments without a batched model.

The user gives three functions: `save(env) -> Tensor`, the environment's full state as a 1-D
tensor of a fixed shape and dtype; `restore(env, state, seed)`, which puts the environment into
`state` and seeds every random draw of its next `step` with `seed`; and the base policy on the
adapter's states. The adapter's state is `save(env)` followed by a done flag (1 once PettingZoo
terminated or truncated the episode; terminal states are absorbing and cost-free). Its disturbance
is that seed, drawn by the Q-factor engine like any disturbance, so candidates share it (common
random numbers) and Monte Carlo samples differ. `step` plays the batch one state at a time in the
one environment it was given: restore, `env.step` with the controls of `env.agents` (control j is
that of `env.possible_agents[j]`), save. The stage cost is minus the mean over agents of the
rewards `step` returns (the shared reward of a cooperative environment). Controls: every agent
needs the same `Discrete(q)` action space; all q are allowed everywhere.

Example, PettingZoo's pursuit through the state bridge (the batched `Pursuit` model does the same
thousands of times faster; this shows what an environment needs):

    from marl_api.pettingzoo import bridge
    from marl_api.pettingzoo.adapter import ParallelEnvProblem
    from marl_api.problems import Pursuit
    from marl_api.rollout import MultiagentRollout

    model = Pursuit(x_size=8, y_size=8, n_evaders=4, n_pursuers=4)

    def save(env):
        return bridge.read_state(env, model)

    def restore(env, state, seed):
        if not env.agents:         # the scratch environment's last episode ended
            env.reset()
        bridge.write_state(env, model, state)
        bridge.pursuit_of(env)._seed(seed)  # PettingZoo's own reseeding, as in reset(seed)

    base = model.base_policy()
    problem = ParallelEnvProblem(bridge.make_env(model), save, restore, lambda x: base(x[..., :-1]))
    controller = MultiagentRollout(problem, problem.base_policy(), samples=2, truncation=3)
"""

from __future__ import annotations

from typing import Callable

import torch

from marl_api import validation
from marl_api.problems.base import Problem

SEED_LEVELS = 1 << 24  # the disturbance, a seed, from one float32 uniform's 24 bits


class ParallelEnvProblem(Problem):
    """`env` (a `ParallelEnv`) is the adapter's own scratch environment, reset and restored at will;
    `base_policy` maps the adapter's states to `long[*batch, m]`; `features` (optional) maps them
    to the network input."""

    discount = 1.0
    disturbance_shape = ()

    def __init__(self, env, save: Callable, restore: Callable, base_policy: Callable, features: Callable | None = None):
        for name, f in (("save", save), ("restore", restore), ("base_policy", base_policy)):
            if not callable(f):
                raise TypeError(f"{name} must be callable, got {f!r}")
        self.env, self.save, self.restore, self.policy, self.feature_map = env, save, restore, base_policy, features
        self.agents = list(env.possible_agents)
        spaces = [env.action_space(a) for a in self.agents]
        sizes = {getattr(s, "n", None) for s in spaces}
        if len(sizes) != 1 or None in sizes:
            raise ValueError(f"every agent needs the same Discrete(q) action space, got {spaces}")
        self.num_agents, self.num_controls = len(self.agents), int(sizes.pop())
        env.reset(seed=0)
        saved = self._saved()
        self.state_dtype = saved.dtype
        self.state_shape = (len(saved) + 1,)

    def _saved(self) -> torch.Tensor:
        saved = self.save(self.env)
        if not isinstance(saved, torch.Tensor) or saved.dim() != 1:
            raise ValueError(f"save(env) must return a 1-D tensor, got {saved!r}")
        shape_known = hasattr(self, "state_shape")
        if shape_known and (saved.shape[0] + 1, saved.dtype) != (self.state_shape[0], self.state_dtype):
            raise ValueError(
                f"save(env) must always return shape ({self.state_shape[0] - 1},) and dtype "
                f"{self.state_dtype}, got {tuple(saved.shape)} and {saved.dtype}"
            )
        return saved

    def _with_flag(self, done: bool) -> torch.Tensor:
        return torch.cat([self._saved(), torch.tensor([int(done)], dtype=self.state_dtype)])

    def initial_states(self, n: int, generator: torch.Generator | None = None) -> torch.Tensor:
        """`n` resets of the environment, with PettingZoo seeds drawn from `generator`."""
        states = []
        for seed in torch.randint(1 << 31, (validation.positive_int("n", n),), generator=generator).tolist():
            self.env.reset(seed=seed)
            states.append(self._with_flag(False))
        return torch.stack(states)

    def control_mask(self, x: torch.Tensor) -> torch.Tensor:
        return torch.ones(*x.shape[:-1], self.num_agents, self.num_controls, dtype=torch.bool)

    def disturbance_from_uniform(self, uniform: torch.Tensor) -> torch.Tensor:
        return (uniform * SEED_LEVELS).long().clamp_(max=SEED_LEVELS - 1)

    def is_terminal(self, x: torch.Tensor) -> torch.Tensor:
        return x[..., -1] != 0

    def step(self, x: torch.Tensor, u: torch.Tensor, w: torch.Tensor):
        batch = x.shape[:-1]
        x, u, w = x.reshape(-1, x.shape[-1]), u.reshape(-1, self.num_agents), w.reshape(-1)
        states, costs = [], []
        for state, controls, seed in zip(x, u.tolist(), w.tolist()):
            if state[-1] != 0:
                states.append(state)
                costs.append(0.0)
                continue
            self.restore(self.env, state[:-1], seed)
            actions = dict(zip(self.agents, controls))
            _, rewards, terminations, truncations, _ = self.env.step({a: actions[a] for a in self.env.agents})
            done = not self.env.agents or any(terminations.values()) or any(truncations.values())
            states.append(self._with_flag(done))
            costs.append(-sum(rewards.values()) / max(len(rewards), 1))
        return (torch.stack(states).reshape(*batch, -1), torch.tensor(costs, dtype=torch.float64).reshape(batch))

    def features(self, x: torch.Tensor) -> torch.Tensor:
        """`features(x)` when given, else the saved state as floats."""
        return self.feature_map(x) if self.feature_map is not None else x[..., :-1].to(torch.float32)

    def base_policy(self):
        return self.policy

    def config(self) -> dict:
        """A description (the adapter wraps functions, so no config rebuilds it)."""
        return {
            "name": "pettingzoo_adapter",
            "env": self.env.metadata.get("name"),
            "agents": self.agents,
            "num_controls": self.num_controls,
        }

    def __repr__(self) -> str:
        return f"ParallelEnvProblem({self.env.metadata.get('name')!r}, agents={self.num_agents}, q={self.num_controls})"
