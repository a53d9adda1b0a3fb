"""Value and policy networks of approximate multiagent policy iteration (Section IV-D, Fig. 7).

- `ValueNetwork`: the cost-to-go approximation J~ of the evaluation step, an MLP on
  `problem.features(x)`; `TerminalCost` turns it into the terminal cost of truncated rollout
  (Sections II-F, IV-F).
- `PolicyNetwork`: logits of the agents' components mu^1..mu^m, agent l's from its own input
  (`policy_features`): by default `problem.agent_features(x)`, agent l's egocentric view
  (`view="agent"`), the whole state's `problem.features(x)` (`view="state"`), or the library's
  egocentric, permutation-invariant view of `problem.entities(x)` (`view="entities"`, read by a
  deep-sets encoder before the MLP: `marl_api.policies.entities`).
  `sharing="separate"` keeps one MLP an agent (run together as batched matrix products,
  `AgentMLPs`); `sharing="shared"` one MLP whose input ends with a one-hot of the agent.
  `reformulated=True` is the input of the reformulated problem (Section IV-E, eqs. 20-22): agent
  l also sees one-hots of the controls u^1..u^{l-1} already chosen at this stage.
  `heuristic_input=True` appends one-hots of the problem's heuristic controls mu^0(x), so that
  the network learns where the rollout departs from the heuristic; mu^0 is fixed, so mu^{k+1}
  still depends on x alone. Such a network may also defer to the heuristic (`confidence`): where
  an agent's most probable control has a probability below it, that agent plays mu^0's control
  (`defer`), so that mu^{k+1} departs from the heuristic only where its network is sure.
- `NetworkPolicy`: the policy `x -> long[*batch, m]` of a `PolicyNetwork`, the argmax of the
  logits with the invalid controls (`problem.control_mask`) removed. It serves as a base policy
  and as the signaling policy of autonomous rollout (Section V).
"""

from __future__ import annotations

import math

import torch
from torch import nn

from marl_api import validation
from marl_api.policies.entities import EntityEncoder, entity_inputs

BLOCK = 2048  # states a network policy evaluates at once on the CPU (its activations stay in cache)
GPU_BLOCK = 1 << 16  # on a GPU: a batch that fills it, with activations of a few hundred MB at most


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
    """J~(x) = `offset + scale * body(features)` from `features[B, F]`: `float[B]`.

    `offset` and `scale` put the MLP's output in units of the problem's own costs-to-go: the
    trainer sets them once, to the mean and standard deviation of the first evaluation's targets
    (`calibrate`), so that the MLP fits targets of mean 0 and spread 1 whether a problem's costs
    are tenths or hundreds. A network saved before they existed reads as offset 0, scale 1."""

    def __init__(self, num_features: int, hidden: list[int]):
        super().__init__()
        self.body = mlp(num_features, hidden, 1)
        self.register_buffer("offset", torch.zeros(()))
        self.register_buffer("scale", torch.ones(()))

    def forward(self, features: torch.Tensor) -> torch.Tensor:
        return self.offset + self.scale * self.body(features).squeeze(-1)

    def calibrate(self, targets: torch.Tensor) -> None:
        """Offset and scale from the targets' mean and standard deviation (1 where they are all equal)."""
        spread = float(targets.std()) if len(targets) > 1 else 0.0
        self.offset.fill_(float(targets.mean()))
        self.scale.fill_(spread if spread > 0 and math.isfinite(spread) else 1.0)

    def _load_from_state_dict(self, state_dict, prefix, *args, **kwargs):
        for name, default in (("offset", 0.0), ("scale", 1.0)):
            state_dict.setdefault(prefix + name, torch.tensor(default))
        super()._load_from_state_dict(state_dict, prefix, *args, **kwargs)


