"""The trainer from Python: `marl_api.train(problem, run_dir, overrides)` and
`marl_api.export(checkpoint, out)`.

The same loop, config, checks and run folder as `marl-train` (`marl_api.cli.train`), on a problem
object instead of a `problem` config group: the trainer's config is `configs/train.yaml` with
`overrides` (the command line's syntax, e.g. `["trainer=smoke", "trainer.iterations=3"]`), its
`problem` node the problem's record (`marl_api.problems.registry.problem_record`: a shipped family's
`config()`, or `_target_` and `config()` for a class of your own), so that the checkpoints rebuild
the problem and `marl-eval checkpoint=`, `marl-export` and a resume work on them as on any run. A
run folder that already holds checkpoints is resumed with the run's own config: its group choices
stay, the single-key `overrides` apply as `marl-train resume=` applies them (e.g.
`trainer.iterations=6` goes on), and a run of another problem is refused, naming both.
"""

from __future__ import annotations

import importlib.util
import logging
import os
import shutil
from pathlib import Path

from omegaconf import OmegaConf

from marl_api.problems.registry import build_problem, problem_record
from marl_api.cli.train import GROUPS, compose_training, problem_node, resumed_config, typed_config, validate
from marl_api.cli.validate import ConfigError, check_rollout_for
from marl_api.training import checkpoint, loop, state
from marl_api.training.export import export_run
from marl_api.training.checkpoint import CheckpointError
from marl_api.training.load import trained
from marl_api.training.run_lock import run_lock

log = logging.getLogger(__name__)


def train(problem, run_dir, overrides=(), say=print) -> list[dict]:
    """Approximate multiagent policy iteration on `problem` in `run_dir`; the metrics of every
    iteration done (one dict an iteration, as `metrics.jsonl` holds them)."""
    overrides = list(overrides)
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
    record = problem_record(problem)
    cfg = compose_training("train", overrides)
    cfg.problem = problem_node(record)
    validate(cfg)
    check_rollout_for(problem, cfg.rollout)
    run_dir = Path(run_dir)
    existed = run_dir.exists()
    with run_lock(run_dir):
        try:
            saved = checkpoint.resolve(run_dir, say=say)[2] if checkpoint.checkpoints(run_dir) else None
            if saved is None:
                trainer_state = state.fresh(problem, cfg)
            else:
                theirs = problem_record(build_problem(saved["config"]["problem"]))
                if theirs != record:
                    raise ConfigError(
                        f"{run_dir} holds a run of the problem {theirs}, not of {record}: choose another run_dir"
                    )
                keys = [o for o in overrides if o.split("=")[0].lstrip("+~") not in GROUPS]  # the run keeps its groups
                cfg = resumed_config(typed_config(saved["config"], cfg), cfg, keys)
                trainer_state = state.from_checkpoint(problem, cfg, saved)
        except (ConfigError, CheckpointError):
            if not existed:
                shutil.rmtree(run_dir, ignore_errors=True)
            raise
        checkpoint.write_atomic(run_dir / "config.yaml", lambda tmp: tmp.write_text(OmegaConf.to_yaml(cfg)))
        return loop.train(cfg, problem, run_dir, trainer_state, say)


def export(target, out, format: str = "torch", replace: bool = False) -> dict:
    """`marl-export` from Python: the run or checkpoint `target` as `torch.export` programs and
    `metadata.json` in the folder `out` (`format="onnx"`: also ONNX files); the metadata, with the
    checkpoint file it came from under `checkpoint`. A non-empty `out` is refused unless
    `replace`, and then replaced whole: the export is written beside it and swapped in, so no file
    of an older export stays and a failed export leaves the old one."""
    if format not in ("torch", "onnx"):
        raise ConfigError(f"format must be 'torch' or 'onnx', got {format!r}")
    if format == "onnx" and not all(importlib.util.find_spec(m) for m in ("onnx", "onnxscript")):
        raise ConfigError(
            "format=onnx needs the onnx and onnxscript packages (pip install onnx onnxscript); "
            "format=torch needs nothing more"
        )
    out = Path(out)
    if out.exists() and (not out.is_dir() or any(out.iterdir())) and not replace:
        raise ConfigError(f"out={out} is not an empty folder: choose another, or replace=true to replace it whole")
    _, path, saved = checkpoint.resolve(target, say=log.warning)
    if saved is None:
        raise ConfigError(f"checkpoint={target}: the run has no checkpoint yet")
    run = trained(saved)
    fresh = out.with_name(out.name + ".exporting")
    shutil.rmtree(fresh, ignore_errors=True)
    try:
        metadata = export_run(run.problem, run.policy_net, run.base, run.value_net, saved, fresh, onnx=format == "onnx")
    except BaseException:
        shutil.rmtree(fresh, ignore_errors=True)
        raise
    if out.exists():
        old = out.with_name(out.name + ".replaced")
        shutil.rmtree(old, ignore_errors=True)
        os.replace(out, old)
        os.replace(fresh, out)
        if old.is_dir():
            shutil.rmtree(old)
        else:
            old.unlink()
    else:
        os.replace(fresh, out)
    return {**metadata, "checkpoint": str(path)}
