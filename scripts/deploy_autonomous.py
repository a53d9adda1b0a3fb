"""Autonomous rollout decisions from a `marl-export` folder, with plain torch (no marl_api import).

    python scripts/deploy_autonomous.py checkpoints/<run>/export [--samples 8] [--truncation 10] [--episodes 64]

What a deployed robot does (the paper's Section V, eq. 24). Robot l knows the shared state x and
computes, without waiting for the others:

1. the signaling controls mu^^1(x), ..., mu^^{l-1}(x) of the robots before it, from their exported
   signaling networks (`signaling_agent_<j>.pt2`), and the controls the robots after it keep
   without clear evidence against them: their base controls mu^{l+1}(x), ..., mu^m(x)
   (`base_policy.pt2`, or the heuristic when the base is mu^0), or with `fallback: signal` their
   signaling controls;
2. for each of its own valid controls u^l, a Monte Carlo Q-factor: apply
   (mu^^1(x), .., u^l, .., mu^m(x)), then T stages of the base policy, then the terminal cost J~
   (`value.pt2`), averaged over samples; all candidates of a state see the same disturbances
   (common random numbers);
3. the control with the smallest Q-factor, under the run's rule (`metadata.json`'s `rollout`):
   it keeps its fallback control (its own signaling control with `fallback: signal`, else the
   base's) unless another beats it by more than `significance` standard errors of their paired
   difference.

Step 2 needs a simulator, and the networks need each robot's own view of the state (the
problem's agent features; and, with `heuristic_input`, its heuristic's controls). Neither is in the export, which holds only what was
learned: a robot brings the model of its own world. For spiders and flies this script carries that
model, written here from the problem's documented rules (`SpidersFlies`: cells, moves, captures,
random or stationary flies, the nearest-fly heuristic, the features and views), and checks it against the
features the trainer computed (`example.pt`) before it trusts it. Its disturbances come from
`torch.rand`, not from marl_api's counter-based streams, so its decisions agree with
`marl_api.rollout.AutonomousRollout` up to Monte Carlo noise, not bit for bit. Autonomous rollout
is only as good as the model a robot carries; on a real robot `SpidersFlies.step` is replaced by
the robot's own simulator, and the exported networks stay as they are.

All robots are computed here in one process and one batch, as they would be in parallel. Then
the decisions are played in closed loop on the model, from the example states, beside the base
policy and the distilled policy on the same disturbances, and the mean costs printed.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import re
import zipfile
from pathlib import Path

import torch

GRID_MOVES = [(0, 0), (1, 0), (-1, 0), (0, 1), (0, -1)]  # stay, +row, -row, +col, -col
LINE_MOVES = {False: [(-1,), (1,)], True: [(0,), (-1,), (1,)]}
LINE_FLY_MOVES = [(0,), (-1,), (1,)]
DISTURBANCE_LEVELS = 60  # a fly's disturbance is an integer in [0, 60), its move w % (number of moves)
FAR = 1 << 14
# What a program's archive must not hold: pickles (a legacy weights or constants `.pt`), which torch
# would unpickle; its payloads must be plain tensors (`weight_<n>`, `tensor_<n>`: any other name, an
# object constant, is unpickled); its operators aten's; and the only names its guards (Python that
# `.module()` runs) and symbolic shapes (sympy that loading evaluates) may use: size arithmetic.
PICKLES = re.compile(r"[^/]+/data/(weights|constants)/[^/]+\.pt")
PAYLOAD = re.compile(r"(weight|tensor)_\d+")
OPERATOR = re.compile(r"torch\.ops\.aten\.\w+\.\w+|_operator\.\w+")
CODE_NAMES = {"L", "size", "stride", "storage_offset", "and", "or", "not", "True", "False"}
CODE_NAMES |= {"Symbol", "Integer", "Add", "Mul", "positive", "integer"}


class SpidersFlies:
    """The spiders-and-flies model: state `int16[B, m + f]`, the cells (row * cols + col) of the
    spiders then of the flies, -1 for a caught fly."""

    def __init__(self, config: dict):
        if config["fly_motion"] not in ("random", "stationary"):
            raise SystemExit(f"this example models random and stationary flies, not {config['fly_motion']!r}")
        self.size = list(config["size"])
        self.m, self.f = config["spiders"], config["flies"]
        self.stay, self.stage_cost, self.fly_motion = config["stay"], config["stage_cost"], config["fly_motion"]
        grid = len(self.size) == 2
        self.moves = torch.tensor(GRID_MOVES if grid else LINE_MOVES[self.stay])
        self.fly_moves = torch.tensor(GRID_MOVES if grid else LINE_FLY_MOVES)
        self.upper = torch.tensor(self.size) - 1

    def coords(self, cells: torch.Tensor) -> torch.Tensor:
        """`long[*, d]` coordinates of cells; -1 everywhere for a caught fly."""
        cells = cells.long()
        c = torch.stack([cells // self.size[1], cells % self.size[1]], -1) if len(self.size) == 2 else cells[..., None]
        return torch.where(cells[..., None] >= 0, c, -1)

    def cells(self, coords: torch.Tensor) -> torch.Tensor:
        return coords[..., 0] * self.size[1] + coords[..., 1] if len(self.size) == 2 else coords[..., 0]

    def terminal(self, x: torch.Tensor) -> torch.Tensor:
        return (x[:, self.m :] < 0).all(-1)

    def features(self, x: torch.Tensor) -> torch.Tensor:
        """Spider cells, fly cells with alive flags, spider-to-fly offsets, scaled (as the trainer's)."""
        spiders, flies = self.coords(x[:, : self.m]), self.coords(x[:, self.m :])
        scale = self.upper.clamp(min=1).float()
        alive = (flies[..., :1] >= 0).float()
        s, fl = spiders.float() / scale, flies.float() / scale * alive
        offsets = (fl[:, None] - s[:, :, None]) * alive[:, None]
        return torch.cat([s.flatten(1), fl.flatten(1), alive.flatten(1), offsets.flatten(1)], -1)

    def agent_features(self, x: torch.Tensor) -> torch.Tensor:
        """`float[B, m, F]`: spider l's own view (as the trainer's): its cell; the flies nearest first
        (the first on a tie, caught ones last), each with its offset and distance; their alive
        flags; the distance of the nearest other spider to each; the other spiders' offsets."""
        spiders, flies = self.coords(x[:, : self.m]), self.coords(x[:, self.m :])
        scale = self.upper.clamp(min=1).float()
        alive = flies[..., 0] >= 0
        offset = (flies[:, None] - spiders[:, :, None]).float()  # [B, m, f, d]
        dist = offset.abs().sum(-1) / scale.sum()
        order = torch.sort(dist.masked_fill(~alive[:, None], float("inf")), dim=-1, stable=True).indices
        live = alive[:, None].expand_as(order).gather(-1, order).float()
        others = torch.zeros_like(dist)
        if self.m > 1:
            mine = torch.eye(self.m, dtype=torch.bool)[None, :, :, None]
            others = dist[:, None].masked_fill(mine, float("inf")).amin(2)  # [B, l, f]: min over j != l
        flies = (
            torch.cat(
                [(offset / scale).gather(2, order[..., None].expand_as(offset)), dist.gather(-1, order)[..., None]], -1
            )
            * live[..., None]
        )  # [B, m, f, d + 1]
        ego = [spiders.float() / scale, flies.flatten(2), live, others.gather(-1, order) * live]
        mates = (spiders[:, None] - spiders[:, :, None]).float() / scale  # [B, l, j, d]: j's offset from l
        ego.append(mates[:, ~torch.eye(self.m, dtype=torch.bool)].reshape(len(x), self.m, -1))
        return torch.cat(ego, -1)

    def heuristic(self, x: torch.Tensor) -> torch.Tensor:
        """Each spider one step toward its nearest surviving fly (Manhattan; the first fly on a tie;
        along the axis where it is farther, rows on a tie; on a line right on a tie; 0 when none)."""
        spiders, flies = self.coords(x[:, : self.m]), self.coords(x[:, self.m :])
        alive = flies[..., 0] >= 0
        offset = flies[:, None] - spiders[:, :, None]  # [B, m, f, d]
        dist = offset.abs().sum(-1).masked_fill(~alive[:, None], FAR)
        if len(self.size) == 1:
            right = ((dist == dist.amin(-1, keepdim=True)) & (offset[..., 0] > 0)).any(-1)
            return torch.where(right, 2 if self.stay else 1, 1 if self.stay else 0)
        target = offset.gather(2, dist.argmin(-1)[..., None, None].expand(-1, -1, 1, 2)).squeeze(2)
        along_rows = target[..., 0].abs() >= target[..., 1].abs()
        u = torch.where(along_rows, torch.where(target[..., 0] > 0, 1, 2), torch.where(target[..., 1] > 0, 3, 4))
        return torch.where(alive.any(-1, keepdim=True), u, 0)

    def step(self, x: torch.Tensor, u: torch.Tensor, uniform: torch.Tensor):
        """`(x', g)`: spiders move; flies on them are caught; the others move (`uniform[B, f]`) and
        are caught if they land on a spider; cost 1 while a fly lives (`time`), plus the spiders that
        moved (`moves`)."""
        spiders, flies = self.coords(x[:, : self.m]), self.coords(x[:, self.m :])
        alive = flies[..., 0] >= 0
        live = alive.any(-1)
        moved = torch.minimum((spiders + self.moves[u]).clamp(min=0), self.upper)
        moved = torch.where(live[:, None, None], moved, spiders)

        def on_spider(p):
            return (p[:, :, None] == moved[:, None]).all(-1).any(-1)

        alive &= ~on_spider(flies)
        if self.fly_motion == "random":
            w = (uniform * DISTURBANCE_LEVELS).long().clamp(max=DISTURBANCE_LEVELS - 1)
            flies = torch.minimum((flies + self.fly_moves[w % len(self.fly_moves)]).clamp(min=0), self.upper)
            alive &= ~on_spider(flies)
        fly_cells = torch.where(alive, self.cells(flies), -1)
        cost = live.double()
        if self.stage_cost == "moves":
            cost = cost + (moved != spiders).any(-1).sum(-1).double()
        return torch.cat([self.cells(moved), fly_cells], -1).to(x.dtype), cost


def verified(folder: Path) -> dict:
    """The export's metadata, once every file and the metadata itself match the SHA-256 checksums
    written with them (`metadata.json`'s `checksums`): an edited export is refused, not used."""
    metadata = json.loads((folder / "metadata.json").read_text())
    sums = metadata.get("checksums")
    if sums is None:
        raise SystemExit(f"{folder}: the export has no checksums (format {metadata.get('format')}); export it again")
    rest = {key: value for key, value in metadata.items() if key != "checksums"}
    if (
        hashlib.sha256(json.dumps(rest, sort_keys=True, separators=(",", ":")).encode()).hexdigest()
        != sums["metadata.json"]
    ):
        raise SystemExit(f"{folder}: metadata.json was changed after export; export the run again")
    for name, digest in sums.items():
        if name != "metadata.json" and hashlib.sha256((folder / name).read_bytes()).hexdigest() != digest:
            raise SystemExit(f"{folder}: {name} was changed after export; export the run again")
    return metadata


def code(value):
    """The guards and symbolic shapes anywhere in a program's JSON `value`."""
    if isinstance(value, dict):
        for key, item in value.items():
            if key == "expr_str" or key == "guards_code":
                yield from item if isinstance(item, list) else [item]
            else:
                yield from code(item)
    elif isinstance(value, list):
        for item in value:
            yield from code(item)


def targets(value):
    """Every `target` (a graph node's function) of a program's JSON."""
    if isinstance(value, dict):
        for key, item in value.items():
            if key == "target":
                yield item
            else:
                yield from targets(item)
    elif isinstance(value, list):
        for item in value:
            yield from targets(item)


def program(path: Path):
    """The program of `path`, refused if its archive holds a pickle or code beyond size arithmetic;
    every `torch.load` of torch's held to tensors meanwhile (`TORCH_FORCE_WEIGHTS_ONLY_LOAD`)."""
    with zipfile.ZipFile(path) as archive:
        for entry in archive.namelist():
            data = json.loads(archive.read(entry)) if entry.endswith(".json") else None
            payloads = data["config"].values() if entry.endswith("_config.json") else ()
            if PICKLES.fullmatch(entry) or any(
                payload.get("use_pickle") is not False or not PAYLOAD.fullmatch(str(payload.get("path_name")))
                for payload in payloads
            ):
                raise SystemExit(f"{path}: {entry} holds a pickle, which a marl-export never writes; not loaded")
            for target in targets(data):
                if not (isinstance(target, str) and OPERATOR.fullmatch(target)):
                    raise SystemExit(f"{path}: {entry} calls {target!r}, which is not an aten operator; not loaded")
            for text in code(data):
                bare = re.sub(r"'\w*'", "", str(text))
                names = set(re.findall(r"\b[A-Za-z_]\w*", bare))
                if not re.fullmatch(r"[\w\s\[\]().,<>=!+\-*/%]*", bare) or not names <= CODE_NAMES:
                    raise SystemExit(f"{path}: {entry} holds code beyond size arithmetic ({text!r}); not loaded")
    saved = os.environ.get("TORCH_FORCE_WEIGHTS_ONLY_LOAD")
    os.environ["TORCH_FORCE_WEIGHTS_ONLY_LOAD"] = "1"
    try:
        return torch.export.load(path).module()
    finally:
        if saved is None:
            del os.environ["TORCH_FORCE_WEIGHTS_ONLY_LOAD"]
        else:
            os.environ["TORCH_FORCE_WEIGHTS_ONLY_LOAD"] = saved


def load(folder: Path):
    """`(metadata, programs, model, example)`; the files checked against their checksums, the
    model against the trainer's features."""
    metadata = verified(folder)
    if metadata["problem"].get("name") != "spiders_flies":
        raise SystemExit(f"this example carries the spiders-and-flies model, not {metadata['problem']!r}")
    programs = {name: program(folder / f"{name}.pt2") for name in metadata["programs"]}
    example = torch.load(folder / "example.pt", weights_only=True)
    model = SpidersFlies(metadata["problem"])
    if not torch.equal(policy_features(metadata, model, example["states"]), example["policy_features"]):
        raise SystemExit("this script's features differ from the trainer's (example.pt): the model does not match")
    return metadata, programs, model, example


def policy_features(metadata: dict, model: SpidersFlies, x: torch.Tensor) -> torch.Tensor:
    """`float[B, m, F]`: each agent's network input, its own view or the state's features."""
    view = metadata["features"]["view"]
    if view == "agent":
        features = model.agent_features(x)
    elif view == "state":
        features = model.features(x)[:, None].expand(-1, metadata["num_agents"], -1)
    else:
        raise SystemExit(f"this example computes the inputs of policy.view=agent and state, not of {view!r}")
    if not metadata["features"]["heuristic_input"]:
        return features
    hint = torch.nn.functional.one_hot(model.heuristic(x), metadata["num_controls"]).float().flatten(1)
    return torch.cat([features, hint[:, None].expand(-1, metadata["num_agents"], -1)], -1)


def base_controls(metadata: dict, programs: dict, model: SpidersFlies, x: torch.Tensor) -> torch.Tensor:
    """mu^k(x): the base network, or the heuristic at iteration 0."""
    if "base_policy" not in programs:
        return model.heuristic(x)
    return programs["base_policy"](policy_features(metadata, model, x), valid_controls(metadata, x))


def valid_controls(metadata: dict, x: torch.Tensor) -> torch.Tensor:
    """U^l(x): every control is valid for every spider (moves are clamped at the border)."""
    return torch.ones(len(x), metadata["num_agents"], metadata["num_controls"], dtype=torch.bool)


def signaling_controls(metadata: dict, programs: dict, features: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
    """`long[B, m]`: each agent's argmax of its masked logits; a reformulated network reads the
    controls chosen before it."""
    signal = torch.zeros(len(features), metadata["num_agents"], dtype=torch.long)
    for l in range(metadata["num_agents"]):
        net = programs[f"signaling_agent_{l}"]
        own = features[:, l]
        inputs = (own, valid[:, l], signal) if metadata["controls"]["reformulated"] else (own, valid[:, l])
        signal[:, l] = net(*inputs).argmax(-1)
    return signal


def q_factors(
    metadata: dict,
    programs: dict,
    model: SpidersFlies,
    x: torch.Tensor,
    candidates: torch.Tensor,
    samples: int,
    truncation: int,
    generator: torch.Generator,
) -> torch.Tensor:
    """`float[samples, B, C]`: the sampled costs of the base policy after the joint controls
    `candidates[B, C, m]` (their mean over samples is the Monte Carlo Q-factor)."""
    B, C, m = candidates.shape
    alpha = metadata["discount"]
    # [samples, B, C] trajectories; the uniforms of a stage are shared by the C candidates of a state
    states = x[None, :, None].expand(samples, B, C, x.shape[-1]).reshape(-1, x.shape[-1])
    u = candidates[None].expand(samples, B, C, m).reshape(-1, m)
    cost = torch.zeros(len(states), dtype=torch.float64)
    for t in range(truncation + 1):
        if t > 0:
            u = base_controls(metadata, programs, model, states)
        uniform = torch.rand(samples, B, 1, model.f, generator=generator).expand(samples, B, C, model.f)
        states, g = model.step(states, u, uniform.reshape(-1, model.f))
        cost += alpha**t * g
    if metadata["terminal_cost"]:
        value = programs["value"](model.features(states)).double()
        cost += alpha ** (truncation + 1) * torch.where(model.terminal(states), 0.0, value)
    return cost.reshape(samples, B, C)


def autonomous_decisions(
    metadata: dict,
    programs: dict,
    model: SpidersFlies,
    x: torch.Tensor,
    samples: int,
    truncation: int,
    generator: torch.Generator,
) -> torch.Tensor:
    """`long[B, m]`: every agent's autonomous rollout control at the states `x[B]` (eq. 24)."""
    m, q = metadata["num_agents"], metadata["num_controls"]
    valid = valid_controls(metadata, x)
    base = base_controls(metadata, programs, model, x)
    signal = signaling_controls(metadata, programs, policy_features(metadata, model, x), valid)
    # The run's rule: an agent keeps its fallback control (its signaling control, or the base's)
    # unless another beats it by more than `significance` standard errors of their paired difference;
    # the robots after l are assumed to keep theirs.
    kept = signal if metadata["rollout"]["fallback"] == "signal" else base
    before = torch.arange(m)[:, None] > torch.arange(m)  # [agent l, component j]: j < l
    context = torch.where(before, signal[:, None], kept[:, None])  # [B, l, m]
    candidates = context.repeat_interleave(q, dim=1)  # [B, l * q, m]: agent l's q controls in turn
    rows = torch.arange(m * q)
    candidates[:, rows, rows // q] = rows % q
    costs = q_factors(metadata, programs, model, x, candidates, samples, truncation, generator)
    costs = costs.reshape(samples, len(x), m, q)
    mean = costs.mean(0).masked_fill(~valid, float("inf"))
    kept_mean = mean.gather(-1, kept[..., None]).squeeze(-1)
    best = torch.where(kept_mean == mean.amin(-1), kept, mean.argmin(-1))
    gain = kept_mean - mean.gather(-1, best[..., None]).squeeze(-1)
    paired = costs.gather(-1, kept[None, ..., None].expand(samples, -1, -1, 1)) - costs.gather(
        -1, best[None, ..., None].expand(samples, -1, -1, 1)
    )
    stderr = paired.squeeze(-1).std(0) / samples**0.5 if samples > 1 else torch.zeros_like(gain)
    clear = (gain > metadata["rollout"]["significance"] * stderr) | torch.isinf(kept_mean)
    return torch.where(clear, best, kept)


def play(metadata: dict, model: SpidersFlies, x: torch.Tensor, decide, seed: int, max_steps: int) -> torch.Tensor:
    """Costs of closed-loop episodes from `x` under `decide(x) -> u`; the disturbances of stage t
    depend only on (seed, t), so every controller meets the same ones."""
    cost = torch.zeros(len(x), dtype=torch.float64)
    for t in range(max_steps):
        alive = ~model.terminal(x)
        if not alive.any():
            break
        u = torch.zeros(len(x), metadata["num_agents"], dtype=torch.long)
        u[alive] = decide(x[alive])
        uniform = torch.rand(len(x), model.f, generator=torch.Generator().manual_seed(seed * 100_003 + t))
        x, g = model.step(x, u, uniform)
        cost += metadata["discount"] ** t * g
    return cost


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("folder", type=Path, help="a marl-export folder")
    parser.add_argument("--samples", type=int, help="Monte Carlo samples a Q-factor (default: the run's)")
    parser.add_argument("--truncation", type=int, help="base-policy stages after the first (default: the run's, or 20)")
    parser.add_argument("--episodes", type=int, default=64, help="closed-loop episodes from the example states (<= 64)")
    parser.add_argument("--max-steps", type=int, default=200)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    metadata, programs, model, example = load(args.folder)
    samples = args.samples or metadata["rollout"]["samples"]
    truncation = args.truncation if args.truncation is not None else (metadata["rollout"]["truncation"] or 20)
    x = example["states"][: args.episodes]
    generator = torch.Generator().manual_seed(args.seed)
    names = metadata["controls"]["encoding"]
    u = autonomous_decisions(metadata, programs, model, x[:4], samples, truncation, generator)
    print(f"autonomous rollout controls (samples={samples}, truncation={truncation}) at the first states:")
    for state, controls in zip(x[:4].tolist(), u.tolist()):
        print(f"  cells {state}: {[names[c] for c in controls]}")
    controllers = {
        "base": lambda s: base_controls(metadata, programs, model, s),
        "policy": lambda s: programs["policy"](policy_features(metadata, model, s), valid_controls(metadata, s)),
        "autonomous": lambda s: autonomous_decisions(metadata, programs, model, s, samples, truncation, generator),
    }
    for name, decide in controllers.items():
        costs = play(metadata, model, x.clone(), decide, args.seed, args.max_steps)
        print(f"{name:<11} mean cost {float(costs.mean()):.3f} over {len(x)} episodes")


if __name__ == "__main__":
    main()
