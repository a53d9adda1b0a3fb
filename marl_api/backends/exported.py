"""The policies of a `marl-export` folder (`marl_api.training.export`) as the rollout library's
policies: what an agent that deploys autonomous rollout (eq. 24) needs, read from the folder's
`torch.export` programs and `metadata.json`, or from those files' bytes (`export_files`: a machine
without the folder, such as a Ray actor on another node, loads the export from them).

- `base_policy`: mu^k, the `base_policy.pt2` program, or the problem's heuristic at iteration 0;
- `signaling_policy`: mu^{k+1}, each agent's argmax of its `signaling_agent_<l>.pt2` logits (on
  the reformulated input agent l reads the signaling controls of the agents before it), or the
  heuristic when the run kept it (metadata `signaling_policy`);
- `value`: J~_k from `value.pt2`, zero at terminal states; `terminal_cost`: the same, when the run
  ended its truncated rollouts with it, else None.

`export_catalogue` gives them as a controller catalogue (`marl_api.catalogue`), with their rollouts
by name, for `marl-eval export=<folder>`, the Ray agents and `marl_api.load`.

An export may come from someone else, so loading one runs nothing it holds: each program's archive
is read as a zip first and refused unless it holds only what `torch.export.save` writes for a plain
program (`load_program`: no pickled payload, no custom object, no code in its guards or shapes),
and `torch.load` is held to tensors while torch reads it. The checksums detect accidents, not an
author: they are not a signature.
"""

from __future__ import annotations

import contextlib
import hashlib
import io
import json
import logging
import os
import re
import zipfile
from pathlib import Path
from typing import Callable, NamedTuple

import torch

from marl_api import trust
from marl_api.problems.registry import build_problem
from marl_api.policies.networks import policy_features
from marl_api.catalogue import Catalogue
from marl_api.rollout.settings import present

log = logging.getLogger(__name__)


class Exported(NamedTuple):
    problem: object
    base_policy: Callable
    signaling_policy: Callable
    value: Callable | None
    terminal_cost: Callable | None
    metadata: dict


class ProgramPolicy:
    """`x -> long[B, m]` from a policy program `(features, valid) -> long[B, m]`."""

    def __init__(self, problem, program, inputs: dict):
        self.problem, self.program, self.inputs = problem, program, inputs

    def __call__(self, x: torch.Tensor, generator: torch.Generator | None = None) -> torch.Tensor:
        return self.program(policy_features(self.problem, x, **self.inputs), self.problem.control_mask(x))


class SignalingPolicy:
    """`x -> long[B, m]`: every agent's argmax of its signaling program's masked logits."""

    def __init__(self, problem, agents: list, inputs: dict, reformulated: bool):
        self.problem, self.agents = problem, agents
        self.inputs, self.reformulated = inputs, reformulated

    def __call__(self, x: torch.Tensor, generator: torch.Generator | None = None) -> torch.Tensor:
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
    """An export folder that cannot be used: missing, edited after export, of another format, or
    holding what a marl-export never writes."""


FORMAT = "marl_api.export/3"
# The formats from before checksums: loaded only when asked (`marl_api.trust`).
UNCHECKED_FORMATS = ("marl_api.export/1", "marl_api.export/2")

# What `torch.export.save` writes for a plain program, under the archive's one root folder.
ARCHIVE_FILE = re.compile(
    r"archive_format|archive_version|byteorder|\.data/version|\.data/serialization_id|models/model\.json"
    r"|data/sample_inputs/model\.pt|data/weights/(model_weights_config\.json|weight_\d+)"
    r"|data/constants/(model_constants_config\.json|tensor_\d+)"
)
ARCHIVE_REQUIRED = (
    "archive_format",
    "archive_version",
    "models/model.json",
    "data/sample_inputs/model.pt",
    "data/weights/model_weights_config.json",
    "data/constants/model_constants_config.json",
)
# The names a program's guards (Python that `ExportedProgram.module` runs) and its symbolic shapes
# (sympy expressions that loading evaluates) may hold: inputs' sizes, integers and their arithmetic.
GUARD_NAMES = {"L", "size", "stride", "storage_offset", "and", "or", "not", "True", "False"}
SHAPE_NAMES = {"Symbol", "Integer", "Add", "Mul", "positive", "integer", "True", "False"}
OPERATOR = re.compile(r"torch\.ops\.aten\.\w+\.\w+|_operator\.\w+")


def sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def metadata_digest(metadata: dict) -> str:
    """The SHA-256 of `metadata.json`'s contents, its `checksums` entry left out (keys sorted)."""
    rest = {key: value for key, value in metadata.items() if key != "checksums"}
    return sha256(json.dumps(rest, sort_keys=True, separators=(",", ":")).encode())


