"""Checkpoints of a training run (Stable-Baselines3's save and load).

`<run>/iter_0003.pt` is written at the end of iteration 3 and holds what iteration 4 needs to run
as if the process had never stopped (format `FORMAT`):

- `iteration`: the last completed iteration k; `config`: the composed config (a plain dict);
- `networks`: state dicts of `policy` (mu^{k+1}), `value` (J~_k) and `base` (mu^k; None while
  mu^k is the problem's heuristic), `optimizers`: those of `policy` and `value`;
- `generators`: the run's `seed`: every phase draws from a generator derived from (seed,
  iteration, phase) (`seeding`) and nothing from torch's global generator, so this is all the
  random state;
- `metrics`: one entry an iteration so far; `versions`: marl_api and torch;
- `checksum`: the SHA-256 of everything else (`digest`): a file whose bytes changed after it was
  written, in a weight as much as in the config, is refused by `load`, never used. The checksum
  detects accidents (a truncated copy, a flipped bit, an edit by hand); it is not a signature:
  whoever edits a file can write a matching checksum. What makes a checkpoint from someone else
  safe to load is that loading runs no code from it: `torch.load(weights_only=True)`, a config of
  plain data (no interpolations), and a problem record that only names a shipped family or a
  `Problem` subclass (`marl_api.problems.registry`).

A file of an older format, written before checksums, is refused unless the caller opts in
(`marl_api.trust`: `allow_unchecked=True`, or `MARL_API_ALLOW_UNCHECKED=1` for any command); a file that
says it is of that format but carries a checksum, the mark of the current one, is refused always.

A checkpoint is written to `iter_NNNN.tmp.pt` and renamed with `os.replace`, then `latest` (a text file
naming it) is replaced the same way, and only then are checkpoints beyond `keep_last` removed, so
the last good checkpoint never goes before the new one is complete. Everything loads with
`torch.load(weights_only=True)`.

The newest checkpoint of a run is the one with the highest iteration recorded inside it: a file's
name is not trusted (a renamed file is said to disagree with its content), and a name that is not a
regular file (a FIFO, a folder) is skipped with a warning, never opened.
"""

from __future__ import annotations

import errno
import hashlib
import logging
import os
import re
import shutil
from pathlib import Path

import torch

import marl_api
from marl_api import trust
from marl_api.catalogue import renamed_metrics
from marl_api.problems.registry import check_record
from marl_api.validation import ConfigError

log = logging.getLogger(__name__)

FORMAT = "marl_api.train/3"
UNCHECKED = "marl_api.train/2"  # the format before checksums: read only when the caller opts in (`marl_api.trust`)
KEYS = ("format", "iteration", "config", "networks", "optimizers", "generators", "metrics", "versions")
NAME = re.compile(r"^iter_(\d{4,})\.pt$")


class CheckpointError(RuntimeError):
    """A checkpoint that cannot be read (truncated, corrupt, or not a marl_api checkpoint)."""


class RefusedCheckpoint(CheckpointError):
    """A checkpoint that reads, but whose contents are refused: a problem record or config that is
    not plain data, a relabelled format, or a format without checksums not opted into. A run never
    falls back past one to an older checkpoint: the command stops, naming it."""


def checkpoint_name(iteration: int) -> str:
    return f"iter_{iteration:04d}.pt"


def versions() -> dict:
    return {"marl_api": marl_api.__version__, "torch": str(torch.__version__)}


def _feed(hasher, node) -> None:
    """Every value of a checkpoint's tree into `hasher`, in an order that does not depend on how
    the file was read: dicts by key, tensors by dtype, shape and bytes."""
    if isinstance(node, dict):
        hasher.update(b"{")
        for key in sorted(node, key=repr):
            _feed(hasher, key)
            _feed(hasher, node[key])
        hasher.update(b"}")
    elif isinstance(node, (list, tuple)):
        hasher.update(b"[")
        for value in node:
            _feed(hasher, value)
        hasher.update(b"]")
    elif isinstance(node, torch.Tensor):
        flat = node.detach().cpu().contiguous().reshape(-1)
        hasher.update(f"T{flat.dtype}{tuple(node.shape)}".encode())
        hasher.update(flat.view(torch.uint8).numpy().tobytes())
    else:
        hasher.update(f"{type(node).__name__}:{node!r};".encode())


def digest(state: dict) -> str:
    """The SHA-256 of a checkpoint's contents, its `checksum` entry left out."""
    hasher = hashlib.sha256()
    _feed(hasher, {key: value for key, value in state.items() if key != "checksum"})
    return hasher.hexdigest()


class WriteError(RuntimeError):
    """A run-folder file that could not be written (full disk, no permission, folder gone); the
    file it would have replaced is intact."""


