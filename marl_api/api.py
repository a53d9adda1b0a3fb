"""The trainer from Python: `marl_api.train(problem, run_dir, overrides)`,
`marl_api.export(checkpoint, out)` and `marl_api.load(path)`, a trained run's or an export's
controller catalogue (Stable-Baselines3's `PPO.load`).

The same loop, config, checks and run folder as `marl-train` (`marl_api.training.setup`), on a problem
object instead of a `problem` config group: the trainer's config is `configs/train.yaml` with
`overrides` (the command line's syntax, e.g. `["trainer=smoke", "trainer.iterations=3"]`), its
`problem` node the problem's record (`marl_api.problems.registry.problem_record`: a shipped family's
`config()`, or `_target_` and `config()` for a class of your own), so that the checkpoints rebuild
the problem and `marl-eval checkpoint=`, `marl-export` and a resume work on them as on any run. A
run folder that already holds checkpoints is resumed with the run's own config: its group choices
stay, the single-key `overrides` apply as `marl-train resume=` applies them (e.g.
`trainer.iterations=6` goes on), and a run of another problem is refused, naming both. Starting
and resuming are `marl-train`'s own (`marl_api.training.setup.start`, given the problem object).
"""

from __future__ import annotations

import contextlib
import ctypes
import fcntl
import glob
import importlib.util
import json
import logging
import os
import shutil
import tempfile
from pathlib import Path


from marl_api.backends.exported import export_catalogue
from marl_api.catalogue import Catalogue
from marl_api.problems.registry import problem_record
from marl_api.training.setup import GROUPS, compose_training, problem_node, start, stop_early
from marl_api.config.validate import ConfigError
from marl_api.training import checkpoint, loop
from marl_api.training.export import export_run
from marl_api.training.checkpoint import CheckpointError
from marl_api.training.load import checkpoint_catalogue, trained
from marl_api.training.run_lock import LOCK, locked_by, run_lock

log = logging.getLogger(__name__)

AT_FDCWD, RENAME_EXCHANGE = -100, 2  # renameat2(2): the working folder, swap the two paths


def train(problem, run_dir, overrides=(), say=print, device=None) -> list[dict]:
    """Approximate multiagent policy iteration on `problem` in `run_dir`; the metrics of every
    iteration done (one dict an iteration, as `metrics.jsonl` holds them). `device`: where it runs
    (`marl_api.devices`: auto, cpu, cuda, cuda:N; None: the config's `device`, auto)."""
    overrides = list(overrides) + ([] if device is None else [f"device={device}"])
    chosen = [
        o
        for o in overrides
        if o.split("=")[0].lstrip("+~") in ("problem", "resume", "name") or o.lstrip("+~").startswith("problem.")
    ]
    if chosen:
        raise ConfigError(
            f"{chosen}: the problem is the object given to train(), and the run folder is run_dir; "
            f"leave problem, resume and name out of the overrides"
        )
    cfg = composed = compose_training("train", overrides)
    cfg.problem = problem_node(problem_record(problem))
    run_dir = Path(run_dir)
    existed = run_dir.exists()
    with run_lock(run_dir):
        given = overrides
        if checkpoint.checkpoints(run_dir):  # a folder that holds a run goes on with it, keeping its groups
            cfg.resume = str(run_dir)
            given = [o for o in overrides if o.split("=")[0].lstrip("+~") not in GROUPS]
        try:
            cfg, problem, _, trainer_state = start(cfg, run_dir, given, problem)
        except (ConfigError, CheckpointError):
            if not existed:
                shutil.rmtree(run_dir, ignore_errors=True)
            raise
        stop = stop_early(composed, overrides, cfg)
        with train_log(run_dir):
            return loop.train(cfg, problem, run_dir, trainer_state, say, stop=stop)


