"""Export a trained run as `torch.export` programs that plain torch loads.

The folder holds, each with a dynamic batch size:

- `signaling_agent_<l>.pt2`: agent l's signaling network mu^{k+1, l}: its own policy input
  `float[B, F]` (agent l's row of the policy features), its valid controls `bool[B, q]` (and, on
  the reformulated input, the stage's controls so far `long[B, m]`) to masked logits
  `float[B, q]` (-inf outside U^l(x); where the network defers to the heuristic,
  `PolicyNetwork.defer_below`, the heuristic's control is the only finite logit);
- `policy.pt2`: the distilled policy mu^{k+1}: `(features float[B, m, F], valid bool[B, m, q])
  -> long[B, m]`;
- `base_policy.pt2`: the base policy mu^k of autonomous rollout, the same signature, when it is a
  network (from iteration 1 on; at iteration 0 mu^k is the problem's heuristic, which the
  metadata names);
- `value.pt2`: J~_k, `float[B, F_value] -> float[B]` (terminal states are cost-free: the caller
  uses 0 there);
- `example.pt` (`torch.load`): 64 states drawn with the run's evaluation seed with their value
  features, policy features and control masks, so that a deployment can check that it computes
  the features as the trainer did;
- `metadata.json`: problem config, state, feature and control encodings, the programs'
  signatures, iteration, rollout settings, metrics, and `checksums`: the SHA-256 of every
  program (`.pt2`; not the optional `.onnx` files), of `example.pt` and of the metadata itself
  (`marl_api.backends.exported.verify`), so that an edited export is refused rather than used.

The programs take features, not states: the problem's simulator and heuristic are the deployment's
to bring (`scripts/deploy_autonomous.py` carries spiders and flies'). `format=onnx` also writes
`<name>.onnx` files through `torch.onnx.export`, when the `onnx` and `onnxscript` packages are
installed.
"""

from __future__ import annotations

import inspect
import json
from pathlib import Path

import torch
from torch import nn
from torch.export import Dim

from marl_api.backends.exported import FORMAT, metadata_digest, sha256
from marl_api.policies.entities import NEAREST_LAYOUT, ROW_LAYOUT, entity_layout
from marl_api.policies.networks import NetworkPolicy, masked, policy_features
from marl_api.problems import SpidersAndFlies
from marl_api.problems.spiders_flies import GRID_MOVES, LINE_MOVES
from marl_api.training.load import kept_the_heuristic


class SignalingAgent(nn.Module):
    """Agent l's masked logits."""

    def __init__(self, network, agent: int):
        super().__init__()
        self.network, self.agent = network, agent

    def forward(self, features: torch.Tensor, valid: torch.Tensor, previous: torch.Tensor | None = None):
        logits = masked(self.network.agent_logits(features, self.agent, previous), valid)
        return self.network.deferred(logits, features, self.agent)


