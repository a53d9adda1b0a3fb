"""Value and policy networks of approximate multiagent policy iteration (Section IV-D, Fig. 7).

- `ValueNetwork`: the cost-to-go approximation J~ of the evaluation step, an MLP on
  `problem.features(x)`; `TerminalCost` turns it into the terminal cost of truncated rollout
  (Sections II-F, IV-F).
- `PolicyNetwork`: logits of the agents' components mu^1..mu^m. `sharing="separate"` keeps one
  MLP an agent; `sharing="shared"` one MLP whose input ends with a one-hot of the agent.
  `reformulated=True` is the input of the reformulated problem (Section IV-E, eqs. 20-22): agent
  l also sees one-hots of the controls u^1..u^{l-1} already chosen at this stage.
  `heuristic_input=True` appends one-hots of the problem's heuristic controls mu^0(x) to the
  features (`policy_features`): the network then learns where the rollout departs from the
  heuristic instead of relearning the heuristic itself (a nearest-fly argmin is hard for an MLP
  on coordinates). mu^0 is fixed, so mu^{k+1} depends on x alone, not on a chain of policies.
- `NetworkPolicy`: the policy `x -> long[*batch, m]` of a `PolicyNetwork`, the argmax of the
  logits with the invalid controls (`problem.control_mask`) removed. It serves as a base policy
  and as the signaling policy of autonomous rollout (Section V).
"""
from __future__ import annotations

import torch
from torch import nn

from marl_api.problems import validation


def mlp(inputs: int, hidden: list[int], outputs: int) -> nn.Sequential:
    """Linear layers of widths `hidden` with ReLU between them."""
    layers, width = [], inputs
    for h in hidden:
        layers += [nn.Linear(width, h), nn.ReLU()]
        width = h
    layers.append(nn.Linear(width, outputs))
    return nn.Sequential(*layers)