def verify(files: dict[str, bytes], metadata: dict, where: str, allow_unchecked: bool | None = None) -> None:
    """Every file of an export and its metadata against the checksums written with them;
    `ExportError` naming the first that changed, or an export of the current format without
    checksums, or of an unknown format. An export of a format from before checksums, which carries
    none, is refused unless `allow_unchecked` (None: `MARL_API_ALLOW_UNCHECKED`, `marl_api.trust`)."""
    form, sums = metadata.get("format"), metadata.get("checksums")
    if form in UNCHECKED_FORMATS and sums is None:
        if not trust.unchecked_allowed(allow_unchecked):
            raise ExportError(
                f"export {where} is of format {form}, from before checksums: its files cannot be verified; "
                f"export the run again, or if you trust where it came from, {trust.HOW}"
            )
        log.warning("export %s has no checksums (format %s): its files cannot be verified", where, form)
        return
    if form in UNCHECKED_FORMATS:
        raise ExportError(
            f"export {where}: metadata.json says format {form}, which has no checksums, yet it carries some: "
            f"its format was changed after export; export the run again"
        )
    if form != FORMAT:
        raise ExportError(f"export {where} is of format {form!r}, which this marl_api cannot read (it reads {FORMAT})")
    if not isinstance(sums, dict):
        raise ExportError(
            f"export {where} (format {FORMAT}) has no checksums: metadata.json was changed after export; "
            f"export the run again"
        )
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


def program_files(metadata: dict) -> list[str]:
    """The program files `metadata.json` names, each `<name>.pt2` in the folder itself; `ValueError`
    naming another."""
    files = []
    for name, spec in metadata["programs"].items():
        if not (re.fullmatch(r"\w+", name) and spec["file"] == f"{name}.pt2"):
            raise ValueError(f"program {name!r} is not a file <name>.pt2 of the folder: {spec['file']!r}")
        files.append(spec["file"])
    return files


def export_files(folder: Path) -> dict[str, bytes]:
    """`{file name: bytes}`: the files of the export folder `folder` that `load_export` reads
    (`metadata.json` and the programs); `ExportError` naming a missing or unreadable one."""
    folder = Path(folder)
    try:
        metadata = json.loads((folder / "metadata.json").read_text())
        names = ["metadata.json", *program_files(metadata)]
        return {name: (folder / name).read_bytes() for name in names}
    except OSError as err:
        raise ExportError(
            f"export {folder} is not a readable marl-export folder: {err.filename}: {err.strerror}"
        ) from None
    except (ValueError, KeyError, TypeError) as err:
        raise ExportError(f"export {folder}: metadata.json is not a marl-export's: {err!r}") from None


def unsafe_expression(text, names: set[str]) -> bool:
    """Whether `text` (code that torch evaluates) holds more than the names `names`, numbers,
    operators, brackets and quoted identifiers."""
    if not isinstance(text, str):
        return True
    bare = re.sub(r"'\w*'", "", text)
    return not re.fullmatch(r"[\w\s\[\]().,<>=!+\-*/%]*", bare) or not set(re.findall(r"\b[A-Za-z_]\w*", bare)) <= names


def entries(value):
    """Every `(key, value)` of the mappings in the JSON value `value`, at any depth."""
    if isinstance(value, dict):
        for key, item in value.items():
            yield key, item
            yield from entries(item)
    elif isinstance(value, list):
        for item in value:
            yield from entries(item)


def archive_refusal(data: bytes) -> str | None:
    """Why the program archive `data` is not one that `torch.export.save` writes for a plain
    program, or None: a file it does not write (a legacy pickled weights or constants `.pt`, extra
    files), a pickled payload, a constant that is not a tensor (a custom or opaque object), guards
    or symbolic shapes holding other code than size arithmetic, an operator outside aten."""
    with zipfile.ZipFile(io.BytesIO(data)) as archive:
        names = archive.namelist()
        root = names[0].split("/", 1)[0] if names else ""
        files = {}
        for entry in names:
            head, _, rest = entry.partition("/")
            if head != root or rest in files or not ARCHIVE_FILE.fullmatch(rest):
                return f"holds {entry}, which torch.export.save does not write for a plain program"
            files[rest] = entry
        missing = [name for name in ARCHIVE_REQUIRED if name not in files]
        if missing:
            return f"is not a torch.export archive (it lacks {missing[0]})"
        for folder, config, prefix in (
            ("data/weights", "model_weights_config.json", "weight_"),
            ("data/constants", "model_constants_config.json", "tensor_"),
        ):
            config = f"{folder}/{config}"
            for key, payload in json.loads(archive.read(files[config]))["config"].items():
                if payload.get("use_pickle") is not False:
                    return f"holds a pickled payload ({key} in {config})"
                path = payload.get("path_name")
                if not (isinstance(path, str) and re.fullmatch(prefix + r"\d+", path) and f"{folder}/{path}" in files):
                    return (
                        f"holds {key} ({path!r} in {config}), which is not a plain tensor (a custom or opaque object)"
                    )
        program = json.loads(archive.read(files["models/model.json"]))
        for guard in program.get("guards_code") or []:
            if unsafe_expression(guard, GUARD_NAMES):
                return f"has a guard that is not size arithmetic: {guard!r}"
        for key, value in entries(program):
            if key == "expr_str" and unsafe_expression(value, SHAPE_NAMES):
                return f"has a symbolic shape that is not integer arithmetic: {value!r}"
            if key == "target" and not (isinstance(value, str) and OPERATOR.fullmatch(value)):
                return f"calls {value!r}, which is not an aten operator"
    return None


