"""The policies of a `marl-export` folder (`marl_api.training.export`) as the rollout library's
policies: what an agent that deploys autonomous rollout (eq. 24) needs, read from the folder's
`torch.export` programs and `metadata.json`, or from those files' bytes (`export_files`: a machine
without the folder, such as a Ray actor on another node, loads the export from them).

- `base_policy`: mu^k, the `base_policy.pt2` program, or the problem's heuristic at iteration 0;
- `signaling_policy`: mu^{k+1}, each agent's argmax of its `signaling_agent_<l>.pt2` logits (on
  the reformulated input agent l reads the signaling controls of the agents before it);
- `terminal_cost`: J~_k from `value.pt2`, zero at terminal states, when the run used it.
"""

from __future__ import annotations

import hashlib
import io
import json
import logging
from pathlib import Path
from typing import Callable, NamedTuple

import torch

from marl_api.problems.registry import build_problem
from marl_api.policies.networks import policy_features
from marl_api.rollout.factory import rollout_controller

log = logging.getLogger(__name__)


class Exported(NamedTuple):
    problem: object
    base_policy: Callable
    signaling_policy: Callable
    terminal_cost: Callable | None
    metadata: dict


class ProgramPolicy:
    """`x -> long[B, m]` from a policy program `(features, valid) -> long[B, m]`."""

    def __init__(self, problem, program, inputs: dict):
        self.problem, self.program, self.inputs = problem, program, inputs

    def __call__(self, x: torch.Tensor) -> torch.Tensor:
        return self.program(policy_features(self.problem, x, **self.inputs), self.problem.control_mask(x))


class SignalingPolicy:
    """`x -> long[B, m]`: every agent's argmax of its signaling program's masked logits."""

    def __init__(self, problem, agents: list, inputs: dict, reformulated: bool):
        self.problem, self.agents = problem, agents
        self.inputs, self.reformulated = inputs, reformulated

    def __call__(self, x: torch.Tensor) -> torch.Tensor:
        features = policy_features(self.problem, x, **self.inputs)
        valid = self.problem.control_mask(x)
        signal = torch.zeros(len(x), len(self.agents), dtype=torch.long)
        for l, program in enumerate(self.agents):
            inputs = (features[:, l], valid[:, l], signal) if self.reformulated else (features[:, l], valid[:, l])
            signal[:, l] = program(*inputs).argmax(-1)
        return signal


class ProgramValue:
    """`x -> J~(x)` from the value program, zero at terminal states."""

    def __init__(self, problem, program):
        self.problem, self.program = problem, program

    def __call__(self, x: torch.Tensor) -> torch.Tensor:
        return torch.where(self.problem.is_terminal(x), 0.0, self.program(self.problem.features(x)))


class ExportError(ValueError):
    """An export folder that cannot be used: missing, edited after export, or of another format."""


def sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def metadata_digest(metadata: dict) -> str:
    """The SHA-256 of `metadata.json`'s contents, its `checksums` entry left out (keys sorted)."""
    rest = {key: value for key, value in metadata.items() if key != "checksums"}
    return sha256(json.dumps(rest, sort_keys=True, separators=(",", ":")).encode())


def verify(files: dict[str, bytes], metadata: dict, where: str) -> None:
    """Every file of an export and its metadata against the checksums written with them;
    `ExportError` naming the first that changed. An export from before checksums is said to
    have none."""
    sums = metadata.get("checksums")
    if sums is None:
        log.warning(
            "export %s has no checksums (format %s): its files cannot be verified", where, metadata.get("format")
        )
        return
    if sums.get("metadata.json") != metadata_digest(metadata):
        raise ExportError(
            f"export {where}: metadata.json was changed after export (its checksum does not match); "
            f"export the run again"
        )
    for name, data in files.items():
        if name != "metadata.json" and sums.get(name) != sha256(data):
            raise ExportError(
                f"export {where}: {name} was changed after export (its checksum does not match); export the run again"
            )


def export_files(folder: Path) -> dict[str, bytes]:
    """`{file name: bytes}`: the files of the export folder `folder` that `load_export` reads
    (`metadata.json` and the programs); `ExportError` naming a missing or unreadable one."""
    folder = Path(folder)
    try:
        metadata = json.loads((folder / "metadata.json").read_text())
        names = ["metadata.json", *(spec["file"] for spec in metadata["programs"].values())]
        return {name: (folder / name).read_bytes() for name in names}
    except OSError as err:
        raise ExportError(
            f"export {folder} is not a readable marl-export folder: {err.filename}: {err.strerror}"
        ) from None
    except (ValueError, KeyError, TypeError) as err:
        raise ExportError(f"export {folder}: metadata.json is not a marl-export's: {err!r}") from None


def load_export(export: Path | dict[str, bytes]) -> Exported:
    """The problem and the policies of an export: its folder, or its files' bytes (`export_files`)."""
    files = export if isinstance(export, dict) else export_files(export)
    metadata = json.loads(files["metadata.json"])
    verify(files, metadata, "(files)" if isinstance(export, dict) else str(export))
    problem = build_problem(metadata["problem"])
    programs = {
        name: torch.export.load(io.BytesIO(files[spec["file"]])).module() for name, spec in metadata["programs"].items()
    }
    inputs = {"view": metadata["features"]["view"], "heuristic_input": metadata["features"]["heuristic_input"]}
    base = (
        ProgramPolicy(problem, programs["base_policy"], inputs) if "base_policy" in programs else problem.base_policy()
    )
    agents = [programs[f"signaling_agent_{l}"] for l in range(metadata["num_agents"])]
    signaling = SignalingPolicy(problem, agents, inputs, metadata["controls"]["reformulated"])
    terminal_cost = ProgramValue(problem, programs["value"]) if metadata["terminal_cost"] else None
    return Exported(problem, base, signaling, terminal_cost, metadata)


# The controllers of an export that `marl-eval export=<folder>` evaluates (`export_controllers`).
EXPORT_CONTROLLERS = ("heuristic", "base", "signaling", "autonomous", "autonomous_base")


def export_controllers(export: Path | dict[str, bytes], names, rollout) -> tuple:
    """`(problem, {name: controller})` of an export, in the order of `names`: the problem's
    heuristic mu^0 (`heuristic`), the exported base policy mu^k (`base`), the signaling networks
    alone (`signaling`: mu^{k+1}, every agent its own network), autonomous rollout with them as
    signaling policy (`autonomous`, eq. 24: what each deployed agent computes) and with the base
    as its own signaling policy (`autonomous_base`, eq. 10); the rollouts with the settings of
    `rollout` (`marl_api.rollout.factory`) and the exported J~ as terminal cost."""
    exported = load_export(export)
    problem, base = exported.problem, exported.base_policy
    build = {
        "heuristic": problem.base_policy,
        "base": lambda: base,
        "signaling": lambda: exported.signaling_policy,
        "autonomous": lambda: rollout_controller(
            "autonomous",
            problem,
            base,
            rollout,
            signaling_policy=exported.signaling_policy,
            terminal_cost=exported.terminal_cost,
        ),
        "autonomous_base": lambda: rollout_controller(
            "autonomous", problem, base, rollout, terminal_cost=exported.terminal_cost
        ),
    }
    return problem, {name: build[name]() for name in names}