class TerminalCost:
    """`x -> J~(x)`, zero at terminal states (they are cost-free): the terminal cost of truncated
    rollout (Section II-F).

    A float32 layer's output for one row can change in its last bits with the rows beside it, and
    J~ must not depend on how the states are batched or chunked (`marl_api.backends`): candidates
    whose trajectories end in the same state must get the same J~, or their tie (broken for the
    base control) would depend on the batching, and the Q-factors the trainer distils
    (`policy.loss`) must be the same numbers on every backend. So the network runs in float64 and
    its result is rounded to float32: the few-ulp differences of float64 vanish in the rounding
    (but for a result within 2^-29 of a float32 rounding boundary)."""

    def __init__(self, problem, network: ValueNetwork):
        self.problem, self.network = problem, network

    def __call__(self, x: torch.Tensor) -> torch.Tensor:
        terminal = self.problem.is_terminal(x)
        with torch.no_grad():
            h = self.problem.features(x.reshape(-1, *self.problem.state_shape)).double()
            for layer in self.network.body:
                h = (
                    nn.functional.linear(h, layer.weight.double(), layer.bias.double())
                    if isinstance(layer, nn.Linear)
                    else layer(h)
                )
            value = (self.network.offset.double() + self.network.scale.double() * h.squeeze(-1)).float()
        return torch.where(terminal, 0.0, value.reshape(terminal.shape))


def policy_features(
    problem, x: torch.Tensor, view: str = "agent", heuristic_input: bool = False, nearest: int | None = None
) -> torch.Tensor:
    """`float[B, m, F]`: each agent's policy input (`PolicyNetwork.inputs` holds a network's
    keywords). `view="agent"`: `problem.agent_features(x)`, agent l's own view; `"state"`:
    `problem.features(x)` for every agent; `"entities"`: agent l's egocentric rows of
    `problem.entities(x)`, all of them or its own and the `nearest` nearest ones, flattened
    (`marl_api.policies.entities`). With `heuristic_input`, one-hots of every agent's mu^0(x)
    follow."""
    if view == "entities":
        features = entity_inputs(problem, x, nearest)
    else:
        features = (
            problem.agent_features(x)
            if view == "agent"
            else problem.features(x)
            .unsqueeze(-2)
            .expand(*x.shape[: x.dim() - len(problem.state_shape)], problem.num_agents, -1)
        )
    if not heuristic_input:
        return features
    hint = nn.functional.one_hot(problem.base_policy()(x), problem.num_controls).to(features.dtype).flatten(-2)
    return beside(features, hint)


def beside(features: torch.Tensor, hint: torch.Tensor) -> torch.Tensor:
    """`[*batch, m, F + H]`: each agent's `features[*batch, m, F]` followed by `hint[*batch, H]`. An
    agent view laid out `[m, F, B]` in memory (the batch last, as `SpidersAndFlies.agent_features`
    makes it, which the MLPs' matrix products read without a copy) keeps that layout: a
    concatenation along the last dimension would gather it element by element, twice as slow as
    the view itself on 65,536 states."""
    if features.dim() != 3 or features.stride(0) != 1 or features.shape[0] == 1:
        return torch.cat([features, hint.unsqueeze(-2).expand(*features.shape[:-1], hint.shape[-1])], dim=-1)
    B, m, F = features.shape
    out = torch.empty(m, F + hint.shape[-1], B, dtype=features.dtype, device=features.device).permute(2, 0, 1)
    out[..., :F] = features
    out[..., F:] = hint.unsqueeze(-2)
    return out


