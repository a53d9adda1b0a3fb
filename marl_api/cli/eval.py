"""`marl-eval` (also `python -m marl_api.cli.eval`): paired evaluation of controllers from the
command line.

    marl-eval problem=spiders_flies_grid controllers=[base,base_multiagent,base_standard] eval.episodes=1000 eval.seed=0

composes `configs/eval.yaml` (groups `problem`, `rollout`, `eval`), checks every value, builds
the problem and the controllers, evaluates them on the same `eval.episodes` initial states and
disturbance streams, prints the table and writes `eval.json` in the Hydra run folder, which it
holds throughout (`marl_api.training.run_lock`: a second command into it is refused at once). The
controllers come by name from a controller catalogue (`marl_api.catalogue`): of the problem alone
(its heuristic is the base policy), with `checkpoint=<run or file>` of a trained run
(`marl_api.training.load.checkpoint_catalogue`), with `export=<marl-export folder>` of what a run
deployed (`marl_api.backends.exported.export_catalogue`). A bad value, or a controller name of an
earlier version, stops the command before any work with a message that names its key.

    marl-eval problem=pursuit env=pettingzoo controllers=[base,base_multiagent,autonomous_base] eval.max_steps=500

plays the episodes in PettingZoo's `pursuit_v5` itself (`marl_api.pettingzoo.evaluate`):
the controllers decide from the model's copy of each state and act in the environment; the table
gives PettingZoo's episode reward, the evaders caught and the steps to catch all.
"""

from __future__ import annotations

import importlib
import json
import logging
from pathlib import Path

import hydra
import torch
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig, OmegaConf

from marl_api import devices
from marl_api.backends.exported import export_catalogue
from marl_api.catalogue import Catalogue, check_names
from marl_api.cli import refused, signals
from marl_api.config import schema
from marl_api.config.validate import (
    ConfigError,
    check_device,
    check_env,
    check_eval,
    check_keys,
    check_problem,
    check_rollout,
)
from marl_api.evaluation import InitialStates, evaluate
from marl_api.problems import Pursuit
from marl_api.problems.registry import build_problem
from marl_api.training.checkpoint import CheckpointError, WriteError, write_atomic
from marl_api.training.run_lock import RunLocked, held

log = logging.getLogger(__name__)
schema.register()


def source_kind(cfg: DictConfig) -> str:
    """The kind of catalogue the controllers come from (`marl_api.catalogue.KINDS`)."""
    return "checkpoint" if cfg.checkpoint is not None else "export" if cfg.export is not None else "problem"


def validate(cfg: DictConfig) -> None:
    """Every check that needs no problem: keys, ranges, controller names (a name of an earlier
    version is refused naming the one it is now; on a problem alone, a controller of a trained
    policy is refused)."""
    check_keys(cfg)
    if cfg.checkpoint is not None and cfg.export is not None:
        raise ConfigError(f"checkpoint={cfg.checkpoint} and export={cfg.export}: give one source of controllers")
    check_names(cfg.controllers, source_kind(cfg))
    check_device(cfg.device, cpu_only(cfg))
    check_rollout(cfg.rollout)
    check_eval(cfg.eval, cfg.controllers)
    check_env(cfg.env, cfg.controllers)
    if cfg.checkpoint is None and cfg.export is None:
        check_problem(cfg.problem)


def cpu_only(cfg: DictConfig) -> str | None:
    """What runs on the CPU whatever `device`: an export's programs, PettingZoo's episodes; None."""
    if cfg.export is not None:
        return "an export's programs"
    return "PettingZoo's episodes" if cfg.env == "pettingzoo" else None


def eval_device(cfg: DictConfig) -> torch.device:
    """Where the episodes run: `cfg.device`, the CPU for what `cpu_only` names."""
    return devices.resolve(cfg.device, cpu_only(cfg))


def checkpoint_catalogue(checkpoint: str, rollout, given=None, device="cpu") -> Catalogue:
    """The catalogue of a trained run, from the trainer's loader; with `given` (the rollout keys
    set on the command line) its rollouts take the run's own rollout settings but for those keys."""
    try:
        load = importlib.import_module("marl_api.training.load")
    except ModuleNotFoundError as err:
        raise ConfigError(
            f"checkpoint={checkpoint!r} needs the trainer (marl_api.training.load), which is not installed: {err}"
        ) from err
    return load.checkpoint_catalogue(checkpoint, rollout, given, device=device)


