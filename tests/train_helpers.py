"""Shared by the trainer's tests: composing `marl-train` configs in-process, running the trainer
in-process or as a subprocess, and reading what a run wrote."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import torch
from hydra import compose, initialize_config_dir

from marl_api.training import setup, loop
from marl_api.training import outputs

CONFIGS = str(setup.CONFIG_DIR)
# A run of seconds: the smoke preset, smaller still, on one thread (bit-for-bit comparisons).
TINY = [
    "problem=spiders_flies_small",
    "trainer=smoke",
    "trainer.states=400",
    "trainer.trajectories=100",
    "trainer.chunk=200",
    "eval.episodes=60",
    "trainer.threads=1",
    "progress=false",
]


def compose_train(overrides: list[str]):
    with initialize_config_dir(config_dir=CONFIGS, version_base="1.3"):
        return compose(config_name="train", overrides=overrides)


def train_in_process(run_dir: Path, overrides: list[str]) -> list[dict]:
    """A new run of `marl-train` with `overrides`, in `run_dir`, in this process."""
    cfg = compose_train(overrides)
    run_dir.mkdir(parents=True, exist_ok=True)
    cfg, problem, folder, state = setup.start(cfg, run_dir, overrides)
    return loop.train(cfg, problem, folder, state, say=lambda text: None)


def cli(args: list[str], cwd: Path, **kwargs) -> subprocess.Popen:
    """`python -m marl_api.cli.train ARGS` started in `cwd` (the caller waits or kills it)."""
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    return subprocess.Popen(
        [sys.executable, "-m", "marl_api.cli.train", *args],
        cwd=cwd,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        **kwargs,
    )


def run_cli(args: list[str], cwd: Path) -> subprocess.CompletedProcess:
    process = cli(args, cwd)
    out, _ = process.communicate(timeout=120)
    return subprocess.CompletedProcess(process.args, process.returncode, out)


def metrics(run_dir: Path) -> list[dict]:
    return [json.loads(line) for line in (run_dir / "metrics.jsonl").read_text().splitlines()]


def without_timing(entries: list[dict]) -> list[dict]:
    """Metrics with the wall-clock fields (`time`, `ms_per_decision`) removed."""
    return [outputs.without_timing(entry) for entry in entries]


def assert_same_state(a: dict, b: dict) -> None:
    """Two checkpoints hold equal networks, optimisers, random state and metrics (timing
    excluded), bit for bit."""
    assert a["iteration"] == b["iteration"] and a["generators"] == b["generators"]
    for group in ("networks", "optimizers"):
        flat_a, flat_b = _leaves(a[group]), _leaves(b[group])
        assert flat_a.keys() == flat_b.keys()
        for key in flat_a:
            x, y = flat_a[key], flat_b[key]
            assert torch.equal(x, y) if isinstance(x, torch.Tensor) else x == y, f"{group} {key} differ"
    assert without_timing(a["metrics"]) == without_timing(b["metrics"])


def _leaves(tree, prefix: str = "") -> dict:
    if isinstance(tree, dict):
        out = {}
        for key, value in tree.items():
            out.update(_leaves(value, f"{prefix}{key}/"))
        return out
    if isinstance(tree, (list, tuple)):
        out = {}
        for i, value in enumerate(tree):
            out.update(_leaves(value, f"{prefix}{i}/"))
        return out
    return {prefix: tree}