@contextlib.contextmanager
def weights_only_loads():
    """While it runs, every `torch.load` unpickles only tensors and plain data, whatever its
    caller asks (`TORCH_FORCE_WEIGHTS_ONLY_LOAD=1`); the environment as it was afterwards."""
    keys = ("TORCH_FORCE_WEIGHTS_ONLY_LOAD", "TORCH_FORCE_NO_WEIGHTS_ONLY_LOAD")
    saved = {key: os.environ.pop(key, None) for key in keys}
    os.environ["TORCH_FORCE_WEIGHTS_ONLY_LOAD"] = "1"
    try:
        yield
    finally:
        for key, value in saved.items():
            if value is None:
                os.environ.pop(key, None)
            else:
                os.environ[key] = value


def load_program(data: bytes, name: str, where: str) -> torch.export.ExportedProgram:
    """The `torch.export` program of the file `name` (its bytes `data`) of the export `where`, once
    its archive holds only what a plain program's does (`archive_refusal`), loaded with
    `torch.load` held to tensors; `ExportError` naming the file otherwise, or if torch cannot load it."""
    try:
        refusal = archive_refusal(data)
    except (zipfile.BadZipFile, ValueError, KeyError, TypeError, AttributeError) as err:
        refusal = f"is not a torch.export archive ({' '.join(str(err).split())})"
    if refusal:
        raise ExportError(f"export {where}: {name} {refusal}; it was not loaded")
    with weights_only_loads():
        try:
            return torch.export.load(io.BytesIO(data))
        except Exception as err:
            raise ExportError(f"export {where}: {name} cannot be loaded: {' '.join(str(err).split())}") from None


def load_export(export: Path | dict[str, bytes], allow_unchecked: bool | None = None) -> Exported:
    """The problem and the policies of an export: its folder, or its files' bytes (`export_files`);
    an export of a format from before checksums only with `allow_unchecked`."""
    files = export if isinstance(export, dict) else export_files(export)
    where = "(files)" if isinstance(export, dict) else str(export)
    try:
        metadata = json.loads(files["metadata.json"])
        names = program_files(metadata)
    except (ValueError, KeyError, TypeError) as err:
        raise ExportError(f"export {where}: metadata.json is not a marl-export's: {err!r}") from None
    verify(files, metadata, where, allow_unchecked)
    try:
        problem = build_problem(metadata["problem"])
    except ValueError as err:
        raise ExportError(f"export {where}: metadata.json's problem cannot be built: {err}") from None
    programs = {
        spec: load_program(files[file], file, where).module() for spec, file in zip(metadata["programs"], names)
    }
    features = metadata["features"]
    inputs = {
        "view": features["view"],
        "heuristic_input": features["heuristic_input"],
        "nearest": features.get("nearest"),
    }
    base = (
        ProgramPolicy(problem, programs["base_policy"], inputs) if "base_policy" in programs else problem.base_policy()
    )
    agents = [programs[f"signaling_agent_{l}"] for l in range(metadata["num_agents"])]
    signaling = SignalingPolicy(problem, agents, inputs, metadata["controls"]["reformulated"])
    if metadata.get("signaling_policy") == "heuristic":  # the run kept the heuristic: its networks cost more
        signaling = problem.base_policy()
    value = ProgramValue(problem, programs["value"]) if "value" in programs else None
    return Exported(problem, base, signaling, value, value if metadata["terminal_cost"] else None, metadata)


def export_catalogue(
    export: Path | dict[str, bytes], rollout=None, given=None, allow_unchecked: bool | None = None
) -> Catalogue:
    """The controller catalogue (`marl_api.catalogue`) of an export, its folder or its files'
    bytes: the problem's heuristic mu^0, the exported base policy mu^k (`base`), the signaling
    networks (`policy`: mu^{k+1}, every agent its own network, or the heuristic when the run kept
    it) and J~ (`value`, the terminal cost when the run used it), with their rollouts: `autonomous`
    is what each deployed agent computes (eq. 24). The rollouts take the settings the export
    deploys with (its `metadata.json`'s `rollout`) when `rollout` is None; else `rollout`'s, but for
    the deployed keys outside `given` (None: `rollout` whole). An export from before checksums
    only with `allow_unchecked`."""
    exported = load_export(export, allow_unchecked)
    deployed = exported.metadata["rollout"]
    if rollout is None:
        settings = dict(deployed)
    else:
        kept = {} if given is None else {key: value for key, value in deployed.items() if key not in given}
        settings = {**present(rollout), **kept}
    source = {"export": "(files)" if isinstance(export, dict) else str(Path(export).resolve()), "rollout": settings}
    return Catalogue(
        exported.problem,
        settings,
        base=exported.base_policy if "base_policy" in exported.metadata["programs"] else None,  # None: mu^0
        policy=exported.signaling_policy,
        value=exported.value,
        terminal_cost=exported.terminal_cost,
        kind="export",
        iteration=exported.metadata["iteration"],
        source=source,
    )
