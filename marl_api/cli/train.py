"""`marl-train` (also `python -m marl_api.cli.train`): approximate multiagent policy iteration from
the command line (the paper's Fig. 7; `marl_api.training.loop`).

    marl-train                                  # the default run: 10x10 grid, 3 spiders, 6 flies
    marl-train problem=spiders_flies_small trainer=smoke   # two iterations on a 4x4 grid, in seconds
    marl-train policy=reformulated problem=team_game_ex5 ...
    marl-train -m trainer.seed=0,1,2            # a sweep, one run folder a job
    marl-train resume=checkpoints/<run>         # continue a run (folder or checkpoint file)

composes `configs/train.yaml` (groups `problem`, `policy`, `value`, `rollout`, `trainer`, `eval`,
`backend`: `backend=ray backend.address=<cluster>` runs the phases on Ray),
checks every value before any work (a bad one stops the command with a message naming its key),
and trains in the run folder `checkpoints/<name or date_time>`. `resume=` takes the run's own
config from its newest good checkpoint (or from `config.yaml` before the first one); overrides
given with it apply on top, except those that change the problem or the networks' shapes.
"""

from __future__ import annotations

import logging
import sys
from pathlib import Path

import hydra
from hydra import compose, initialize_config_dir
from hydra.core.global_hydra import GlobalHydra
from hydra.core.hydra_config import HydraConfig
from hydra.core.override_parser.overrides_parser import OverridesParser
from omegaconf import DictConfig, OmegaConf

from marl_api.cli import backend_schema, refused, schema, signals, train_schema
from marl_api.cli.signals import Stopped
from marl_api.cli.build import build_problem
from marl_api.cli.validate import ConfigError, check_eval, check_keys, check_problem, check_rollout, check_rollout_for
from marl_api.training import checkpoint, run_config, state
from marl_api.training.checkpoint import CheckpointError, WriteError
from marl_api.backends import BackendError
from marl_api.training.loop import TrainingDiverged, kept_checkpoint, train
from marl_api.training.run_lock import LOCK, RunLocked, run_lock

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
    "value.hidden",
)
GROUPS = ("problem", "policy", "value", "rollout", "trainer", "eval")
# Keys a resumed run keeps so that every iteration is evaluated on the same episodes and the run
# stays the run of its seed.
SAME_RUN_ON_RESUME = ("eval.episodes", "eval.seed", "eval.max_steps", "trainer.seed", "trainer.policy_episodes")


def run_dir(resume, name, now) -> str:
    """The Hydra run folder: the resumed run's, `checkpoints/<name>`, or `checkpoints/<now>`, claimed
    like `marl-eval`'s (`<now>_1` for a second run launched that second)."""
    if resume is not None:
        path = Path(resume)
        return refused.new_folder(str(path.parent if path.is_file() else path))
    if name is None:
        return refused.fresh_folder(str(Path("checkpoints") / now))
    return refused.new_folder(str(Path("checkpoints") / name))


OmegaConf.register_new_resolver("marl_run_dir", run_dir, replace=True)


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
    check_problem(cfg.problem)
    check_rollout(cfg.rollout)
    check_eval(cfg.eval, ["base"])
    train_schema.check_training(cfg)
    backend_schema.check_backend(cfg.backend)


def prepare(cfg: DictConfig):
    """The problem of `cfg`, every check done first."""
    validate(cfg)
    problem = build_problem(cfg.problem)
    check_rollout_for(problem, cfg.rollout)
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
    A key the run's config lacks (one added to marl_api after the run was written) takes its value
    in `composed`, this command's config, with a warning naming it; a problem key cannot."""
    cfg = OmegaConf.structured(train_schema.TrainConfig)
    cfg.problem = problem_node(container["problem"])
    cfg = OmegaConf.merge(cfg, {key: value for key, value in container.items() if key != "problem"})
    missing = sorted(OmegaConf.missing_keys(cfg))
    if any(key.startswith("problem.") for key in missing):
        raise ConfigError(f"resume: the run's problem record lacks {[k for k in missing if k.startswith('problem.')]}")
    if missing:
        log.warning(
            "resume: the run's config lacks %s (written by an older marl_api); they take this command's values", missing
        )
        for key in missing:
            OmegaConf.update(cfg, key, OmegaConf.select(composed, key))
    return cfg


