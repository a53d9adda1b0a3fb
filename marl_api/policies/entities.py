"""A generic egocentric, permutation-invariant view for the policy networks (Section IV-D), built
from what a problem says of its entities (`Problem.entities`), so that no problem has to
hand-write a sorted egocentric `agent_features`.

- `Entities`: what `Problem.entities(x)` returns, the m agents first (entity l is agent l), then
  the others (targets, packages, evaders, ...), a fixed number n a problem.
- `entity_inputs(problem, x, nearest)`: the policy features of `policy.view=entities`,
  `float[*batch, m, k * width]`: agent l's row holds, for each entity e it reads, `(present_e,
  position_e - position_l, features_e, [e is l], [e is an agent])`, all zeros where e is absent.
  Flattened, so that agent l's input is still `features[:, l]` (what an exported agent reads).
  With `nearest=None` agent l reads all n entities in the problem's order (k = n); with
  `nearest=j` its own row then the j present entities nearest to it, nearest first (absent ones
  after them, as zeros; k = min(n, j + 1)), so that an agent's network costs the same in a scene
  of 8 entities or of 40, as an agent that sees only its neighbourhood. Entities at the same
  distance at the cut are taken by their index, the one place where their order matters.
- `EntityEncoder`: deep sets (Zaheer et al., 2017) over those rows: a per-entity MLP phi, then
  the agent's own embedding, the mean and the maximum of the present entities' embeddings. The
  result does not depend on the order of the rows (the pooling is symmetric; the agents keep
  their slots, as their indices matter), nor on an absent entity's values, nor, when the
  features hold no absolute positions, on where the whole scene lies (positions enter relative
  to the agent's). Mean and max rather than attention with the agent's embedding as query: on
  the default spiders and flies, one iteration each on the same seed, mu^1 with mean and max
  cost 0.19 stages less than with the hand-written view and 0.38 less than with one-head
  attention (10,000 paired episodes; docs/results.md), and the pooling is linear in n with no
  softmax over masked slots. An entity row costs a per-entity MLP pass: about ten times the
  hand-written view's network time on that problem. The agent's own embedding is the row whose
  `[e is l]` flag is set, wherever the view put it.
"""

from __future__ import annotations

from typing import NamedTuple

import torch
from torch import nn

from marl_api import validation
from marl_api.validation import ConfigError

# The columns of an entity's row besides its position and features: present, [e is l], [e is an agent].
FLAGS = 3
# An agent's input, as an export's metadata describes it.
ROW_LAYOUT = (
    "For each of the problem's n entities e (the m agents first), the row (present_e, position_e - "
    "position_l, features_e, [e is l], [e is an agent]), all zeros where e is absent, n rows one after another."
)
NEAREST_LAYOUT = (
    "Agent l's own row, then those of the {nearest} present entities nearest to agent l (Euclidean distance of "
    "the positions, the lower entity index first on a tie; absent entities after them), each row (present_e, "
    "position_e - position_l, features_e, [e is l], [e is an agent]), all zeros where e is absent."
)


class Entities(NamedTuple):
    """`positions float[*batch, n, d]` (scaled to about [-1, 1]: the networks read their
    differences), `features float[*batch, n, f]` (f may be 0), `present bool[*batch, n]` (false
    for a caught fly, a delivered package); entity l < m is agent l."""

    positions: torch.Tensor
    features: torch.Tensor
    present: torch.Tensor


def egocentric(entities: Entities, num_agents: int, nearest: int | None = None) -> torch.Tensor:
    """`float[*batch, m, k, FLAGS + d + f]`: for agent l and entity e, `(present_e, position_e -
    position_l, features_e, [e is l], [e is an agent])`; zeros where e is absent. All n entities
    in order (`nearest=None`), or agent l's own row and the `nearest` entities nearest to it
    (`nearest_order`), only whose rows are made."""
    if nearest is not None:
        validation.positive_int("nearest", nearest)
    device = entities[0].device if isinstance(entities[0], torch.Tensor) else None
    positions, features, present = (torch.as_tensor(t, device=device) for t in entities)
    positions, features = positions.to(torch.float32), features.to(torch.float32)
    m, n = num_agents, positions.shape[-2]
    relative = positions.unsqueeze(-3) - positions[..., :m, :].unsqueeze(-2)  # [*batch, m, n, d]
    rows = relative.shape[:-1]
    alive = present.to(torch.bool).unsqueeze(-2).expand(rows)
    features = features.unsqueeze(-3).expand(*rows, -1)
    entity = torch.arange(n, device=positions.device).expand(m, n)
    if nearest is not None and nearest + 1 < n:
        entity = nearest_order(relative, alive, nearest)  # [*batch, m, k]: which entity each row shows
        relative, features = (
            t.gather(-2, entity.unsqueeze(-1).expand(*entity.shape, t.shape[-1])) for t in (relative, features)
        )
        alive = alive.gather(-1, entity)
    agent = torch.arange(m, device=positions.device).unsqueeze(-1)
    flags = [(entity == agent).to(torch.float32), (entity < m).to(torch.float32)]  # e is l, e is an agent
    columns = [alive.to(torch.float32), *relative.unbind(-1), *features.unbind(-1), *flags]
    out = torch.stack(torch.broadcast_tensors(*columns), dim=-1)
    return out.masked_fill_(~alive.unsqueeze(-1), 0.0)