def exported_catalogue(folder: str, rollout, given=frozenset()) -> Catalogue:
    """The catalogue of a `marl-export` folder, one clear error if it is not one. The rollouts
    take the settings the export deploys with (its `metadata.json`'s `rollout`), but for the keys
    of `given`, those set on the command line, which take `rollout`'s."""
    try:
        return export_catalogue(Path(folder), rollout, given)
    except (OSError, ValueError, KeyError, RuntimeError) as err:
        raise ConfigError(f"export={folder} is not a readable marl-export folder: {err}") from None


def pettingzoo_evaluator(problem):
    """`marl_api.pettingzoo.evaluate.evaluate_in_env`, for `env=pettingzoo`: the problem must be
    pursuit (PettingZoo's `pursuit_v5`) and PettingZoo installed."""
    if not isinstance(problem, Pursuit):
        raise ConfigError(f"env=pettingzoo plays PettingZoo's pursuit_v5 and needs problem=pursuit, got {problem!r}")
    try:
        module = importlib.import_module("marl_api.pettingzoo.evaluate")
    except ModuleNotFoundError as err:
        raise ConfigError(
            f"env=pettingzoo needs PettingZoo's SISL environments: pip install 'marl_api[pettingzoo]' ({err})"
        ) from err
    return module.evaluate_in_env


def build_states(initial_states: InitialStates, names) -> torch.Tensor:
    """The states the controllers are built from (`Catalogue.controllers`): the first batch of
    `initial_states`, all of them when it is the only one; beyond one, with `optimal` (which solves
    the problem from them), the distinct states of every batch."""
    batches = iter(initial_states)
    states = next(batches)
    if "optimal" in names:
        for batch in batches:
            states = torch.unique(torch.cat([states, batch]), dim=0)
    return states


def prepare(cfg: DictConfig, given=None) -> tuple:
    """`(problem, controllers, initial_states, source)` for `cfg`, every check done first;
    `initial_states`: the `eval.episodes` states, as `InitialStates` (drawn a batch at a time);
    `source` (None without a checkpoint or an export): the checkpoint file used and the newer ones
    skipped, or the export folder, and the rollout settings. `given`, the rollout keys set on the
    command line, keep their values; the others come from the run or the export evaluated (None: a
    checkpoint's rollouts take `cfg.rollout` whole, an export's its own settings whole)."""
    validate(cfg)
    names = list(cfg.controllers)
    if cfg.checkpoint is not None:
        log.info("controllers and problem from checkpoint %s (the problem group is not used)", cfg.checkpoint)
        catalogue = checkpoint_catalogue(cfg.checkpoint, cfg.rollout, given, eval_device(cfg))
    elif cfg.export is not None:
        log.info("controllers and problem from export %s (the problem group is not used)", cfg.export)
        catalogue = exported_catalogue(cfg.export, cfg.rollout, given or frozenset())
    else:
        catalogue = Catalogue(build_problem(cfg.problem).to(eval_device(cfg)), cfg.rollout)
    problem = catalogue.problem
    if cfg.env == "pettingzoo":
        pettingzoo_evaluator(problem)
    initial_states = InitialStates(problem, cfg.eval.episodes, cfg.eval.seed)
    states = build_states(initial_states, names) if "optimal" in names else None
    controllers = catalogue.controllers(names, states, seed=cfg.eval.seed)
    return problem, controllers, initial_states, catalogue.source