def resumed_config(saved: DictConfig, composed: DictConfig, overrides: list[str]) -> DictConfig:
    """The run's config `saved`, with the command line's overrides (other than `resume`) applied
    from the composed config; a group choice, a key in `FIXED_ON_RESUME` or a change of a key in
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
    return cfg


def start(cfg: DictConfig, out_dir: Path, overrides: list[str]):
    """`(cfg, problem, run folder, trainer state)` for a new run or a resumed one."""
    if cfg.resume is None:
        problem = prepare(cfg)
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
    problem = prepare(run_cfg)
    for discarded in later:  # discard_newer=true, and every check passed
        discarded.unlink()
        log.warning("resume: discarded %s, newer than %s (discard_newer=true)", discarded, path.name)
    run_config.write(folder, run_cfg)
    trainer_state = state.fresh(problem, run_cfg) if saved is None else state.from_checkpoint(problem, run_cfg, saved)
    return run_cfg, problem, folder, trainer_state


def stop_early(asked: int, run_cfg: DictConfig) -> int | None:
    """`asked`, the iteration count this command was given, when it is fewer than the run's own
    (a resume: `resumed_config` keeps the run's); this command stops there. None otherwise."""
    return asked if asked < run_cfg.trainer.iterations else None


def is_new_run(folder: Path) -> bool:
    """True while `folder` holds no run yet (Hydra has made it for this command's log)."""
    return not (folder / "config.yaml").exists() and not checkpoint.checkpoints(folder)


def stopped_message(err: Stopped, folder: Path, iteration: int) -> str:
    """One line: which signal stopped the run, in which iteration, what it resumes from, and how."""
    return (
        f"marl-train: stopped by {err} during iteration {iteration}; {kept_checkpoint(folder)}; "
        f"go on with: marl-train resume={folder}"
    )


@hydra.main(config_path="../configs", config_name="train", version_base="1.3")
def main(cfg: DictConfig) -> None:
    """The console script, holding the run folder's lock (`run_lock`) throughout; a config,
    checkpoint, lock or divergence error exits with its message, and a launch refused before any
    work removes the folder it would have made. SIGINT and SIGTERM stop the run at once with one
    line saying where it stopped and how to resume it (exit status 128 + the signal's number)."""
    signals.stop_on_signals()
    hydra_cfg = HydraConfig.get()
    out_dir = Path(hydra_cfg.runtime.output_dir)
    made = [out_dir / name for name in (LOCK, "train.log") if not (out_dir / name).exists()]
    try:
        with run_lock(out_dir):
            new = is_new_run(out_dir)
            try:
                run_cfg, problem, folder, trainer_state = start(cfg, out_dir, list(hydra_cfg.overrides.task))
            except (ConfigError, CheckpointError):
                for path in made:  # this command's lock and log, in a folder that is not its own
                    path.unlink(missing_ok=True)
                if new:
                    refused.discard(out_dir)
                raise
            log.info("training on %r in %s", problem, folder)
            try:
                stop = stop_early(cfg.trainer.iterations, run_cfg)
                train(run_cfg, problem, folder, trainer_state, say=lambda text: print(text, flush=True), stop=stop)
            except Stopped as err:
                message = stopped_message(err, folder, trainer_state.iteration + 1)
                log.error("%s", message)
                print(message, file=sys.stderr, flush=True)
                raise SystemExit(err.exit_status()) from None
            except WriteError as err:
                err = WriteError(f"{err}; {kept_checkpoint(folder)}")
                log.error("%s", err)  # into train.log, while the folder exists
                raise err from None
            except (TrainingDiverged, BackendError) as err:
                log.error("%s", err)
                raise
    except (ConfigError, CheckpointError, TrainingDiverged, BackendError, RunLocked, WriteError) as err:
        raise SystemExit(f"marl-train: error: {err}") from None
    except Stopped as err:  # before the training started
        print(f"marl-train: stopped by {err} before the run started", file=sys.stderr, flush=True)
        raise SystemExit(err.exit_status()) from None


def console() -> None:
    """The console script `marl-train`: `main`, once the run folder that `name=` or `resume=`
    names can be made (Hydra makes it before `main` runs, and would fail with a traceback)."""
    given = {}
    for arg in sys.argv[1:]:
        key, _, value = arg.lstrip("+").partition("=")
        if key in ("name", "resume") and value not in ("", "null"):
            given[key] = value
    key = "resume" if "resume" in given else "name"
    try:
        if "name" in given and "resume" not in given:
            train_schema.check_name(given["name"].strip("'\""))
        refused.creatable(run_dir(given.get("resume"), given.get("name"), "now"), key, given.get(key))
    except (ValueError, ConfigError) as err:
        raise SystemExit(f"marl-train: error: {err}") from None
    main()


if __name__ == "__main__":
    console()