class PolicyProgram(nn.Module):
    """The policy of a network: masked argmax (the heuristic's control where the network defers to
    it), the agents in turn on the reformulated input."""

    def __init__(self, network):
        super().__init__()
        self.network = network

    def forward(self, features: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
        if not self.network.reformulated:
            return self.network.deferred(masked(self.network(features), valid), features[:, 0]).argmax(-1)
        u = torch.zeros(features.shape[0], self.network.num_agents, dtype=torch.long)
        for agent in range(self.network.num_agents):
            logits = masked(self.network.agent_logits(features[:, agent], agent, u), valid[:, agent])
            choice = self.network.deferred(logits, features[:, agent], agent).argmax(-1, keepdim=True)
            u = torch.cat([u[:, :agent], choice, u[:, agent + 1 :]], dim=1)
        return u


def control_names(problem) -> list[str]:
    """What each control index means."""
    if isinstance(problem, SpidersAndFlies):
        if problem.dim == 2:
            return [
                {(0, 0): "stay", (1, 0): "+row", (-1, 0): "-row", (0, 1): "+col", (0, -1): "-col"}[m]
                for m in GRID_MOVES
            ]
        return [{(0,): "stay", (-1,): "left", (1,): "right"}[m] for m in LINE_MOVES[problem.stay]]
    return [str(u) for u in range(problem.num_controls)]


def programs(problem, policy_net, base, value_net, x: torch.Tensor) -> dict:
    """`{name: (module, example inputs)}` for every program of the folder, on example states `x`."""
    features = policy_features(problem, x, **policy_net.inputs)
    valid = problem.control_mask(x)
    previous = (problem.base_policy()(x),) if policy_net.reformulated else ()
    out = {
        f"signaling_agent_{l}": (SignalingAgent(policy_net, l), (features[:, l], valid[:, l], *previous))
        for l in range(problem.num_agents)
    }
    out["policy"] = (PolicyProgram(policy_net), (features, valid))
    if isinstance(base, NetworkPolicy):
        out["base_policy"] = (PolicyProgram(base.network), (features, valid))
    out["value"] = (value_net, (problem.features(x),))
    return out


def export_program(module: nn.Module, inputs: tuple) -> torch.export.ExportedProgram:
    batch = Dim("batch", min=1)
    with torch.no_grad():
        return torch.export.export(module.eval(), inputs, dynamic_shapes=[{0: batch} for _ in inputs])


def export_run(problem, policy_net, base, value_net, saved: dict, out: Path, onnx: bool = False) -> dict:
    """Write the programs, `example.pt` and `metadata.json` into `out`; the metadata."""
    out.mkdir(parents=True, exist_ok=True)
    cfg = saved["config"]
    x = problem.sample_initial(64, torch.Generator().manual_seed(cfg["eval"]["seed"]))
    torch.save(
        {
            "states": x,
            "value_features": problem.features(x),
            "valid": problem.control_mask(x),
            "policy_features": policy_features(problem, x, **policy_net.inputs),
        },
        out / "example.pt",
    )
    signatures = {}
    for name, (module, inputs) in programs(problem, policy_net, base, value_net, x).items():
        program = export_program(module, inputs)
        torch.export.save(program, out / f"{name}.pt2")
        if onnx:
            torch.onnx.export(program, inputs, str(out / f"{name}.onnx"), dynamo=True)
        signatures[name] = {"file": f"{name}.pt2", "inputs": [f"{t.dtype} {list(t.shape[1:])}" for t in inputs]}
    features = problem.features(x).shape[-1]
    view = {"agent": problem.agent_features, "state": problem.features, "entities": problem.entities}[policy_net.view]
    layout = " ".join((view.__doc__ or "").split())
    if policy_net.view == "entities":
        entities, width = entity_layout(problem, policy_net.nearest)
        cut = entities < entity_layout(problem)[0]  # fewer rows than entities: the nearest ones
        rows = NEAREST_LAYOUT.format(nearest=policy_net.nearest) if cut else ROW_LAYOUT
        policy_inputs, layout = entities * width, f"{rows} The entities: {layout}"
    else:
        policy_inputs = problem.num_agent_features if policy_net.view == "agent" else features
    metadata = {
        "format": FORMAT,
        "iteration": saved["iteration"],
        "problem": saved["config"]["problem"],
        "num_agents": problem.num_agents,
        "num_controls": problem.num_controls,
        "discount": problem.discount,
        "state": {
            "shape": list(problem.state_shape),
            "dtype": str(problem.state_dtype),
            "layout": " ".join((inspect.getmodule(problem).__doc__ or "").split()),
        },
        "disturbance": {"shape": list(problem.disturbance_shape)},
        "features": {
            "value": features,
            "layout": " ".join((problem.features.__doc__ or "").split()),
            "view": policy_net.view,
            "heuristic_input": policy_net.heuristic_input,
            "nearest": policy_net.nearest,
            "policy": policy_inputs + (problem.num_agents * problem.num_controls if policy_net.heuristic_input else 0),
            "policy_layout": f"a row an agent: {layout}"
            + (" Then for each agent a one-hot of the heuristic's control." if policy_net.heuristic_input else ""),
        },
        "controls": {"encoding": control_names(problem), "reformulated": policy_net.reformulated},
        "base_policy": "heuristic" if saved["networks"]["base"] is None else "network",
        "signaling_policy": "heuristic"
        if kept_the_heuristic(saved["networks"]["base"], saved["metrics"])
        else "network",
        "defer_below": round(float(policy_net.confidence), 6),  # float32 in the programs
        "rollout": {key: cfg["rollout"][key] for key in ("samples", "truncation", "significance", "fallback")},
        "terminal_cost": cfg["trainer"]["terminal_cost"],
        "programs": signatures,
        "metrics": saved["metrics"],
        "versions": saved["versions"],
    }
    metadata["checksums"] = {
        **{spec["file"]: sha256((out / spec["file"]).read_bytes()) for spec in signatures.values()},
        "example.pt": sha256((out / "example.pt").read_bytes()),
        "metadata.json": metadata_digest(metadata),
    }
    (out / "metadata.json").write_text(json.dumps(metadata, indent=2) + "\n")
    return metadata