def masked(logits: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Logits with the controls outside U^l(x) set to -inf."""
    return logits.masked_fill(~mask, float("-inf"))


class ValueNetwork(nn.Module):
    """J~(x) from `features[B, F]`: `float[B]`."""

    def __init__(self, num_features: int, hidden: list[int]):
        super().__init__()
        self.body = mlp(num_features, hidden, 1)

    def forward(self, features: torch.Tensor) -> torch.Tensor:
        return self.body(features).squeeze(-1)


class TerminalCost:
    """`x -> J~(x)`, zero at terminal states (they are cost-free): the terminal cost of truncated
    rollout (Section II-F).

    The network runs once on each distinct state of the batch: a float32 layer's output for one row
    can change in its last bits with the rows beside it, and candidates whose trajectories end in the
    same state must get the same J~, or their tie (broken for the base control) would depend on how
    the states are batched or chunked (`marl_api.backends`)."""

    def __init__(self, problem, network: ValueNetwork):
        self.problem, self.network = problem, network

    def __call__(self, x: torch.Tensor) -> torch.Tensor:
        terminal = self.problem.is_terminal(x)
        flat = x.reshape(-1, *self.problem.state_shape)
        distinct, inverse = torch.unique(flat.flatten(1), dim=0, return_inverse=True)
        with torch.no_grad():
            value = self.network(self.problem.features(distinct.reshape(-1, *self.problem.state_shape)))[inverse]
        return torch.where(terminal, 0.0, value.reshape(terminal.shape))


def policy_features(problem, x: torch.Tensor, heuristic_input: bool) -> torch.Tensor:
    """`float[B, F (+ m q)]`: `problem.features(x)`, then one-hots of mu^0(x) if `heuristic_input`."""
    features = problem.features(x)
    if not heuristic_input:
        return features
    hint = nn.functional.one_hot(problem.base_policy()(x), problem.num_controls).to(features.dtype)
    return torch.cat([features, hint.flatten(-2)], dim=-1)


class PolicyNetwork(nn.Module):
    """Logits `[B, m, q]` of the m agents' controls from `features[B, F]` (`policy_features`)."""

    def __init__(self, num_features: int, num_agents: int, num_controls: int, hidden: list[int],
                 sharing: str = "separate", reformulated: bool = False, heuristic_input: bool = False):
        super().__init__()
        self.sharing = validation.choice("sharing", sharing, {"separate", "shared"})
        self.reformulated, self.heuristic_input = bool(reformulated), bool(heuristic_input)
        self.num_agents, self.num_controls = num_agents, num_controls
        inputs = num_features + (num_agents * num_controls if heuristic_input else 0)
        inputs += num_agents if sharing == "shared" else 0
        inputs += (num_agents - 1) * num_controls if reformulated else 0
        self.nets = nn.ModuleList(mlp(inputs, hidden, num_controls)
                                  for _ in range(1 if sharing == "shared" else num_agents))

    def agent_input(self, features: torch.Tensor, agent: int, previous: torch.Tensor | None) -> torch.Tensor:
        """Agent l's input: the features, [its one-hot,] [one-hots of u^1..u^{l-1}, zeros after]."""
        m, q = self.num_agents, self.num_controls
        parts = [features]
        if self.sharing == "shared":
            parts.append(nn.functional.one_hot(torch.tensor(agent), m).to(features.dtype).expand(features.shape[0], m))
        if self.reformulated:
            before = nn.functional.one_hot(previous[:, :agent], q).to(features.dtype).reshape(features.shape[0], -1)
            parts += [before, features.new_zeros(features.shape[0], (m - 1 - agent) * q)]
        return torch.cat(parts, dim=-1)

    def agent_logits(self, features: torch.Tensor, agent: int, previous: torch.Tensor | None = None) -> torch.Tensor:
        """`[B, q]`: agent l's logits (`previous[B, m]`: the stage's controls so far, reformulated only)."""
        net = self.nets[0 if self.sharing == "shared" else agent]
        return net(self.agent_input(features, agent, previous))

    def forward(self, features: torch.Tensor, previous: torch.Tensor | None = None) -> torch.Tensor:
        """All agents' logits; a reformulated network reads the prefix controls from `previous`."""
        return torch.stack([self.agent_logits(features, l, previous) for l in range(self.num_agents)], dim=1)


class NetworkPolicy:
    """mu(x) = argmax of the masked logits of `network` (first index on a tie), batched.

    On the reformulated input the agents choose in turn, agent l reading u^1..u^{l-1}."""

    def __init__(self, problem, network: PolicyNetwork):
        self.problem, self.network = problem, network

    def __call__(self, x: torch.Tensor) -> torch.Tensor:
        batch = x.shape[: x.dim() - len(self.problem.state_shape)]
        flat = x.reshape(-1, *self.problem.state_shape)
        u = torch.zeros(flat.shape[0], self.problem.num_agents, dtype=torch.long)
        return self.complete(flat, u, 0).reshape(*batch, -1)

    def complete(self, x: torch.Tensor, u: torch.Tensor, start: int) -> torch.Tensor:
        """`u[B, m]` with the components of agents `start..m-1` chosen by the policy, agents before
        `start` keeping theirs (what the reformulated problem's agents see, Section IV-E)."""
        u = u.clone()
        with torch.no_grad():
            features = policy_features(self.problem, x, self.network.heuristic_input)
            mask = self.problem.control_mask(x)
            if not self.network.reformulated:
                u[:, start:] = masked(self.network(features), mask)[:, start:].argmax(-1)
                return u
            for agent in range(start, self.problem.num_agents):
                u[:, agent] = masked(self.network.agent_logits(features, agent, u), mask[:, agent]).argmax(-1)
        return u

    def __repr__(self) -> str:
        net = self.network
        return f"NetworkPolicy(sharing={net.sharing!r}, reformulated={net.reformulated}, heuristic_input={net.heuristic_input})"