def _cause(error: BaseException, folder: Path) -> str:
    if not folder.is_dir():
        return f"the folder {folder} no longer exists"
    if isinstance(error, OSError) and error.errno == errno.ENOSPC:
        return "the disk is full"
    if isinstance(error, OSError):
        return error.strerror or type(error).__name__
    free = shutil.disk_usage(folder).free
    first = str(error).strip().splitlines()[0] if str(error).strip() else type(error).__name__
    return f"{first} ({free / 2**20:.0f} MiB free on its disk)"  # torch's writer gives no errno


def write_error(path: Path, error: BaseException) -> WriteError:
    """The `WriteError` for `path`, which the file system refused with `error`."""
    return WriteError(f"could not write {path}: {_cause(error, Path(path).parent)}")


def write_atomic(path: Path, write) -> None:
    """`write(tmp_path)`, then rename over `path`; a `WriteError` naming `path` and the cause
    when the file system refuses, with the temporary file removed and `path` as it was."""
    tmp = path.with_name(f"{path.stem}.tmp{path.suffix}")  # the suffix kept: writers that pick the format by it
    try:
        write(tmp)
        os.replace(tmp, path)
    except (OSError, RuntimeError) as error:
        try:
            tmp.unlink(missing_ok=True)
        except OSError:
            pass
        raise write_error(path, error) from error


def save(run_dir: Path, state: dict, keep_last: int) -> Path:
    """Write `state` as the checkpoint of its iteration, point `latest` at it, rotate."""
    path = run_dir / checkpoint_name(state["iteration"])
    state = {**state, "checksum": digest(state)}
    write_atomic(path, lambda tmp: torch.save(state, tmp))
    write_atomic(run_dir / "latest", lambda tmp: tmp.write_text(path.name + "\n"))
    prune(run_dir, keep_last, state["iteration"])
    return path


def number(path: Path) -> int:
    """The iteration of a checkpoint file's name."""
    return int(NAME.match(path.name).group(1))


def prune(run_dir: Path, keep_last: int, iteration: int, say=log.debug) -> list[Path]:
    """Remove the checkpoints before the newest `keep_last` of iterations up to `iteration` (the
    run's current one), saying each with `say`; the removed files. Files of later iterations,
    unreadable ones that a resume skipped, are left for the run to overwrite: they never push a
    good checkpoint out."""
    removed = [p for p in checkpoints(run_dir) if number(p) <= iteration][:-keep_last]
    for old in removed:
        old.unlink()
        say(f"removed {old} (trainer.keep_last={keep_last} keeps the newest {keep_last})")
    return removed


def plain_config(node, path: Path, key: str = "config") -> None:
    """`RefusedCheckpoint` unless a checkpoint's config is plain data with no OmegaConf
    interpolation (`${...}`), which would run a resolver when the config is read."""
    if isinstance(node, dict):
        for name, value in node.items():
            if not isinstance(name, str):
                raise RefusedCheckpoint(f"checkpoint {path}: {key} has a key {name!r} that is not a string")
            plain_config(value, path, f"{key}.{name}")
    elif isinstance(node, list):
        for i, value in enumerate(node):
            plain_config(value, path, f"{key}[{i}]")
    elif isinstance(node, str):
        if "${" in node:
            raise RefusedCheckpoint(f"checkpoint {path}: {key}={node!r} is an interpolation, not plain data")
    elif node is not None and not isinstance(node, (bool, int, float)):
        raise RefusedCheckpoint(f"checkpoint {path}: {key} is a {type(node).__name__}, not plain data")


