"""`marl-export checkpoint=<run folder or file> out=<folder> [format=onnx]` (also
`python -m marl_api.cli.export`): a trained run as `torch.export` programs and `metadata.json`
(`marl_api.training.export`), loadable with plain torch; `scripts/deploy_autonomous.py` uses them.
"""

from __future__ import annotations

import logging
import sys
from dataclasses import dataclass
from pathlib import Path

import hydra
from hydra.core.config_store import ConfigStore
from hydra.core.hydra_config import HydraConfig
from omegaconf import MISSING, DictConfig

from marl_api.api import export
from marl_api.cli import refused, signals
from marl_api.config.validate import ConfigError
from marl_api.training.checkpoint import CheckpointError

log = logging.getLogger(__name__)


@dataclass
class ExportConfig:
    """`checkpoint`: a run folder (its newest good checkpoint) or a checkpoint file; `out`: the
    folder to write, never a run folder nor inside one, refused when not empty unless `replace` and
    it is an export (then replaced whole), and while another marl-export writes it; `format`:
    `torch` (`.pt2` programs) or `onnx` (also `.onnx` files)."""

    checkpoint: str = MISSING
    out: str = MISSING
    format: str = MISSING
    replace: bool = MISSING


ConfigStore.instance().store(group="schema", name="marl_export", node=ExportConfig)


def run(cfg: DictConfig) -> dict:
    metadata = export(cfg.checkpoint, cfg.out, cfg.format, cfg.replace)
    print(
        f"exported iteration {metadata['iteration']} of {metadata['checkpoint']} to {cfg.out}: "
        f"{', '.join(metadata['programs'])}"
    )
    return metadata


@hydra.main(config_path="../configs", config_name="export", version_base="1.3")
def main(cfg: DictConfig) -> None:
    try:
        with signals.stopped("marl-export", "out is as it was"):
            run(cfg)
    except (ConfigError, CheckpointError, FileNotFoundError) as err:
        refused.discard(Path(HydraConfig.get().runtime.output_dir))  # the out folder Hydra made, if still empty
        raise SystemExit(f"marl-export: error: {err}") from None


def console() -> None:
    """The console script `marl-export`: `main`, once the folder `out=` names can be made (Hydra
    makes it before `main` runs, and would fail with a traceback)."""
    out = [arg.split("=", 1)[1] for arg in sys.argv[1:] if arg.startswith("out=")]
    try:
        if out:
            refused.creatable(out[-1], "out", out[-1])
    except ValueError as err:
        raise SystemExit(f"marl-export: error: {err}") from None
    main()


if __name__ == "__main__":
    console()
