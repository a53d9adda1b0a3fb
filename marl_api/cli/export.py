"""`marl-export checkpoint=<run folder or file> out=<folder> [format=onnx]` (also
`python -m marl_api.cli.export`): a trained run as `torch.export` programs and `metadata.json`
(`marl_api.training.export`), loadable with plain torch; `scripts/deploy_autonomous.py` uses them.
"""
from __future__ import annotations

import importlib.util
import logging
from dataclasses import dataclass
from pathlib import Path

import hydra
from hydra.core.config_store import ConfigStore
from omegaconf import MISSING, DictConfig

from marl_api.cli.validate import ConfigError
from marl_api.training import checkpoint
from marl_api.training.checkpoint import CheckpointError
from marl_api.training.export import export_run
from marl_api.training.load import trained

log = logging.getLogger(__name__)


@dataclass
class ExportConfig:
    """`checkpoint`: a run folder (its newest good checkpoint) or a checkpoint file; `out`: the
    folder to write; `format`: `torch` (`.pt2` programs) or `onnx` (also `.onnx` files)."""

    checkpoint: str = MISSING
    out: str = MISSING
    format: str = "torch"


ConfigStore.instance().store(group="schema", name="marl_export", node=ExportConfig)


def run(cfg: DictConfig) -> dict:
    if cfg.format not in ("torch", "onnx"):
        raise ConfigError(f"format must be 'torch' or 'onnx', got {cfg.format!r}")
    if cfg.format == "onnx" and not all(importlib.util.find_spec(m) for m in ("onnx", "onnxscript")):
        raise ConfigError("format=onnx needs the onnx and onnxscript packages (pip install onnx onnxscript); "
                          "format=torch needs nothing more")
    _, path, saved = checkpoint.resolve(cfg.checkpoint, say=log.warning)
    if saved is None:
        raise ConfigError(f"checkpoint={cfg.checkpoint}: the run has no checkpoint yet")
    run_ = trained(saved)
    metadata = export_run(run_.problem, run_.policy_net, run_.base, run_.value_net, saved, Path(cfg.out),
                          onnx=cfg.format == "onnx")
    print(f"exported iteration {metadata['iteration']} of {path} to {cfg.out}: {', '.join(metadata['programs'])}")
    return metadata


@hydra.main(config_path="../configs", config_name="export", version_base="1.3")
def main(cfg: DictConfig) -> None:
    try:
        run(cfg)
    except (ConfigError, CheckpointError, FileNotFoundError) as err:
        raise SystemExit(f"marl-export: error: {err}") from None


if __name__ == "__main__":
    main()