def load(path: Path, allow_unchecked: bool | None = None) -> dict:
    """The checkpoint at `path`, its metrics in this version's controller names
    (`marl_api.catalogue.renamed_metrics`); `CheckpointError` naming it when it is unreadable, not
    a regular file, edited after it was written, or of the format before checksums without
    `allow_unchecked` (None: the environment variable `MARL_API_ALLOW_UNCHECKED`)."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"checkpoint {path} is not a regular file")
    try:
        state = torch.load(path, weights_only=True, map_location="cpu")
    except Exception as error:  # torch raises RuntimeError, EOFError, UnpicklingError... on a bad file
        reason = str(error).strip().splitlines()[0] if str(error).strip() else type(error).__name__
        raise CheckpointError(f"checkpoint {path} is unreadable (truncated or corrupt): {reason}") from error
    if not isinstance(state, dict) or any(k not in state for k in KEYS) or state["format"] not in (FORMAT, UNCHECKED):
        raise CheckpointError(f"checkpoint {path} is not a {FORMAT} checkpoint")
    if state["format"] == UNCHECKED:
        if "checksum" in state:
            raise RefusedCheckpoint(
                f"checkpoint {path} says format {UNCHECKED} but carries a checksum, which only {FORMAT} has: "
                f"its format was relabelled"
            )
        if not trust.unchecked_allowed(allow_unchecked):
            raise RefusedCheckpoint(
                f"checkpoint {path} is of the format {UNCHECKED}, which has no checksum: its contents cannot be "
                f"verified; {trust.HOW}"
            )
        log.warning("checkpoint %s has no checksum (format %s): its contents cannot be verified", path, UNCHECKED)
    else:
        try:
            matches = state.get("checksum") == digest(state)
        except RecursionError:  # nested deeper than any checkpoint is
            raise RefusedCheckpoint(f"checkpoint {path} nests its contents too deeply to be one") from None
        if not matches:
            raise CheckpointError(
                f"checkpoint {path} is corrupt: its contents do not match the checksum written with it"
            )
    if not isinstance(state["iteration"], int) or isinstance(state["iteration"], bool):
        raise RefusedCheckpoint(f"checkpoint {path}: iteration is {state['iteration']!r}, not an integer")
    try:
        plain_config(state["config"], path)
        check_record(state["config"].get("problem"))
    except RecursionError:
        raise RefusedCheckpoint(f"checkpoint {path}: its config nests too deeply to be one") from None
    except ConfigError as err:
        raise RefusedCheckpoint(f"checkpoint {path}: its problem record is refused: {err}") from None
    if isinstance(state["metrics"], list):  # a run of an earlier version named its controllers otherwise
        state["metrics"] = [renamed_metrics(entry) for entry in state["metrics"]]
    return state


def checkpoints(run_dir: Path, say=log.warning) -> list[Path]:
    """The run's checkpoint files, by the iteration of their names; a name that is not a regular
    file is skipped, saying so, and never opened."""
    found = []
    for path in Path(run_dir).iterdir():
        if not NAME.match(path.name):
            continue
        if path.is_file():
            found.append(path)
        else:
            say(f"{path} is not a regular file; skipped")
    return sorted(found, key=number)


def newest_good(run_dir: Path, say=print, allow_unchecked: bool | None = None) -> tuple[Path, dict] | None:
    """The readable checkpoint of a run with the highest iteration recorded inside it, saying
    which files were skipped and why; a file whose name disagrees with its iteration ranks by its
    content, and `latest` naming another file is said too. A refused file (`RefusedCheckpoint`)
    stops the search unless a good checkpoint of a later iteration than its name says outranks it.
    `allow_unchecked`: as `load`'s."""
    good, refused = [], []
    for path in reversed(checkpoints(run_dir, say)):
        try:
            state = load(path, allow_unchecked)
        except RefusedCheckpoint as error:
            refused.append((path, error))
            continue
        except CheckpointError as error:
            say(f"{error}; falling back to an older checkpoint")
            continue
        if state["iteration"] != number(path):
            say(f"checkpoint {path} holds iteration {state['iteration']}, not the {number(path)} of its name")
        good.append((state["iteration"], state["iteration"] == number(path), path, state))
    best = max(good, key=lambda found: found[:2]) if good else None
    for path, error in refused:
        if best is None or number(path) >= best[0]:
            raise error
        say(f"{error}; a later good checkpoint, {best[2].name}, is used")
    if best is None:
        return None
    _, _, path, state = best
    latest = Path(run_dir) / "latest"
    if latest.is_file() and latest.read_text().strip() != path.name:
        say(f"{latest} names {latest.read_text().strip()!r}, but the newest good checkpoint is {path.name}")
    return path, state


def resolve(
    target: str | os.PathLike, say=print, allow_unchecked: bool | None = None
) -> tuple[Path, Path | None, dict | None]:
    """`(run_dir, checkpoint, state)` for a run folder or a checkpoint file.

    A folder gives its newest good checkpoint (None, None when it has none yet), saying which
    newer ones were unreadable; a file gives itself, and an unreadable file is a `CheckpointError`
    naming it: a checkpoint asked for by name is never swapped for another. `allow_unchecked`: as
    `load`'s."""
    target = Path(target)
    if target.is_dir():
        found = newest_good(target, say, allow_unchecked)
        return (target, *found) if found else (target, None, None)
    if not target.exists():
        raise FileNotFoundError(f"no run folder or checkpoint at {target}")
    return target.parent, target, load(target, allow_unchecked)


def newer(path: Path) -> list[Path]:
    """The checkpoints of `path`'s run folder after `path`."""
    return [p for p in checkpoints(path.parent) if NAME.match(path.name) and number(p) > number(path)]
