"""The state bridge between a live PettingZoo `pursuit_v5` environment and the `Pursuit` model.

PettingZoo 1.28 renamed `sisl/pursuit-v5` to `sisl/pursuit-v6`, whose step, generator use and
default map are the same (it adds `center_box_size`, another way to build the obstacle map, which
the bridge sets itself): `ENV_ID` is whichever of the two the installed PettingZoo registers.

`make_env` builds the environment a `Pursuit` describes; `read_state` reads a live environment into
the model's state tensor, `write_state` puts a model state into it, and `evader_draws` gives the
disturbance with which the model's step reproduces the environment's next step exactly (see
`marl_api.problems.pursuit`). Everything lives in the inner simulator, `Pursuit` of
`pettingzoo/sisl/pursuit/pursuit_base.py`, that `pursuit_of` finds under the wrappers.

Copying: `copy.deepcopy` or pickling of the parallel (or AEC) environment goes through gymnasium's
`EzPickle`, which rebuilds the environment from its constructor arguments: the copy is a fresh,
freshly reset environment, not the one that was running. `copy.deepcopy(pursuit_of(env))` copies the
inner simulator with its positions, frame count and random generator.
"""

from __future__ import annotations

import copy

import numpy as np
import pettingzoo
import torch
from pettingzoo.env_registry.registration import parallel_registry
from pettingzoo.sisl.pursuit.pursuit_base import Pursuit as PettingZooPursuit
from pettingzoo.sisl.pursuit.utils.agent_layer import AgentLayer
from pettingzoo.sisl.pursuit.utils.discrete_agent import DiscreteAgent

from marl_api.problems.pursuit import Pursuit

ENV_ID = next((name for name in ("sisl/pursuit-v6", "sisl/pursuit-v5") if name in parallel_registry), None)
if ENV_ID is None:
    raise ImportError(
        f"PettingZoo {pettingzoo.__version__} registers neither sisl/pursuit-v5 nor sisl/pursuit-v6; "
        f"install a supported one: pip install '.[pettingzoo]' (PettingZoo 1.27 or 1.28)"
    )
CONSTRUCTOR_ARGUMENTS = (
    "x_size",
    "y_size",
    "n_evaders",
    "n_pursuers",
    "n_catch",
    "surround",
    "freeze_evaders",
    "tag_reward",
    "catch_reward",
    "urgency_reward",
    "max_cycles",
    "constraint_window",
)


def pursuit_of(env) -> PettingZooPursuit:
    """The inner simulator of a parallel or AEC `pursuit_v5` environment (or the simulator itself)."""
    if isinstance(env, PettingZooPursuit):
        return env
    inner = getattr(getattr(env, "unwrapped", None), "env", None)
    if not isinstance(inner, PettingZooPursuit):
        raise TypeError(f"expected a pettingzoo.sisl.pursuit_v5 environment, got {env!r}")
    return inner


def obstacle_map(problem: Pursuit) -> np.ndarray:
    """PettingZoo's `map_matrix` of the problem: int32 `[x_size, y_size]`, -1 on an obstacle."""
    return np.where(problem.wall.numpy(), -1, 0).astype(np.int32)


def make_env(problem: Pursuit, seed: int | None = None, **env_kwargs):
    """A parallel `sisl/pursuit-v5` (`ENV_ID`, through `pettingzoo.make`) with the problem's
    parameters and obstacle map, reset with `seed`.

    `env_kwargs` pass other arguments that the model does not depend on (`obs_range`,
    `shared_reward`, `render_mode`). The map is PettingZoo's `map_matrix`, which its constructor
    does not take: it is set on the simulator before the reset that places the agents. PettingZoo's
    constructor already places agents once, on its default map, where a small `constraint_window`
    can leave too little room (it then searches forever): it is built with the whole grid as window
    and given the problem's window with the map.
    """
    arguments = {k: getattr(problem, k) for k in CONSTRUCTOR_ARGUMENTS}
    env = pettingzoo.make("parallel", ENV_ID, **{**arguments, "constraint_window": 1.0}, **env_kwargs)
    inner = pursuit_of(env)
    inner.map_matrix = obstacle_map(problem)
    inner.constraint_window = problem.constraint_window
    env.reset(seed=seed)
    return env


def check_matches(inner: PettingZooPursuit, problem: Pursuit) -> None:
    """A ValueError naming every parameter in which the simulator and the problem differ."""
    differ = [k for k in CONSTRUCTOR_ARGUMENTS if getattr(inner, k) != getattr(problem, k)]
    if not np.array_equal(inner.map_matrix == -1, problem.wall.numpy()):
        differ.append("obstacles")
    if differ:
        raise ValueError(f"the environment and {problem!r} differ in {differ}")


def read_state(env, problem: Pursuit) -> torch.Tensor:
    """The model state `int16[n + E + 1]` of a live environment: pursuer cells, evader cells in
    PettingZoo's original order (-1 for a caught one, `Pursuit.evaders_gone`), frame count."""
    inner = pursuit_of(env)
    check_matches(inner, problem)
    y = problem.y_size
    cells = [int(a.current_pos[0]) * y + int(a.current_pos[1]) for a in inner.pursuer_layer.allies]
    remaining = iter(inner.evader_layer.allies)
    for gone in inner.evaders_gone:
        a = None if gone else next(remaining)
        cells.append(-1 if a is None else int(a.current_pos[0]) * y + int(a.current_pos[1]))
    return torch.tensor(cells + [inner.frames], dtype=problem.state_dtype)


def write_state(env, problem: Pursuit, x: torch.Tensor) -> None:
    """Put the model state `x` into a live environment (one between `reset` and the end of its
    episode): positions, which evaders are gone, frame count. The random generator is kept."""
    inner = pursuit_of(env)
    check_matches(inner, problem)
    if problem.is_terminal(x):
        raise ValueError("x is terminal: PettingZoo has no live episode in that state")
    if not env.unwrapped.agents:
        raise ValueError("the environment's episode is over: reset it before writing a state")
    pursuers, evaders = problem.positions(x)
    for agent, (px, py) in zip(inner.pursuer_layer.allies, pursuers.tolist()):
        agent.set_position(px, py)
    inner.evaders = []
    for ex, ey in evaders.tolist():
        if ex >= 0:
            agent = DiscreteAgent(
                inner.x_size, inner.y_size, inner.map_matrix, inner.np_random, obs_range=inner.obs_range
            )
            agent.set_position(ex, ey)
            inner.evaders.append(agent)
    inner.evader_layer = AgentLayer(inner.x_size, inner.y_size, inner.evaders)
    inner.evaders_gone = (evaders[:, 0] < 0).numpy()
    inner.model_state[1] = inner.pursuer_layer.get_state_matrix()
    inner.model_state[2] = inner.evader_layer.get_state_matrix()
    inner.frames = int(x[-1])


def evader_generator(env) -> np.random.Generator | None:
    """The generator the evaders' moves are drawn from (`RandomPolicy.rng`); None with frozen evaders."""
    return getattr(pursuit_of(env).evader_controller, "rng", None)


def evader_draws(env, problem: Pursuit) -> torch.Tensor:
    """`long[E]`: the next E draws `integers(5)` of the environment's evader generator, from a copy
    (the environment is untouched). As the model's disturbance they reproduce the next step."""
    rng = evader_generator(env)
    if rng is None:
        return torch.zeros(problem.n_evaders, dtype=torch.long)
    n_actions = pursuit_of(env).evader_controller.n_actions
    return torch.from_numpy(copy.deepcopy(rng).integers(n_actions, size=problem.n_evaders)).long()
