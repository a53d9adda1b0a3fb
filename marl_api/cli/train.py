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
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig, OmegaConf

from marl_api.backends import BackendError
from marl_api.cli import refused, signals
from marl_api.cli.signals import Stopped
from marl_api.config import train_schema
from marl_api.config.validate import ConfigError
from marl_api.training.checkpoint import CheckpointError, WriteError
from marl_api.training.loop import TrainingDiverged, kept_checkpoint, train
from marl_api.training.run_lock import LOCK, RunLocked, run_lock
from marl_api.training.setup import is_new_run, start, stop_early

log = logging.getLogger(__name__)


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


def stopped_message(err: Stopped, folder: Path, iteration: int) -> str:
    """One line: which signal stopped the run, in which iteration, what it resumes from, and how."""
    return (
        f"marl-train: stopped by {err} during iteration {iteration}; {kept_checkpoint(folder)}; "
        f"go on with: marl-train resume={folder}"
    )


@hydra.main(config_path="../configs", config_name="train", version_base="1.3")
def main(cfg: DictConfig) -> None:
    """The console script: `run`, with SIGINT and SIGTERM stopping it (`signals.stop_on_signals`)."""
    with signals.stop_on_signals():
        run(cfg)


def run(cfg: DictConfig) -> None:
    """The run, holding the run folder's lock (`run_lock`) throughout; a config, checkpoint, lock or
    divergence error exits with its message, and a launch refused before any work removes the
    folder it would have made. SIGINT and SIGTERM stop the run at once with one line saying where
    it stopped and how to resume it (exit status 128 + the signal's number)."""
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
                stop = stop_early(cfg, list(hydra_cfg.overrides.task), run_cfg)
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