@contextlib.contextmanager
def train_log(run_dir: Path):
    """`<run_dir>/train.log` as `marl-train` writes it (its lines and format) for the block: the
    library's INFO lines and everything above. Warnings still reach stderr where the program has
    no logging of its own (as they did before the file's handler was added)."""
    library = logging.getLogger("marl_api")
    handlers = [logging.FileHandler(run_dir / "train.log")]
    handlers[0].setFormatter(logging.Formatter("[%(asctime)s][%(name)s][%(levelname)s] - %(message)s"))
    handlers[0].setLevel(logging.INFO)
    if not logging.getLogger().handlers:
        handlers.append(logging.StreamHandler())
        handlers[1].setLevel(logging.WARNING)
    level = library.level
    if library.getEffectiveLevel() > logging.INFO:
        library.setLevel(logging.INFO)
    for handler in handlers:
        library.addHandler(handler)
    try:
        yield
    finally:
        for handler in handlers:
            library.removeHandler(handler)
            handler.close()
        library.setLevel(level)


# The file that marks a folder as a `marl-export`'s temporary one (`.<out>.marl-export-<pid>-<random>`
# beside `out`): its writer holds an `flock` on it while it lives, so a folder whose marker is free
# is a killed export's leftover, which the next export into `out` removes.
MARKER = ".marl-export-temporary"


def holds_run(folder: Path) -> str | None:
    """What makes `folder` no place for an export, or None: a command's lock held by a running
    process, checkpoints, `latest`, or a run's lock."""
    lock = folder / LOCK
    holder = locked_by(lock)
    if holder:
        return f"in use by the running {holder}"
    try:
        latest = folder / "latest"
        names_checkpoint = latest.is_file() and checkpoint.NAME.match(latest.read_text(errors="replace").strip())
        if names_checkpoint or any(checkpoint.NAME.match(p.name) for p in folder.iterdir()):
            return "a run folder (it holds checkpoints)"
        if lock.is_file() and lock.read_text(errors="replace").split()[1:2] == ["marl-train"]:
            return f"a run folder (it holds marl-train's {LOCK})"
    except OSError:  # a folder this user cannot list holds none of theirs
        pass
    return None


def check_out(out: Path, replace: bool) -> None:
    """`ConfigError` unless an export may be written to `out`: not inside a run folder; empty, or
    with `replace` an export that holds no run folder."""
    full = out.exists() and (not out.is_dir() or any(out.iterdir()))
    if full and not replace:
        raise ConfigError(f"out={out} is not an empty folder: choose another, or replace=true to replace it whole")
    for folder in out.resolve().parents:
        what = holds_run(folder)
        if what:
            raise ConfigError(
                f"out={out} lies inside {folder}, {what}: write exports outside runs, e.g. exports/<name>"
            )
    if not full:
        return
    for folder in (out, *(p for p in out.rglob("*") if p.is_dir())) if out.is_dir() else ():
        what = holds_run(folder)
        if what:
            where = "is" if folder == out else f"holds {folder},"
            raise ConfigError(f"out={out} {where} {what}: replace=true replaces only an export")
    try:
        form = json.loads((out / "metadata.json").read_text()).get("format")
    except (OSError, ValueError, AttributeError):
        form = None
    if not (isinstance(form, str) and form.startswith("marl_api.export/")):
        raise ConfigError(
            f"out={out} is not a marl-export folder (it has no export's metadata.json): replace=true replaces "
            f"only an export; choose another out, or remove {out} yourself"
        )