class AgentMLPs(nn.Module):
    """m MLPs of the same widths, one an agent, run as one batched matrix product a layer:
    `inputs[B, m, F] -> [B, m, out]` (agent l's row through agent l's MLP). Each layer starts as
    `nn.Linear` does (uniform in +-1/sqrt(fan_in))."""

    def __init__(self, count: int, inputs: int, hidden: list[int], outputs: int):
        super().__init__()
        widths = [inputs, *hidden, outputs]
        self.weights = nn.ParameterList(nn.Parameter(torch.empty(count, a, b)) for a, b in zip(widths, widths[1:]))
        self.biases = nn.ParameterList(nn.Parameter(torch.empty(count, 1, b)) for b in widths[1:])
        for weight, bias in zip(self.weights, self.biases):
            bound = weight.shape[1] ** -0.5
            nn.init.uniform_(weight, -bound, bound)
            nn.init.uniform_(bias, -bound, bound)

    def forward(self, inputs: torch.Tensor) -> torch.Tensor:
        """The output layer runs as `[m, out, B] = W^T h^T`: with few outputs (q controls), `h W` is a
        product whose narrow result runs at a fifth of the speed of its transpose (BENCHMARKS.md,
        `network`), and the logits come out in the `[out, B]` order the argmax reads."""
        h = inputs.transpose(0, 1)  # [m, B, F]
        for weight, bias in zip(self.weights[:-1], self.biases[:-1]):
            h = torch.baddbmm(bias, h, weight).relu_()
        weight, bias = self.weights[-1], self.biases[-1]
        return torch.baddbmm(bias.transpose(1, 2), weight.transpose(1, 2), h.transpose(1, 2)).permute(2, 0, 1)

    def one(self, inputs: torch.Tensor, agent: int) -> torch.Tensor:
        """`[B, out]`: agent l's MLP alone on `inputs[B, F]` (equal to `forward`'s row up to rounding).
        Its output layer stays `h W`: one transposed product `W^T h^T` rounds differently with the
        number of torch threads, which would make an exported agent's logits depend on them."""
        h = inputs
        for i, (weight, bias) in enumerate(zip(self.weights, self.biases)):
            h = torch.addmm(bias[agent], h, weight[agent])
            if i < len(self.weights) - 1:
                h = h.relu_()
        return h


