"""Setting up a training run, in the library: compose the trainer's config, check it, and start
a new run or resume one from its folder. `marl-train` (`marl_api.cli.train`) and `marl_api.train`
both call these; the loop itself is `marl_api.training.loop`.

`start` gives `(cfg, problem, run folder, trainer state)`: a new run's config as composed, or a
resumed run's own config (from its newest good checkpoint, or `config.yaml` before the first one)
with the command line's single-key overrides on top, except those that change the problem or the
networks' shapes (`FIXED_ON_RESUME`) or the episodes and seeds the run is measured on
(`SAME_RUN_ON_RESUME`).
"""

from __future__ import annotations

import logging
from pathlib import Path

import torch
from hydra import compose, initialize_config_dir
from hydra.core.global_hydra import GlobalHydra
from hydra.core.override_parser.overrides_parser import OverridesParser
from omegaconf import DictConfig, OmegaConf

from marl_api import devices
from marl_api.config import backend_schema, schema, train_schema
from marl_api.config.validate import (
    ConfigError,
    check_device,
    check_eval,
    check_keys,
    check_problem,
    check_rollout,
    check_rollout_for,
)
from marl_api.policies.entities import entity_layout
from marl_api.problems.registry import build_problem, problem_record
from marl_api.training import checkpoint, run_config, state
from marl_api.training.checkpoint import CheckpointError

log = logging.getLogger(__name__)
CONFIG_DIR = (Path(__file__).parent.parent / "configs").resolve()
schema.register()
train_schema.register()
backend_schema.register()
# Keys a resumed run may not change: its problem, and the shapes of its networks.
FIXED_ON_RESUME = (
    "problem",
    "policy.hidden",
    "policy.sharing",
    "policy.reformulated",
    "policy.view",
    "policy.heuristic_input",
    "policy.nearest",
    "value.hidden",
)
GROUPS = ("problem", "policy", "value", "rollout", "trainer", "eval")
# Keys a resumed run keeps so that every iteration is evaluated on the same episodes and the run
# stays the run of its seed.
SAME_RUN_ON_RESUME = ("eval.episodes", "eval.seed", "eval.max_steps", "trainer.seed", "trainer.policy_episodes")


def compose_training(name: str = "train", overrides: list[str] | None = None) -> DictConfig:
    """The trainer's config `configs/<name>.yaml` with `overrides`, composed in this process: in
    the running Hydra app (marl-bench), or on its own."""
    if GlobalHydra.instance().is_initialized():
        return compose(config_name=name, overrides=list(overrides or []))
    with initialize_config_dir(config_dir=str(CONFIG_DIR), version_base="1.3"):
        return compose(config_name=name, overrides=list(overrides or []))


def validate(cfg: DictConfig) -> None:
    """The checks that need no problem (keys, ranges, choices)."""
    check_keys(cfg)
    check_device(cfg.device, cpu_only(cfg))
    check_problem(cfg.problem)
    check_rollout(cfg.rollout)
    check_eval(cfg.eval, ["base"])
    train_schema.check_training(cfg)
    backend_schema.check_backend(cfg.backend)


def cpu_only(cfg: DictConfig) -> str | None:
    """What runs on the CPU whatever `device`: the Ray workers with `backend=ray`; None."""
    return "the Ray workers" if cfg.backend.name == "ray" else None


def run_device(cfg: DictConfig) -> torch.device:
    """Where the run's tensors live: `cfg.device`, the CPU for what `cpu_only` names."""
    return devices.resolve(cfg.device, cpu_only(cfg))


def prepare(cfg: DictConfig, problem=None):
    """The problem of `cfg` (built from `cfg.problem`, or `problem`, the object `marl_api.train` was
    given, whose record `cfg.problem` is) on the run's device, every check done first."""
    validate(cfg)
    problem = (build_problem(cfg.problem) if problem is None else problem).to(run_device(cfg))
    check_rollout_for(problem, cfg.rollout)
    if cfg.policy.view == "auto":
        cfg.policy.view = state.chosen_view(problem)
        log.info("policy.view=auto: %s", cfg.policy.view)
    if cfg.policy.view == "entities":
        entity_layout(problem, cfg.policy.nearest)  # a ConfigError when the problem describes no entities
    return problem


def problem_node(record: dict) -> DictConfig:
    """The config node of a problem record (a checkpoint's, or `problem_record`'s): on its
    family's schema, or untyped for a user's problem with `_target_`."""
    if "_target_" in record:
        return OmegaConf.create(record)
    problem_schema = schema.PROBLEM_SCHEMAS.get(record.get("name"), schema.ProblemConfig)
    return OmegaConf.merge(OmegaConf.structured(problem_schema), record)


def typed_config(container: dict, composed: DictConfig) -> DictConfig:
    """A saved config (a plain dict) back on its schemas, so that it is checked as when composed.
    A key the run's config lacks (one added to marl_api after the run was written) takes the value
    that reproduces the run (`state.BEFORE_THEY_EXISTED`), else its value in `composed`, this
    command's config, with a warning naming it; a problem key cannot."""
    cfg = OmegaConf.structured(train_schema.TrainConfig)
    cfg.problem = problem_node(container["problem"])
    cfg = OmegaConf.merge(cfg, {key: value for key, value in container.items() if key != "problem"})
    missing = sorted(OmegaConf.missing_keys(cfg))
    if any(key.startswith("problem.") for key in missing):
        raise ConfigError(f"resume: the run's problem record lacks {[k for k in missing if k.startswith('problem.')]}")
    if missing:
        log.warning(
            "resume: the run's config lacks %s (written by an older marl_api); they take the values that reproduce "
            "such a run where there are ones (%s), else this command's",
            missing,
            {key: value for key, value in state.BEFORE_THEY_EXISTED.items() if key in missing},
        )
        for key in missing:
            value = (
                state.BEFORE_THEY_EXISTED[key] if key in state.BEFORE_THEY_EXISTED else OmegaConf.select(composed, key)
            )
            OmegaConf.update(cfg, key, value)
    return cfg