def run(cfg: DictConfig, out_dir: Path, given=None):
    """Evaluate (on the model, or in PettingZoo with `env=pettingzoo`), print the table and write
    `out_dir/eval.json` (whole or not at all: a `WriteError` names the file and the cause); the
    report is an `EvaluationReport` or an `EnvReport`."""
    if cfg.threads < 0:
        raise ConfigError(f"threads must be an integer >= 0, got {cfg.threads!r}")
    if cfg.threads > 0:
        torch.set_num_threads(cfg.threads)
    problem, controllers, initial_states, source = prepare(cfg, given)
    log.info(
        "evaluating %s on %r (env=%s), %d episodes, seed %d",
        list(controllers),
        problem,
        cfg.env,
        cfg.eval.episodes,
        cfg.eval.seed,
    )
    if cfg.env == "pettingzoo":
        if cfg.eval.max_steps < problem.max_cycles:
            log.warning(
                "episodes stop after eval.max_steps=%d steps, before PettingZoo's max_cycles=%d; "
                "set eval.max_steps=%d to play them to the end",
                cfg.eval.max_steps,
                problem.max_cycles,
                problem.max_cycles,
            )
        report = pettingzoo_evaluator(problem)(
            problem,
            controllers,
            cfg.eval.episodes,
            seed=cfg.eval.seed,
            max_steps=cfg.eval.max_steps,
            reference=cfg.eval.reference,
        )
    else:
        report = evaluate(
            problem,
            controllers,
            initial_states,
            max_steps=cfg.eval.max_steps,
            seed=cfg.eval.seed,
            reference=cfg.eval.reference,
        )
    print(report.table(), flush=True)
    path = out_dir / "eval.json"
    data = report.to_json(problem.config())
    if source is not None:  # the checkpoint file (and the newer ones skipped as unreadable) or the export
        data["source"] = source
    write_atomic(path, lambda tmp: tmp.write_text(json.dumps(data, indent=2) + "\n"))
    log.info("wrote %s", path)
    return report


def own_controllers(cfg: DictConfig, overrides) -> None:
    """With `checkpoint=` or `export=` and no `controllers` on the command line, the source's own
    set (`CHECKPOINT_DEFAULT`, `EXPORT_DEFAULT`) in place of the config's."""
    if any(o.split("=", 1)[0].lstrip("+~") == "controllers" for o in overrides):
        return
    if cfg.checkpoint is not None:
        cfg.controllers = list(CHECKPOINT_DEFAULT)
    elif cfg.export is not None:
        cfg.controllers = list(EXPORT_DEFAULT)


# What `marl-eval checkpoint=<run>` evaluates unless told: mu^0 and its rollout, the run's base
# mu^k and its distilled mu^{k+1}, the rollout of mu^{k+1} and autonomous rollout with it as signal.
CHECKPOINT_DEFAULT = ("heuristic", "heuristic_multiagent", "base", "policy", "policy_multiagent", "autonomous")
# What `marl-eval export=<folder>` evaluates unless told: the policies it deploys and autonomous
# rollout with either signaling policy.
EXPORT_DEFAULT = ("heuristic", "base", "policy", "autonomous", "autonomous_base")


def rollout_keys_given(overrides, rollout=()) -> frozenset:
    """The `rollout` keys set on the command line (`rollout.samples=4` gives `samples`; a group
    choice, `rollout=<file>`, gives them all)."""
    keys = [override.split("=", 1)[0].lstrip("+~") for override in overrides]
    if "rollout" in keys:
        return frozenset(rollout)
    return frozenset(key.split(".", 1)[1] for key in keys if key.startswith("rollout."))


@hydra.main(config_path="../configs", config_name="eval", version_base="1.3")
def main(cfg: DictConfig) -> None:
    """The console script: `run` in the Hydra run folder, holding its lock (taken before Hydra
    wrote there: `hydra.callbacks.run_lock`); a bad config or an unreadable or missing checkpoint
    exits with its message and leaves nothing, a folder held by another command or an `eval.json`
    the file system refuses with one line."""
    log.debug("config:\n%s", OmegaConf.to_yaml(cfg))
    out_dir = Path(HydraConfig.get().runtime.output_dir)
    try:
        with (
            signals.stopped("marl-eval", "no eval.json was written"),
            held(out_dir, "marl-eval", "give another hydra.run.dir=") as lock,
        ):
            try:
                overrides = HydraConfig.get().overrides.task
                own_controllers(cfg, overrides)
                run(cfg, out_dir, rollout_keys_given(overrides, cfg.rollout))
            except (ConfigError, CheckpointError, FileNotFoundError):
                lock.discard()
                refused.discard(out_dir)
                raise
    except (ConfigError, CheckpointError, FileNotFoundError, RunLocked, WriteError) as err:
        raise SystemExit(f"marl-eval: error: {err}") from None


if __name__ == "__main__":
    main()