class PolicyNetwork(nn.Module):
    """Logits `[B, m, q]` of the m agents' controls from their inputs `features[B, m, F]`
    (`policy_features`).

    With `view="entities"`, `features` begins with agent l's `n` entity rows of `entity_width`
    numbers (`num_features = n * entity_width`; all the problem's entities, or its own row and
    the `nearest` nearest ones): the first hidden width is the per-entity MLP's (two layers), the
    others are the MLP after the pooling (`EntityEncoder`)."""

    def __init__(
        self,
        num_features: int,
        num_agents: int,
        num_controls: int,
        hidden: list[int],
        sharing: str = "separate",
        reformulated: bool = False,
        view: str = "agent",
        heuristic_input: bool = False,
        entity_width: int | None = None,
        nearest: int | None = None,
    ):
        super().__init__()
        self.sharing = validation.choice("sharing", sharing, {"separate", "shared"})
        self.view = validation.choice("view", view, {"agent", "state", "entities"})
        self.reformulated, self.heuristic_input = bool(reformulated), bool(heuristic_input)
        self.nearest = None if nearest is None or view != "entities" else validation.positive_int("nearest", nearest)
        self.num_agents, self.num_controls = num_agents, num_controls
        count = 1 if sharing == "shared" else num_agents
        self.encoder = None
        if view == "entities":
            if not entity_width or num_features % entity_width:
                raise ValueError(
                    f"view='entities' needs the width of an entity's row dividing num_features={num_features}, "
                    f"got entity_width={entity_width!r}"
                )
            phi = AgentMLPs(count, entity_width, hidden[:1], hidden[0])
            self.encoder = EntityEncoder(phi, num_features // entity_width, entity_width, sharing == "shared")
            num_features, hidden = self.encoder.outputs, hidden[1:]
        inputs = num_features + (num_agents * num_controls if heuristic_input else 0)
        inputs += num_agents if sharing == "shared" else 0
        inputs += (num_agents - 1) * num_controls if reformulated else 0
        self.nets = AgentMLPs(count, inputs, hidden, num_controls)
        # [agent l, slot j * q + c]: whether agent l's input holds u^j (j < l), reformulated only
        prefix = torch.arange(num_agents).unsqueeze(1) > torch.arange(num_agents - 1).repeat_interleave(num_controls)
        self.register_buffer("prefix", prefix.to(torch.float32), persistent=False)
        self.register_buffer("confidence", torch.zeros(()))  # 0: never defer to the heuristic

    def defer_below(self, confidence: float) -> None:
        """Defer to the heuristic where an agent's most probable control has a probability below
        `confidence` (0: never); the heuristic's controls are read from the input's one-hots."""
        if confidence and not self.heuristic_input:
            raise ValueError(
                f"a network without heuristic_input cannot defer to the heuristic, got confidence={confidence!r}"
            )
        if not 0.0 <= confidence <= 1.0:
            raise ValueError(f"confidence must lie in [0, 1], got {confidence!r}")
        self.confidence.fill_(confidence)

    def hints(self, features: torch.Tensor) -> torch.Tensor:
        """`long[*batch, m]`: the heuristic's controls mu^0(x), from the one-hots that end any agent's
        input row `features[*batch, F]` (`heuristic_input`)."""
        m, q = self.num_agents, self.num_controls
        return features[..., features.shape[-1] - m * q :].reshape(*features.shape[:-1], m, q).argmax(-1)

    def deferred(self, logits: torch.Tensor, features: torch.Tensor, agents=slice(None), dim: int = -1) -> torch.Tensor:
        """Masked `logits` of `agents` (an index or a slice of them; controls along `dim`) with the
        heuristic's control made the argmax where this network defers to it (`defer`); `features`
        is any agent's input rows `[B, F]`."""
        if not self.heuristic_input:  # such a network never defers
            return logits
        return defer(logits, self.hints(features)[:, agents], self.confidence, dim)

    def _load_from_state_dict(self, state_dict, prefix, *args, **kwargs):
        state_dict.setdefault(prefix + "confidence", torch.zeros(()))  # a network from before deferral
        super()._load_from_state_dict(state_dict, prefix, *args, **kwargs)

    @property
    def inputs(self) -> dict:
        """The keywords of `policy_features` that make this network's input."""
        return {"view": self.view, "heuristic_input": self.heuristic_input, "nearest": self.nearest}

    def extra_inputs(self, batch: int, agents: torch.Tensor, previous: torch.Tensor | None) -> list[torch.Tensor]:
        """The agents' one-hots (shared) and prefix one-hots (reformulated): `[B, len(agents), *]` each."""
        m, q = self.num_agents, self.num_controls
        parts = []
        if self.sharing == "shared":
            parts.append(nn.functional.one_hot(agents, m).to(torch.float32).expand(batch, -1, -1))
        if self.reformulated:
            before = nn.functional.one_hot(previous[:, : m - 1], q).to(torch.float32).flatten(1)
            parts.append(before.unsqueeze(1) * self.prefix[agents])
        return parts

    def forward(self, features: torch.Tensor, previous: torch.Tensor | None = None) -> torch.Tensor:
        """All agents' logits; a reformulated network reads the prefix controls from `previous[B, m]`
        (agent l its components before l)."""
        agents = torch.arange(self.num_agents, device=features.device)
        if self.encoder is not None:
            features = self.encoder(features)
        extra = self.extra_inputs(features.shape[0], agents, previous)
        inputs = torch.cat([features, *extra], dim=-1) if extra else features
        if self.sharing == "shared":
            return self.nets(inputs.reshape(-1, 1, inputs.shape[-1])).reshape(*inputs.shape[:2], -1)
        return self.nets(inputs)

    def agent_logits(self, features: torch.Tensor, agent: int, previous: torch.Tensor | None = None) -> torch.Tensor:
        """`[B, q]`: agent l's logits from its own input `features[B, F]` (`previous[B, m]`: the
        stage's controls so far, reformulated only)."""
        if self.encoder is not None:
            features = self.encoder.one(features, agent)
        extra = self.extra_inputs(features.shape[0], torch.tensor([agent], device=features.device), previous)
        inputs = torch.cat([features, *(part[:, 0] for part in extra)], dim=-1)
        return self.nets.one(inputs, 0 if self.sharing == "shared" else agent)


def defer(logits: torch.Tensor, hint: torch.Tensor, confidence: torch.Tensor, dim: int = -1) -> torch.Tensor:
    """Masked `logits` (controls along `dim`) whose argmax is `hint` (the heuristic's control, of
    the logits' shape without `dim`) wherever the most probable control's softmax probability is
    below `confidence`, and the logits' own argmax elsewhere."""
    unsure = torch.softmax(logits, dim).amax(dim, keepdim=True) < confidence
    controls = torch.arange(logits.shape[dim], device=logits.device).view(
        -1, *[1] * (logits.dim() - 1 - dim % logits.dim())
    )
    at_hint = controls == hint.unsqueeze(dim)
    return torch.where(unsure, torch.where(at_hint, 0.0, float("-inf")), logits)


def first_argmax(values: torch.Tensor) -> torch.Tensor:
    """`long[*]`: the index along the first dimension of `values[q, *]` of the largest entry, the
    first on a tie (as `argmax`), by q - 1 element-wise comparisons: on a short dimension they
    are several times faster than a reduction."""
    best, index = values[0], torch.zeros(values.shape[1:], dtype=torch.long, device=values.device)
    for c in range(1, len(values)):
        better = values[c] > best
        best = torch.where(better, values[c], best)
        index.masked_fill_(better, c)
    return index


class NetworkPolicy:
    """mu(x) = argmax of the masked logits of `network` (first index on a tie), batched.

    On the reformulated input the agents choose in turn, agent l reading u^1..u^{l-1}."""

    def __init__(self, problem, network: PolicyNetwork):
        self.problem, self.network = problem, network

    def __call__(self, x: torch.Tensor, generator: torch.Generator | None = None) -> torch.Tensor:
        batch = x.shape[: x.dim() - len(self.problem.state_shape)]
        flat = x.reshape(-1, *self.problem.state_shape)
        u = torch.zeros(flat.shape[0], self.problem.num_agents, dtype=torch.long, device=x.device)
        return self.complete(flat, u, 0).reshape(*batch, -1)

    def complete(self, x: torch.Tensor, u: torch.Tensor, start: int) -> torch.Tensor:
        """`u[B, m]` with the components of agents `start..m-1` chosen by the policy, agents before
        `start` keeping theirs (what the reformulated problem's agents see, Section IV-E). The
        inputs are computed for the whole batch (their many small operations pay off on long
        rows); the networks run on blocks of `BLOCK` states, whose activations stay in the
        processor's cache (three times faster than one large batch on 65,536 states); on a GPU
        on blocks of `GPU_BLOCK`."""
        u = u.clone()
        block = BLOCK if x.device.type == "cpu" else GPU_BLOCK
        with torch.inference_mode():
            features = policy_features(self.problem, x, **self.network.inputs)
            mask = self.problem.control_mask(x)
            if self.network.reformulated:
                for a in range(0, len(x), block):
                    self._complete_in_turn(features[a : a + block], mask[a : a + block], u[a : a + block], start)
                return u
            logits = torch.empty(self.problem.num_controls, len(x), self.problem.num_agents - start, device=x.device)
            for a in range(0, len(x), block):
                logits[:, a : a + block] = self.network(features[a : a + block])[:, start:].permute(2, 0, 1)
            if not bool(mask.all()):
                logits.masked_fill_(~mask[:, start:].permute(2, 0, 1), float("-inf"))
            if float(self.network.confidence) > 0:
                logits = self.network.deferred(logits, features[:, 0], slice(start, None), dim=0)
            u[:, start:] = first_argmax(logits)
        return u

    def _complete_in_turn(self, features: torch.Tensor, mask: torch.Tensor, u: torch.Tensor, start: int) -> None:
        for agent in range(start, self.problem.num_agents):
            logits = masked(self.network.agent_logits(features[:, agent], agent, u), mask[:, agent])
            if float(self.network.confidence) > 0:
                logits = self.network.deferred(logits, features[:, agent], agent)
            u[:, agent] = logits.argmax(-1)

    def __repr__(self) -> str:
        net = self.network
        return (
            f"NetworkPolicy(sharing={net.sharing!r}, reformulated={net.reformulated}, view={net.view!r}, "
            f"nearest={net.nearest!r}, "
            f"heuristic_input={net.heuristic_input}, confidence={float(net.confidence)!r})"
        )