def resumed_config(saved: DictConfig, composed: DictConfig, overrides: list[str]) -> DictConfig:
    """The run's config `saved`, with the command line's overrides (other than `resume`) applied
    from the composed config, and this command's `backend` and `device` (a run folder, which may come from
    someone else, never chooses the machines it runs on); a group choice, a key in `FIXED_ON_RESUME` or a change of a key in
    `SAME_RUN_ON_RESUME` is refused."""
    cfg = saved.copy()
    for override in OverridesParser.create().parse_overrides(overrides):
        key = override.key_or_group
        if key in ("resume", "discard_newer"):  # how to resume, not part of the run's config
            continue
        if key in GROUPS:
            raise ConfigError(
                f"resume: {key}={override.value()} chooses a config group; a resumed run keeps its "
                f"own config: override single keys (e.g. trainer.iterations=4)"
            )
        if any(key == fixed or key.startswith(fixed + ".") for fixed in FIXED_ON_RESUME):
            raise ConfigError(
                f"resume: {key} cannot change on resume (it changes the problem or the networks' "
                f"shapes); start a new run instead"
            )
        before, after = OmegaConf.select(saved, key), OmegaConf.select(composed, key)
        if key == "trainer.iterations" and isinstance(after, int) and isinstance(before, int) and after < before:
            log.info(
                "resume: this command stops after iteration %d; the run keeps trainer.iterations=%d", after - 1, before
            )
            continue  # `stop_early`: fewer iterations stop this command, never rewrite the run's config
        if key in SAME_RUN_ON_RESUME and after != before:
            raise ConfigError(
                f"resume: {key}={after} changes the run's {key}={before}: its learning curve would mix "
                f"evaluation episodes or seeds; evaluate a checkpoint elsewhere with marl-eval "
                f"checkpoint=, or start a new run"
            )
        OmegaConf.update(cfg, key, after, force_add=False)
    cfg.resume = None
    cfg.backend = composed.backend  # where this command runs, never what a run folder says (a cluster's address)
    cfg.device = composed.device  # the same: a run trained on a GPU resumes on a machine without one
    return cfg


def start(cfg: DictConfig, out_dir: Path, overrides: list[str], problem=None):
    """`(cfg, problem, run folder, trainer state)` for a new run or a resumed one. `problem`: the
    object to train (`marl_api.train`; None: the one `cfg.problem` describes), whose run a resumed
    folder must hold."""
    if cfg.resume is None:
        problem = prepare(cfg, problem)
        if checkpoint.checkpoints(out_dir):
            raise ConfigError(
                f"{out_dir} already holds a run: continue it with resume={out_dir}, or choose another name="
            )
        run_config.write(out_dir, cfg)
        return cfg, problem, out_dir, state.fresh(problem, cfg)
    check_keys(cfg)
    folder, path, saved = checkpoint.resolve(cfg.resume, say=log.warning)
    written = run_config.read(folder)  # refused when edited by hand, so that no edit is silently overwritten
    later = []
    if saved is None:
        if written is None:
            raise CheckpointError(f"resume={cfg.resume}: {folder} has no checkpoint and no config.yaml")
        log.info("resume: %s has no checkpoint yet; starting it from iteration 0", folder)
        run_cfg = typed_config(written, cfg)
    else:
        later = checkpoint.newer(path) if Path(cfg.resume).is_file() else []  # a folder's newer ones are unreadable
        if later and not cfg.discard_newer:
            raise ConfigError(
                f"resume={cfg.resume}: the run has newer checkpoints ({', '.join(p.name for p in later)}) "
                f"that going on from {path.name} would overwrite; resume the folder, or add "
                f"discard_newer=true to start again from {path.name}"
            )
        log.info("resume: from %s (iteration %d done)", path, saved["iteration"])
        run_cfg = typed_config(saved["config"], cfg)
    run_cfg = resumed_config(run_cfg, cfg, overrides)
    if problem is not None:
        theirs, record = problem_record(build_problem(run_cfg.problem)), problem_record(problem)
        if theirs != record:
            raise ConfigError(f"{folder} holds a run of the problem {theirs}, not of {record}: choose another run_dir")
    problem = prepare(run_cfg, problem)
    for discarded in later:  # discard_newer=true, and every check passed
        discarded.unlink()
        log.warning("resume: discarded %s, newer than %s (discard_newer=true)", discarded, path.name)
    run_config.write(folder, run_cfg)
    trainer_state = state.fresh(problem, run_cfg) if saved is None else state.from_checkpoint(problem, run_cfg, saved)
    return run_cfg, problem, folder, trainer_state


def stop_early(composed: DictConfig, overrides: list[str], run_cfg: DictConfig) -> int | None:
    """The iteration count `overrides` give (`trainer.iterations=<n>`) when it is fewer than the
    run's own (a resume: `resumed_config` keeps the run's), where this command stops; None when the
    overrides give none (the config's default is not a request) or not fewer."""
    given = any(o.split("=", 1)[0].lstrip("+~") == "trainer.iterations" for o in overrides)
    asked = composed.trainer.iterations
    return asked if given and asked < run_cfg.trainer.iterations else None


def is_new_run(folder: Path) -> bool:
    """True while `folder` holds no run yet (Hydra has made it for this command's log)."""
    return not (folder / "config.yaml").exists() and not checkpoint.checkpoints(folder)