@contextlib.contextmanager
def temporary_folder(out: Path):
    """A new hidden folder beside `out`, marked as this command's and held (`MARKER`) while the
    block runs, then removed; `ConfigError` naming the process if another `marl-export` is writing
    `out`. The leftovers of killed exports into `out` are removed first."""
    out.parent.mkdir(parents=True, exist_ok=True)
    folder = Path(tempfile.mkdtemp(prefix=f".{out.name}.marl-export-{os.getpid()}-", dir=out.parent))
    descriptor = os.open(folder / MARKER, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        fcntl.flock(descriptor, fcntl.LOCK_EX | fcntl.LOCK_NB)  # a new file: free
        os.pwrite(descriptor, f"{os.getpid()} marl-export writes {out.name} here\n".encode(), 0)
        for other in out.parent.glob(f".{glob.escape(out.name)}.marl-export-*"):
            if other == folder or not (other / MARKER).is_file():
                continue
            holder = locked_by(other / MARKER)
            if holder:
                raise ConfigError(f"out={out} is being written by another {holder}; wait for it to end")
            shutil.rmtree(other)
        yield folder
    finally:
        shutil.rmtree(folder, ignore_errors=True)
        os.close(descriptor)


def swap(fresh: Path, out: Path) -> None:
    """Put the folder `fresh` at `out` in one step, `out`'s old folder at `fresh` if there is one:
    at any moment `out` is the old folder or the new."""
    if not out.exists() or not any(out.iterdir()):
        os.replace(fresh, out)  # onto nothing or an empty folder: one rename
        return
    renameat2 = getattr(ctypes.CDLL(None, use_errno=True), "renameat2", None)
    if renameat2 is None:
        raise ConfigError(
            f"replace=true needs an atomic swap of two folders (Linux's renameat2), which this system lacks: "
            f"remove out={out} yourself and export again"
        )
    if renameat2(AT_FDCWD, os.fsencode(fresh), AT_FDCWD, os.fsencode(out), RENAME_EXCHANGE) != 0:
        error = ctypes.get_errno()
        raise OSError(error, f"cannot swap {fresh} and {out}: {os.strerror(error)}")


def export(target, out, format: str = "torch", replace: bool = False) -> dict:
    """`marl-export` from Python: the run or checkpoint `target` as `torch.export` programs and
    `metadata.json` in the folder `out` (`format="onnx"`: also ONNX files); the metadata, with the
    checkpoint file it came from under `checkpoint`. A non-empty `out` is refused unless
    `replace` and it is an export, which is then replaced whole; a run folder, or a folder inside
    or holding one, is refused. The export is written in a hidden folder beside `out`, marked as
    this command's (a second export into `out` meanwhile is refused), and swapped in at once, so
    that `out` is always the old export or the new one, and a failed export leaves the old."""
    if format not in ("torch", "onnx"):
        raise ConfigError(f"format must be 'torch' or 'onnx', got {format!r}")
    if format == "onnx" and not all(importlib.util.find_spec(m) for m in ("onnx", "onnxscript")):
        raise ConfigError(
            "format=onnx needs the onnx and onnxscript packages (pip install onnx onnxscript); "
            "format=torch needs nothing more"
        )
    out = Path(out)
    check_out(out, replace)
    _, path, saved = checkpoint.resolve(target, say=log.warning)
    if saved is None:
        raise ConfigError(f"checkpoint={target}: the run has no checkpoint yet")
    run = trained(saved)
    with temporary_folder(out) as folder:
        metadata = export_run(
            run.problem, run.policy_net, run.base, run.value_net, saved, folder / "export", onnx=format == "onnx"
        )
        check_out(out, replace)  # again: another export may have finished into `out` while this one ran
        swap(folder / "export", out)
    return {**metadata, "checkpoint": str(path)}


def load(path, rollout=None, allow_unchecked: bool | None = None, device="auto") -> Catalogue:
    """The controller catalogue (`marl_api.catalogue.Catalogue`) of a run folder (its newest good
    checkpoint), a checkpoint file or a `marl-export` folder: its `problem`, `heuristic` mu^0,
    `base` mu^k, `policy` mu^{k+1}, `value` J~_k, and its controllers by name
    (`catalogue["autonomous"]`, `catalogue.controllers(names)`), whose rollouts take the run's own
    rollout settings (an export's: those it deploys with) but for the keys of the mapping `rollout`
    (e.g. `{"samples": 4}`). Loading is the commands' own: a checkpoint with
    `torch.load(weights_only=True)` and its checksum, an export's programs once their archives hold
    nothing but a plain program's and their checksums match; a file of a format from before
    checksums only with `allow_unchecked` (None: `MARL_API_ALLOW_UNCHECKED`, `marl_api.trust`). A
    checkpoint's problem and networks go to `device` (`marl_api.devices`: auto, cpu, cuda, cuda:N);
    an export's programs run on the CPU."""
    path = Path(path)
    given = None if rollout is None else frozenset(rollout)
    if (path / "metadata.json").is_file():  # a marl-export folder (a run folder holds none)
        return export_catalogue(path, rollout, given, allow_unchecked)
    return checkpoint_catalogue(path, rollout, given, allow_unchecked, device)
