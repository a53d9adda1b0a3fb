"""A run folder's `config.yaml`: the run's composed config, written by the trainer and read back
only as it wrote it.

The file's first line carries the SHA-256 of the rest, so that a hand edit, which the trainer would
otherwise ignore (a resumed run takes its config from its checkpoint) and then overwrite, is refused
with one line instead; settings change on resume through overrides (`resume=<run> <key>=<value>`).
A file without that line was written by an older marl_api and is read with a warning.
"""

from __future__ import annotations

import hashlib
import logging
import re
from pathlib import Path

import yaml
from omegaconf import DictConfig, OmegaConf

from marl_api.validation import ConfigError
from marl_api.problems.registry import check_record
from marl_api.training.checkpoint import CheckpointError, plain_config, write_atomic

log = logging.getLogger(__name__)

NAME = "config.yaml"
HEADER = re.compile(r"^# marl_api run config, sha256 ([0-9a-f]{64})\b.*\n")


def _sha256(text: str) -> str:
    return hashlib.sha256(text.encode()).hexdigest()


def write(run_dir: Path, cfg: DictConfig) -> None:
    """`<run_dir>/config.yaml` for `cfg`, atomically, with its checksum line."""
    body = OmegaConf.to_yaml(cfg)
    header = (
        f"# marl_api run config, sha256 {_sha256(body)}; edits are refused: change a setting with "
        f"marl-train resume=<run> <key>=<value>\n"
    )
    write_atomic(Path(run_dir) / NAME, lambda tmp: tmp.write_text(header + body))


def read(run_dir: Path) -> dict | None:
    """The config `<run_dir>/config.yaml` holds, as plain data (None when there is none);
    `ConfigError` naming the file when it is not a regular file, cannot be parsed, was edited
    after the trainer wrote it, or holds what a checkpoint may not (an interpolation, a problem
    record that is not a shipped family or a `Problem` subclass with plain data)."""
    path = Path(run_dir) / NAME
    if not path.exists():
        return None
    if not path.is_file():
        raise ConfigError(f"{path} is not a regular file")
    text = path.read_text()
    header = HEADER.match(text)
    if header is None:
        log.warning("%s has no checksum line (written by an older marl_api): it cannot be checked for edits", path)
    elif _sha256(text[header.end() :]) != header.group(1):
        raise ConfigError(
            f"{path} was edited after marl-train wrote it (its checksum does not match); a run's settings "
            f"change with overrides on resume (resume=<run> <key>=<value>): restore the file, or start a new run"
        )
    try:
        loaded = yaml.safe_load(text)
    except yaml.YAMLError as err:
        mark = getattr(err, "problem_mark", None)
        where = f" (line {mark.line + 1})" if mark is not None else ""
        raise ConfigError(f"{path} is not valid YAML{where}: restore it, or start a new run") from None
    if not isinstance(loaded, dict):
        raise ConfigError(f"{path} does not hold a config (a mapping of keys): restore it, or start a new run")
    try:  # a run folder may come from someone else, like its checkpoints: plain data, a safe problem record
        plain_config(loaded, path)
        check_record(loaded.get("problem"))
    except (CheckpointError, ConfigError) as err:
        raise ConfigError(f"{path} is refused: {err}") from None
    return loaded