def nearest_order(relative: torch.Tensor, alive: torch.Tensor, nearest: int) -> torch.Tensor:
    """`long[*batch, m, nearest + 1]`: agent l's own index, then the present entities by their
    Euclidean distance to it (the lower index first on a tie: a stable sort), the absent ones
    last, from `relative[*batch, m, n, d]` and `alive[*batch, m, n]`. The order is that of the
    keys `n bits(distance) + e`, where the bits of a non-negative float32 read as an integer
    rise with it: distinct keys, so that the `nearest + 1` smallest, which `topk` finds at about
    half the cost of sorting all n, are the stable sort's first."""
    m, n = relative.shape[-3], relative.shape[-2]
    distance = relative.square().sum(-1).masked_fill_(~alive, float("inf"))
    entity = torch.arange(n, device=relative.device)
    keys = distance.view(torch.int32).to(torch.int64).mul_(n).add_(entity)
    keys.masked_fill_(torch.eye(m, n, dtype=torch.bool, device=relative.device), -1)
    return keys.topk(nearest + 1, dim=-1, largest=False, sorted=True).indices


def described(problem, x: torch.Tensor) -> Entities:
    """`problem.entities(x)`; a `ConfigError` naming the problem when it describes no entities."""
    entities = problem.entities(x)
    if entities is None or entities is NotImplemented:
        raise ConfigError(
            f"policy.view=entities needs a problem that describes its entities, and {problem!r} defines no "
            f"entities(x) (docs/contract.md); use policy.view=agent or state"
        )
    return Entities(*entities)


def entity_inputs(problem, x: torch.Tensor, nearest: int | None = None) -> torch.Tensor:
    """`float[*batch, m, k * width]`: every agent's egocentric entity rows (`egocentric`), flattened."""
    return egocentric(described(problem, x), problem.num_agents, nearest).flatten(-2)


def entity_layout(problem, nearest: int | None = None) -> tuple[int, int]:
    """`(k, width)`: the number of entity rows an agent reads (the problem's n, or `nearest + 1`
    when fewer) and the width of a row; a `ConfigError` when the problem describes no entities
    (`policy.view=entities` is refused before any work)."""
    positions, features, _ = described(problem, problem.sample_initial(1, torch.Generator().manual_seed(0)))
    n = positions.shape[-2] if nearest is None else min(positions.shape[-2], nearest + 1)
    return n, FLAGS + positions.shape[-1] + features.shape[-1]


class EntityEncoder(nn.Module):
    """Agent l's `[own embedding, mean, max]` of its entity rows, `3 E` numbers, then whatever
    follows the rows in its input (the heuristic's one-hots).

    `phi` is the per-entity MLP, an `AgentMLPs` of output width E: one an agent (`shared=False`,
    agent l's rows through agent l's phi) or one for all; its outputs pass a ReLU, so that the
    absent entities' embeddings, set to 0, never exceed a present one's in the max."""

    def __init__(self, phi: nn.Module, entities: int, width: int, shared: bool):
        super().__init__()
        self.phi, self.entities, self.width, self.shared = phi, entities, width, shared
        self.embedding = phi.biases[-1].shape[-1]
        self.outputs = 3 * self.embedding

    def forward(self, inputs: torch.Tensor) -> torch.Tensor:
        """`inputs[B, m, n * width + rest] -> [B, m, 3 E + rest]`: every agent's `one`, agent after
        agent, so that no agent's `[B, n, E]` embeddings wait for the others' (their copy into one
        tensor cost a fifth of the network's time); agents first in memory, as the MLPs after
        it read them."""
        return torch.stack([self.one(inputs[:, agent], agent) for agent in range(inputs.shape[1])]).transpose(0, 1)

    def one(self, inputs: torch.Tensor, agent: int) -> torch.Tensor:
        """`inputs[B, n * width + rest] -> [B, 3 E + rest]`: agent l's, what its exported program
        computes."""
        size = self.entities * self.width
        rows = inputs[:, :size].unflatten(-1, (self.entities, self.width))
        embedded = self.phi.one(rows.flatten(0, 1), 0 if self.shared else agent).unflatten(0, (-1, self.entities))
        return torch.cat([self.pool(embedded, rows), inputs[:, size:]], dim=-1)

    @staticmethod
    def pool(embedded: torch.Tensor, rows: torch.Tensor) -> torch.Tensor:
        """`[own, mean, max]` of the embeddings `embedded[..., n, E]` (phi's fresh output, which the
        ReLU overwrites) of the entity rows `rows[..., n, width]`, 0 at the absent entities (so
        that they change neither the sum nor the max of the non-negative embeddings); the mean
        over the present ones (0 when none is); the own embedding that of the present row flagged
        `[e is l]` (0 when the agent is absent)."""
        present = rows[..., 0] > 0
        embedded = embedded.masked_fill_(~present.unsqueeze(-1), 0.0).relu_()
        count = present.sum(-1, keepdim=True).clamp(min=1).to(embedded.dtype)
        flagged = present & (rows[..., -2] > 0)
        index = flagged.to(torch.uint8).argmax(-1, keepdim=True).unsqueeze(-1)
        own = embedded.gather(-2, index.expand(*embedded.shape[:-2], 1, embedded.shape[-1])).squeeze(-2)
        own = own.masked_fill(~flagged.any(-1, keepdim=True), 0.0)
        return torch.cat([own, embedded.sum(-2) / count, embedded.amax(-2)], dim=-1)
